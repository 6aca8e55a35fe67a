"""Generation backends for `navcot rollout`, behind one small interface.

A backend answers two questions for a batch of step prompts:

    generate(prompts, letters, max_new_tokens) -> list[Generation]
        greedy continuation of each prompt, stopped at the end of its CoT
        (the `Action: X` pattern, or eos); `letters[i]` are prompt i's option letters.
    pick_letter(prefixes, letters) -> list[str]
        for text that ends with "Action:", the allowed letter the model rates highest.

Backends (chosen by name with `make_backend`):
- `transformers`: a local causal LM. Batched with left padding and the KV cache; a
  logits processor constrains the token after "Action:" to the offered letters, and
  a per-sequence stopping criterion ends each sequence at its own `Action: X`, so short
  answers do not wait for long ones (the released code always decoded 64 tokens).
- `openai`: any OpenAI-compatible `/v1/completions` server (vLLM, llama.cpp server),
  with concurrent requests; letters are picked from the returned top logprobs.
- `scripted`: a deterministic fake for tests (a function from prompt to text).

Letters are matched the same way everywhere: a token "is" letter L when its text, leading
spaces stripped, starts with L and is not followed by a letter or digit ("C", " C", " C.").
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol, Sequence

from ..errors import NavcotError

# The end of a CoT: "Action:" then a capital letter that is not the start of a word.
ACTION_DONE = re.compile(r"Action:\s*[A-Z](?![a-z0-9])")
ACTION_OPEN = re.compile(r"Action:\s*$")
LETTER_TOKEN = re.compile(r"^\s*([A-Z])(?![A-Za-z0-9])")


@dataclass
class Generation:
    text: str  # the generated continuation (truncated at the end of the CoT)
    constrained: bool = False  # the letter after "Action:" was forced among the options


def cut_at_action(text: str) -> str:
    """Keep text up to and including the first `Action: X` (and a directly following '.')."""
    m = ACTION_DONE.search(text)
    if not m:
        return text
    end = m.end()
    if text[end : end + 1] == ".":
        end += 1
    return text[:end]


class RolloutBackend(Protocol):
    name: str

    def generate(self, prompts: Sequence[str], letters: Sequence[Sequence[str]], max_new_tokens: int) -> list[Generation]: ...

    def pick_letter(self, prefixes: Sequence[str], letters: Sequence[Sequence[str]]) -> list[str]: ...


# --------------------------------------------------------------------------- transformers
class TransformersBackend:
    """A local causal LM (any `AutoModelForCausalLM` folder, optional peft adapter)."""

    name = "transformers"

    def __init__(self, model_path: str | Path, adapter: str | Path | None = None, dtype: str = "float32",
                 device: str = "cpu", early_stop: bool = True, constrain: bool = True, threads: int | None = None):
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer

        model_path = Path(model_path)
        if not (model_path / "config.json").exists():
            raise NavcotError(f"{model_path}: not a model folder (no config.json)")
        if threads:
            torch.set_num_threads(threads)
        if adapter and _is_navcot_run(Path(adapter)):  # `navcot finetune` output: its own loader
            from ..stages.peft_methods import load_trained

            model, self.tok = load_trained(adapter, base_model=str(model_path), dtype=getattr(torch, dtype))
        else:
            tok_dir = adapter if adapter and any(Path(adapter).glob("tokenizer*")) else model_path
            self.tok = AutoTokenizer.from_pretrained(tok_dir)
            model = AutoModelForCausalLM.from_pretrained(model_path, dtype=getattr(torch, dtype))
            if adapter:
                model = _load_adapter(model, Path(adapter))
        self.tok.padding_side = "left"  # generation appends on the right
        if self.tok.pad_token_id is None:
            self.tok.pad_token = self.tok.eos_token
        self.model = model.to(device).eval()
        self.device = device
        self.early_stop = early_stop
        self.constrain = constrain
        self.max_len = getattr(self.model.config, "max_position_embeddings", 4096)
        self.truncated = 0  # prompts cut from the left to fit the context
        self._letter_ids = self._letter_token_table()

    def _letter_token_table(self) -> dict[str, list[int]]:
        table: dict[str, list[int]] = {}
        for tid in range(len(self.tok)):
            m = LETTER_TOKEN.match(self.tok.decode([tid]))
            if m:
                table.setdefault(m.group(1), []).append(tid)
        return table

    def _encode(self, texts: Sequence[str], room: int):
        import torch

        ids = [self.tok(t)["input_ids"] for t in texts]
        keep = self.max_len - room
        for i, seq in enumerate(ids):
            if len(seq) > keep:
                ids[i] = seq[-keep:]
                self.truncated += 1
        width = max(len(s) for s in ids)
        pad = self.tok.pad_token_id
        input_ids = torch.tensor([[pad] * (width - len(s)) + s for s in ids], device=self.device)  # (B, T)
        mask = torch.tensor([[0] * (width - len(s)) + [1] * len(s) for s in ids], device=self.device)
        return input_ids, mask

    def generate(self, prompts, letters, max_new_tokens):
        import torch
        from transformers import LogitsProcessorList, StoppingCriteriaList

        input_ids, mask = self._encode(prompts, max_new_tokens)
        width = input_ids.shape[1]
        tails = [p[-16:] for p in prompts]  # so a prompt ending in "Action:" constrains the first token
        tracker = _TextTracker(self.tok, width, tails)
        procs = LogitsProcessorList()
        constraint = None
        if self.constrain:
            constraint = _LetterConstraint(tracker, letters, self._letter_ids)
            procs.append(constraint)
        stops = StoppingCriteriaList([_ActionStop(tracker)] if self.early_stop else [])
        # The released code's way (early_stop=False): every row decodes the whole budget, eos does not
        # stop it (a token id that is never generated stands in), and the text is cut at eos afterwards.
        eos = self.tok.eos_token_id
        kwargs = {} if self.early_stop else {"eos_token_id": self.tok.pad_token_id}
        with torch.inference_mode():
            out = self.model.generate(
                input_ids=input_ids, attention_mask=mask, max_new_tokens=max_new_tokens, do_sample=False,
                logits_processor=procs, stopping_criteria=stops, pad_token_id=self.tok.pad_token_id, **kwargs,
            )
        gens = []
        for i in range(len(prompts)):
            ids = out[i, width:].tolist()
            if eos in ids:
                ids = ids[: ids.index(eos)]
            text = self.tok.decode(ids, skip_special_tokens=True)
            gens.append(Generation(cut_at_action(text), constrained=bool(constraint and i in constraint.forced)))
        return gens

    def pick_letter(self, prefixes, letters):
        import torch

        input_ids, mask = self._encode(prefixes, 1)
        with torch.inference_mode():
            logits = self.model(input_ids=input_ids, attention_mask=mask).logits[:, -1, :]  # (B, V)
        return [_best_letter(logits[i], ls, self._letter_ids) for i, ls in enumerate(letters)]


def _best_letter(row, letters, table) -> str:
    """The allowed letter whose best token has the highest logit (ties: the earlier letter)."""
    best, best_score = letters[0], float("-inf")
    for L in letters:
        ids = table.get(L)
        if not ids:
            continue
        s = float(row[ids].max())
        if s > best_score:
            best, best_score = L, s
    return best


def _is_navcot_run(path: Path) -> bool:
    from ..stages.peft_methods import METHOD_FILE

    return any((d / METHOD_FILE).exists() for d in (path, path / "adapter", path / "model"))


def _load_adapter(model, adapter: Path):
    if (adapter / "adapter_config.json").exists():
        from peft import PeftModel

        model = PeftModel.from_pretrained(model, adapter)
        try:
            return model.merge_and_unload()  # plain model: faster decoding
        except Exception:  # noqa: BLE001 - adapters that cannot merge (adaption prompt) run as they are
            return model
    if (adapter / "config.json").exists():  # a full finetuned model saved in the adapter's place
        from transformers import AutoModelForCausalLM

        return AutoModelForCausalLM.from_pretrained(adapter, dtype=model.dtype)
    raise NavcotError(f"{adapter}: not an adapter folder (no adapter_config.json or config.json)")


class _TextTracker:
    """Decoded generated text per row, updated once per decoding step (shared by processor and stopper)."""

    def __init__(self, tok, prompt_width: int, tails: list[str]):
        self.tok, self.width, self.tails = tok, prompt_width, tails
        self._step = -1
        self.texts: list[str] = list(tails)

    def update(self, input_ids) -> list[str]:
        step = input_ids.shape[1]
        if step != self._step:
            self._step = step
            gen = input_ids[:, self.width :].tolist()
            self.texts = [self.tails[i] + self.tok.decode(g, skip_special_tokens=True) for i, g in enumerate(gen)]
        return self.texts


class _LetterConstraint:
    """Right after "Action:", allow only tokens that spell one of the row's option letters."""

    def __init__(self, tracker: _TextTracker, letters, table):
        self.tracker = tracker
        self.allowed = [sorted({t for L in ls for t in table.get(L, [])}) for ls in letters]
        self.forced: set[int] = set()  # rows whose unconstrained choice was not an offered letter

    def __call__(self, input_ids, scores):
        import torch

        texts = self.tracker.update(input_ids)
        for i, text in enumerate(texts):
            if ACTION_OPEN.search(text[-24:]) and self.allowed[i]:
                allowed = torch.tensor(self.allowed[i], device=scores.device)
                if int(scores[i].argmax()) not in set(self.allowed[i]):
                    self.forced.add(i)
                masked = torch.full_like(scores[i], float("-inf"))
                masked[allowed] = scores[i, allowed]
                scores[i] = masked
        return scores


