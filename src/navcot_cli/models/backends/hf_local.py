"""A local transformers causal LM (optionally with a peft adapter or a `navcot finetune` run).

`model_path` / `adapter` are folders or hub ids (`models.hub.resolve_model`); `device="auto"` and
`dtype="auto"` pick CUDA + bf16 where there is a GPU, CPU + fp32 otherwise, and the weights load
straight onto that device in that dtype.

Batched greedy decoding with our own loop (`prefix_cache.generate_greedy`): prompts reuse the
key/value states of earlier prompts' shared prefixes, each row stops at its own end (a stop
string, eos, or with `letters` its `Action: X`) and leaves the batch, and with `letters` the
token after "Action:" is constrained to the offered letters (a logits mask); each step checks up
to `lookahead` prompt-lookup draft tokens at once. `prefix_cache_mb=0` turns the reuse off and
`lookahead=0` the drafts; the outputs are the same either way up to floating-point rounding.

The loop serves a model only where it is proven equal to plain forwards: at load, a feature test
(`prefix_cache.loop_unsupported`) runs it against uncached forwards on this model with this
transformers; a sliding window counts as full attention for a call whose sequences all fit inside
it. Anything else -- hybrid layers, a window the sequences outgrow, internals the loop does not know
-- decodes with transformers' `generate` under the same letter constraint and per-row stop
(`hf_generate`): same answers, slower, said once on stderr.

Rows per decoding call come from a memory budget (key/value bytes per token from the config x tokens
in flight, against the device's free memory); an out-of-memory error halves the rows and goes on.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from ...errors import NavcotError
from ...files.fingerprint import backend_settings
from ...text.parser import ACTION
from ..base import ACTION_OPEN, LETTER_TOKEN, Generation, finish_text
from ..weights.placement import sliding_window

_SAID: set[str] = set()


def say_once(msg: str) -> None:
    if msg not in _SAID:
        _SAID.add(msg)
        print(f"navcot: {msg}", file=sys.stderr)


class TransformersBackend:
    # arguments that change no answer (left out of resume fingerprints): how fast, not what
    NOT_DECIDING = frozenset({"threads", "batch_size", "block"})

    def __init__(
        self,
        model_path: str | Path,
        adapter: str | Path | None = None,
        dtype: str = "auto",
        device: str = "auto",
        threads: int | None = None,
        batch_size: int | None = None,
        prefix_cache_mb: float = 1024,
        block: int = 16,
        lookahead: int = 8,
        memory_fraction: float = 0.85,
    ):
        import torch

        from ..weights.hub import model_label, resolve_model
        from ..weights.placement import pick_device, pick_dtype

        self.device = pick_device(device)
        self.dtype = pick_dtype(dtype, self.device)
        model_dir = resolve_model(model_path, "--model")  # from a BackendSpec: its resolved folder, taken as it is
        adapter_dir = resolve_model(adapter, "--adapter") if adapter else None
        # what decides the answers, for resume fingerprints: model and adapter by content hash, the device
        # and dtype as resolved (as models.spec.LazyBackend reports them before loading); NOT_DECIDING dropped
        self.settings = backend_settings(
            "hf",
            dict(
                model_path=model_dir,
                adapter=adapter_dir,
                dtype=self.dtype,
                device=self.device,
                threads=threads,
                batch_size=batch_size,
                prefix_cache_mb=prefix_cache_mb,
                block=block,
                lookahead=lookahead,
                memory_fraction=memory_fraction,
            ),
            self.NOT_DECIDING,
        )
        if not (model_dir / "config.json").exists():
            raise NavcotError(f"{model_path}: not a transformers model folder (no config.json)")
        if threads:
            torch.set_num_threads(threads)
        model, tok = load_causal_lm(model_dir, adapter_dir, getattr(torch, self.dtype), self.device)
        name = f"hf:{model_label(model_dir)}" + (f"+{model_label(adapter_dir)}" if adapter_dir else "")
        self._setup(model, tok, name, str(model_path), batch_size, prefix_cache_mb, block, lookahead, memory_fraction)

    @classmethod
    def from_model(
        cls,
        model,
        tok,
        name: str = "hf:in-memory",
        batch_size: int | None = None,
        prefix_cache_mb: float = 1024,
        block: int = 16,
        lookahead: int = 8,
        memory_fraction: float = 0.85,
    ):
        """A backend over a model already in memory (benchmarks: random weights made on the device)."""
        self = cls.__new__(cls)
        self.device, self.dtype = str(model.device), str(model.dtype).removeprefix("torch.")
        self._setup(model, tok, name, name, batch_size, prefix_cache_mb, block, lookahead, memory_fraction)
        return self

    def _setup(self, model, tok, name, shown, batch_size, prefix_cache_mb, block, lookahead, memory_fraction):
        from ..decoding.loop_support import loop_unsupported
        from ..decoding.ngram_drafts import NgramPool
        from ..decoding.prefix_cache import BlockStore
        from ..weights.placement import kv_bytes_per_token, text_config

        self.tok = tok
        if self.tok.pad_token_id is None:  # Llama tokenizers ship without one
            self.tok.pad_token = self.tok.eos_token or self.tok.unk_token
        self.model = model.eval()
        self.name = name
        self.batch_size = batch_size  # a cap on rows per decoding call (None: from the memory budget)
        self.memory_fraction = memory_fraction
        self.lookahead = lookahead  # prompt-lookup draft tokens checked per decoding step (0: one token a step)
        cfg = text_config(self.model.config)
        self.max_len = getattr(cfg, "max_position_embeddings", None) or getattr(cfg, "n_positions", None) or 4096
        self.kv_per_token = kv_bytes_per_token(cfg, self.dtype)
        self.window = sliding_window(cfg)  # the shortest sliding window (None: every layer attends to everything)
        self.why_slow = loop_unsupported(self.model)  # None: our loop is proven on this model
        if self.why_slow:
            say_once(f"{shown}: decoding with transformers' generate ({self.why_slow}): same answers, slower")
        self.truncated = 0  # prompts cut from the left to fit the context
        self.store = BlockStore(block, prefix_cache_mb) if prefix_cache_mb > 0 else None
        self.pool = NgramPool()  # earlier answers, for draft tokens
        self._letter_ids = letter_token_table(self.tok)
        self._cfg = cfg

    # ------------------------------------------------------------ how each call decodes
    def decoding(self, longest: int, max_new_tokens: int) -> str:
        """ "loop" (ours) or "generate" for sequences of up to `longest` prompt tokens."""
        if self.why_slow:
            return "generate"
        if self.window is not None:
            # the loop's buffer also holds rejected drafts: the window must cover every column
            need = longest + max_new_tokens * (1 + self.lookahead)
            if need > self.window:
                say_once(
                    f"sliding window {self.window} < {need} cache columns: those calls decode with "
                    "transformers' generate (same answers, slower)"
                )
                return "generate"
        return "loop"

    def rows_per_call(self, longest: int, max_new_tokens: int) -> int:
        """Rows whose key/value cache (plus prefill activations and draft logits) fits the budget."""
        from ..weights.memory import decode_budget, decode_rows
        from ..weights.placement import free_memory_bytes

        room = max(0, self.store.capacity - self.store.bytes) if self.store is not None else 0  # the store may grow
        budget = decode_budget(free_memory_bytes(self.device), self.memory_fraction, room)
        return decode_rows(self._cfg, self.dtype, budget, longest, max_new_tokens, self.lookahead, self.batch_size)

    def suggested_batch(self, prompt_tokens: int = 1024, max_new_tokens: int = 64) -> int:
        """Episodes in flight for `navcot rollout` when no --batch-size is given."""
        return self.rows_per_call(prompt_tokens, max_new_tokens)

    def _encode(self, texts: Sequence[str], room: int) -> list[list[int]]:
        ids = self.tok(list(texts))["input_ids"] if texts else []  # one batched call: the Rust tokenizer in parallel
        keep = self.max_len - room
        for i, seq in enumerate(ids):
            if len(seq) > keep:
                ids[i] = seq[-keep:]
                self.truncated += 1
        return ids

    def _decode_rows(self, ids: list[list[int]], max_new_tokens: int, control, sampling=None, seeds=None):
        """All rows, in calls of at most rows_per_call; on out-of-memory the calls get half as wide."""
        import torch

        from ..decoding.hf_generate import generate_with_transformers
        from ..decoding.prefix_cache import GreedyResult, generate_greedy

        oom = getattr(torch, "OutOfMemoryError", torch.cuda.OutOfMemoryError)
        longest = max((len(x) for x in ids), default=1)
        how = self.decoding(longest, max_new_tokens)
        step = max(1, min(len(ids), self.rows_per_call(longest, max_new_tokens)))
        tokens, forced, logits, i = [], set(), [], 0
        while i < len(ids):
            rows = list(range(i, min(i + step, len(ids))))
            sub = SubControl(control, rows[0]) if control is not None else None
            try:
                if how == "loop":
                    res = generate_greedy(
                        self.model,
                        [ids[r] for r in rows],
                        max_new_tokens,
                        self.store,
                        sub,
                        self.tok.eos_token_id,
                        self.tok.pad_token_id,
                        self.lookahead if max_new_tokens else 0,
                        self.pool if max_new_tokens else None,
                        sampling,
                        [seeds[r] for r in rows] if seeds is not None else None,
                    )
                else:
                    res = generate_with_transformers(
                        self.model,
                        [ids[r] for r in rows],
                        max_new_tokens,
                        sub,
                        self.tok.eos_token_id,
                        self.tok.pad_token_id,
                        sampling,
                        [seeds[r] for r in rows] if seeds is not None else None,
                    )
            except oom:
                if step == 1:
                    raise NavcotError(
                        "out of memory decoding a single prompt: use a smaller --dtype, a shorter "
                        "--max-new-tokens or a bigger device"
                    ) from None
                step = max(1, step // 2)
                self.batch_size = step  # remembered: later calls start there
                if torch.cuda.is_available():
                    torch.cuda.empty_cache()
                say_once(f"out of memory: decoding at most {step} rows at once from now on")
                continue
            tokens += res.tokens
            forced |= {rows[0] + r for r in res.forced}
            if res.last_logits is not None:
                logits.append(res.last_logits)
            i += len(rows)
        return GreedyResult(tokens, torch.cat(logits) if logits else None, forced)

    def generate(self, prompts, max_new_tokens, stop=None, letters=None, sampling=None, seeds=None) -> list[Generation]:
        """Greedy continuations; with `sampling` (and one seed per prompt) sampled ones (`models.sampling`)."""
        control = RowControl(self.tok, prompts, letters, stop, self._letter_ids)
        ids = self._encode(prompts, max_new_tokens)
        if sampling is not None:
            if seeds is None or len(seeds) != len(prompts):
                raise ValueError("sampling needs one seed per prompt")
            first: dict[str, int] = {}  # each distinct prompt's first row
            for i, p in enumerate(prompts):
                first.setdefault(p, i)
            if self.store is not None and len(first) < len(prompts):
                # K samples of one prompt: prefill each distinct prompt once, so the K copies find its blocks
                # in the prefix cache and each prefills only its last partial block
                self._decode_rows([ids[i] for i in first.values()], 0, None)
        res = self._decode_rows(ids, max_new_tokens, control, sampling, seeds)
        out: list[Generation] = []
        for r, ids in enumerate(res.tokens):
            if self.tok.eos_token_id in ids:
                ids = ids[: ids.index(self.tok.eos_token_id)]
            text = self.tok.decode(ids, skip_special_tokens=True)
            out.append(
                Generation(
                    finish_text(text, stop, letters[r] if letters is not None else None), constrained=r in res.forced
                )
            )
        return out

    def answer_logprobs(self, prefixes, answers) -> list[list[float]]:
        """log P(answer | prefix) for every prefix and answer (the TFV verifier: "True" vs "False")."""
        from ..decoding.answer_scoring import answer_logprobs

        return answer_logprobs(self.model, self.tok, prefixes, answers, self.max_len)

    def pick_letter(self, prefixes, letters) -> list[str | None]:
        res = self._decode_rows(self._encode(prefixes, 1), 0, None)
        return [best_letter(res.last_logits[i], ls, self._letter_ids) for i, ls in enumerate(letters)]


class SubControl:
    """A control's view of rows offset.. (the decoding functions number their rows from 0)."""

    def __init__(self, control, offset: int):
        self.control, self.offset = control, offset

    def allowed(self, row, gen):
        return self.control.allowed(row + self.offset, gen)

    def finished(self, row, gen):
        return self.control.finished(row + self.offset, gen)