class _ActionStop:
    """Per-sequence stop once the row's text holds `Action: X` (transformers keeps the others going)."""

    def __init__(self, tracker: _TextTracker):
        self.tracker = tracker

    def __call__(self, input_ids, scores, **kwargs):
        import torch

        texts = self.tracker.update(input_ids)
        # Done when an `Action: X` ends inside the generated part (not in the prompt's tail).
        done = [any(m.end() > len(tail) for m in ACTION_DONE.finditer(t)) for t, tail in zip(texts, self.tracker.tails)]
        return torch.tensor(done, dtype=torch.bool, device=input_ids.device)


# --------------------------------------------------------------------------- OpenAI-compatible server
class OpenAIBackend:
    """`/v1/completions` of an OpenAI-compatible server (vLLM, llama.cpp), requests in parallel."""

    name = "openai"

    def __init__(self, base_url: str, model: str = "default", api_key: str | None = None,
                 concurrency: int = 8, timeout: float = 120.0, top_logprobs: int = 20):
        self.url = base_url.rstrip("/") + ("/completions" if base_url.rstrip("/").endswith("/v1") else "/v1/completions")
        self.model, self.api_key, self.concurrency = model, api_key, concurrency
        self.timeout, self.top_logprobs = timeout, top_logprobs

    def _post(self, body: dict) -> dict:
        from .openai_compat import post_json

        return post_json(self.url, body, self.api_key, self.timeout)

    def _map(self, fn, items):
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=self.concurrency) as pool:
            return list(pool.map(fn, items))  # order kept: results line up with prompts

    def generate(self, prompts, letters, max_new_tokens):
        def one(prompt):
            body = {"model": self.model, "prompt": prompt, "max_tokens": max_new_tokens, "temperature": 0}
            res = self._post(body)
            try:
                return Generation(cut_at_action(res["choices"][0]["text"]))
            except (KeyError, IndexError, TypeError):
                raise NavcotError(f"{self.url}: unexpected completion response {str(res)[:200]}") from None

        return self._map(one, prompts)

    def pick_letter(self, prefixes, letters):
        def one(args):
            prefix, ls = args
            body = {"model": self.model, "prompt": prefix, "max_tokens": 1, "temperature": 0, "logprobs": self.top_logprobs}
            res = self._post(body)
            try:
                top = res["choices"][0]["logprobs"]["top_logprobs"][0] or {}
            except (KeyError, IndexError, TypeError):
                top = {}
            best, best_lp = None, float("-inf")
            for tok, lp in top.items():
                m = LETTER_TOKEN.match(tok)
                if m and m.group(1) in ls and lp > best_lp:
                    best, best_lp = m.group(1), lp
            return best  # None: no offered letter among the top logprobs

        return self._map(one, list(zip(prefixes, letters)))


# --------------------------------------------------------------------------- deterministic fake
class ScriptedBackend:
    """Answers with `respond(prompt) -> text` and picks letters with `pick(prefix, letters)`."""

    name = "scripted"

    def __init__(self, respond: Callable[[str], str], pick: Callable[[str, Sequence[str]], str] | None = None):
        self.respond = respond
        self.pick = pick or (lambda prefix, letters: letters[0])
        self.calls = 0  # generate() calls, to check batching

    def generate(self, prompts, letters, max_new_tokens):
        self.calls += 1
        return [Generation(cut_at_action(self.respond(p))) for p in prompts]

    def pick_letter(self, prefixes, letters):
        return [self.pick(p, ls) for p, ls in zip(prefixes, letters)]


def make_backend(name: str, **kw) -> RolloutBackend:
    if name == "transformers":
        if not kw.get("model_path"):
            raise NavcotError("--model is required for the transformers backend")
        return TransformersBackend(kw["model_path"], kw.get("adapter"), kw.get("dtype", "float32"),
                                   kw.get("device", "cpu"), threads=kw.get("threads"))
    if name == "openai":
        if not kw.get("base_url"):
            raise NavcotError("--base-url is required for the openai backend")
        return OpenAIBackend(kw["base_url"], kw.get("model_name") or "default", kw.get("api_key"),
                             kw.get("concurrency", 8))
    raise NavcotError(f"unknown backend {name!r} (choose transformers or openai)")