def load_causal_lm(model_dir: Path, adapter_dir: Path | None, dtype, device: str):
    """(model, tokenizer) with the weights loaded straight onto `device` in `dtype`."""
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from ..weights.trained_runs import is_navcot_run

    if adapter_dir and is_navcot_run(adapter_dir):  # `navcot finetune` output: its own loader
        from ..weights.trained_runs import load_trained

        return load_trained(adapter_dir, base_model=str(model_dir), dtype=dtype, device=device)
    tok_dir = adapter_dir if adapter_dir and any(adapter_dir.glob("tokenizer*")) else model_dir
    try:
        tok = AutoTokenizer.from_pretrained(tok_dir)
        model = AutoModelForCausalLM.from_pretrained(model_dir, dtype=dtype, device_map={"": device})
    except (OSError, ValueError, KeyError) as e:  # unknown architecture, missing weights, ...
        raise NavcotError(
            f"{model_dir}: transformers cannot load it as a causal LM "
            f"({str(e).strip().splitlines()[0][:200] if str(e).strip() else type(e).__name__})"
        ) from None
    if adapter_dir:
        model = _load_adapter(model, adapter_dir, device)
    return model, tok


def letter_token_table(tok) -> dict[str, list[int]]:
    table: dict[str, list[int]] = {}
    for tid in range(len(tok)):
        m = LETTER_TOKEN.match(tok.decode([tid]))
        if m:
            table.setdefault(m.group(1), []).append(tid)
    return table


def best_letter(row, letters, table) -> str | None:
    """The offered letter whose best token has the highest logit (ties: the earlier letter)."""
    best, best_score = None, float("-inf")
    for L in letters:
        ids = table.get(L)
        if not ids:
            continue
        s = float(row[ids].max())
        if s > best_score:
            best, best_score = L, s
    return best


class RowControl:
    """Per row: which tokens may come next, and when the continuation is complete."""

    def __init__(self, tok, prompts, letters, stop, table):
        self.tok, self.stop, self.letters = tok, stop, letters
        self.tails = [p[-16:] for p in prompts]  # so a prompt ending in "Action:" constrains the first token
        self.allowed_ids = [sorted({t for L in ls for t in table.get(L, [])}) for ls in letters] if letters else None
        self._text: dict[int, tuple[int, str]] = {}

    def _generated(self, row: int, gen: list[int]) -> str:
        n, text = self._text.get(row, (-1, ""))
        if n != len(gen):  # decoded once per row and step, shared by allowed() and finished()
            text = self.tok.decode(gen, skip_special_tokens=True)
            self._text[row] = (len(gen), text)
        return text

    def allowed(self, row, gen):
        if self.allowed_ids is None or not self.allowed_ids[row]:
            return None
        text = self.tails[row] + self._generated(row, gen)
        return self.allowed_ids[row] if ACTION_OPEN.search(text[-24:]) else None

    def finished(self, row, gen):
        text = self._generated(row, gen)
        if self.stop and any(s and s in text for s in self.stop):
            return True
        if self.letters is not None:
            tail = self.tails[row]  # an `Action: X` that ends inside the generated part
            return any(m.end() > len(tail) for m in ACTION.finditer(tail + text))
        return False


def _load_adapter(model, adapter: Path, device: str):
    if (adapter / "adapter_config.json").exists():
        from peft import PeftModel

        model = PeftModel.from_pretrained(model, adapter)
        try:
            return model.merge_and_unload()  # plain model: faster decoding
        except Exception:  # noqa: BLE001 - adapters that cannot merge (adaption prompt) run as they are
            return model
    if (adapter / "config.json").exists():  # a full finetuned model saved in the adapter's place
        from transformers import AutoModelForCausalLM

        return AutoModelForCausalLM.from_pretrained(adapter, dtype=model.dtype, device_map={"": device})
    raise NavcotError(f"{adapter}: not an adapter folder (no adapter_config.json or config.json)")
