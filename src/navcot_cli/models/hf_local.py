"""A local transformers causal LM (optionally with a peft adapter or a `navcot finetune` run).

Batched greedy decoding with our own loop (`prefix_cache.generate_greedy`): prompts reuse the
key/value states of earlier prompts' shared prefixes, each row stops at its own end (a stop
string, eos, or with `letters` its `Action: X`) and leaves the batch, and with `letters` the
token after "Action:" is constrained to the offered letters (a logits mask); each step checks up
to `lookahead` prompt-lookup draft tokens at once. `prefix_cache_mb=0` turns the reuse off and
`lookahead=0` the drafts; the outputs are the same either way up to floating-point rounding.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from ..errors import NavcotError
from ..fingerprint import backend_settings
from .base import ACTION_DONE, ACTION_OPEN, LETTER_TOKEN, Generation, finish_text


class TransformersBackend:
    def __init__(self, model_path: str | Path, adapter: str | Path | None = None, dtype: str = "float32",
                 device: str = "cpu", threads: int | None = None, batch_size: int | None = None,
                 prefix_cache_mb: float = 1024, block: int = 16, lookahead: int = 8):
        # what decides the answers, for resume fingerprints: every argument (model and adapter by content
        # hash) but those in fingerprint.NOT_DECIDING; first, while locals() holds only the arguments
        self.settings = backend_settings("hf", {k: v for k, v in locals().items() if k != "self"})
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer

        from .prefix_cache import BlockStore, NgramPool

        model_path = Path(model_path)
        if not (model_path / "config.json").exists():
            raise NavcotError(f"{model_path}: not a transformers model folder (no config.json)")
        if threads:
            torch.set_num_threads(threads)
        if adapter and _is_navcot_run(Path(adapter)):  # `navcot finetune` output: its own loader
            from .peft_methods import load_trained

            model, self.tok = load_trained(adapter, base_model=str(model_path), dtype=getattr(torch, dtype))
        else:
            tok_dir = adapter if adapter and any(Path(adapter).glob("tokenizer*")) else model_path
            self.tok = AutoTokenizer.from_pretrained(tok_dir)
            model = AutoModelForCausalLM.from_pretrained(model_path, dtype=getattr(torch, dtype))
            if adapter:
                model = _load_adapter(model, Path(adapter))
        cfg = model.config.get_text_config(decoder=True) if hasattr(model.config, "get_text_config") else model.config
        kinds = set(getattr(cfg, "layer_types", None) or
                    ["sliding_attention" if getattr(cfg, "sliding_window", None) else "full_attention"])
        if kinds != {"full_attention"} or getattr(cfg, "is_encoder_decoder", False):
            # our decoding loop keeps one full key/value buffer per layer (prefix_cache.generate_greedy)
            raise NavcotError(f"{model_path}: {cfg.model_type} has {', '.join(sorted(kinds))} layers; the local backend "
                              "decodes decoder-only models with full attention in every layer (Llama, Qwen2, ...): "
                              "serve this one with vLLM and use --backend openai")
        if self.tok.pad_token_id is None:  # Llama tokenizers ship without one
            self.tok.pad_token = self.tok.eos_token or self.tok.unk_token
        self.model = model.to(device).eval()
        self.name = f"hf:{model_path.resolve()}" + (f"+{Path(adapter).resolve()}" if adapter else "")
        self.batch_size = batch_size
        self.lookahead = lookahead  # prompt-lookup draft tokens checked per decoding step (0: one token a step)
        self.max_len = getattr(self.model.config, "max_position_embeddings", 4096)
        self.truncated = 0  # prompts cut from the left to fit the context
        self.store = BlockStore(block, prefix_cache_mb) if prefix_cache_mb > 0 else None
        self.pool = NgramPool()  # earlier answers, for draft tokens
        self._letter_ids = _letter_token_table(self.tok)

    def _encode(self, texts: Sequence[str], room: int) -> list[list[int]]:
        ids = self.tok(list(texts))["input_ids"] if texts else []  # one batched call: the Rust tokenizer in parallel
        keep = self.max_len - room
        for i, seq in enumerate(ids):
            if len(seq) > keep:
                ids[i] = seq[-keep:]
                self.truncated += 1
        return ids

    def _chunks(self, n: int):
        step = self.batch_size or n or 1
        return [range(s, min(s + step, n)) for s in range(0, n, step)]

    def generate(self, prompts, max_new_tokens, stop=None, letters=None) -> list[Generation]:
        from .prefix_cache import generate_greedy

        out: list[Generation] = []
        for chunk in self._chunks(len(prompts)):
            ps = [prompts[i] for i in chunk]
            ls = [letters[i] for i in chunk] if letters is not None else None
            control = _Control(self.tok, ps, ls, stop, self._letter_ids)
            res = generate_greedy(self.model, self._encode(ps, max_new_tokens), max_new_tokens, self.store, control,
                                  self.tok.eos_token_id, self.tok.pad_token_id, self.lookahead, self.pool)
            for r, ids in enumerate(res.tokens):
                if self.tok.eos_token_id in ids:
                    ids = ids[: ids.index(self.tok.eos_token_id)]
                text = self.tok.decode(ids, skip_special_tokens=True)
                out.append(Generation(finish_text(text, stop, ls), constrained=r in res.forced))
        return out

    def pick_letter(self, prefixes, letters) -> list[str | None]:
        from .prefix_cache import generate_greedy

        res = generate_greedy(self.model, self._encode(prefixes, 1), 0, self.store, None, self.tok.eos_token_id,
                              self.tok.pad_token_id)
        return [_best_letter(res.last_logits[i], ls, self._letter_ids) for i, ls in enumerate(letters)]


def _letter_token_table(tok) -> dict[str, list[int]]:
    table: dict[str, list[int]] = {}
    for tid in range(len(tok)):
        m = LETTER_TOKEN.match(tok.decode([tid]))
        if m:
            table.setdefault(m.group(1), []).append(tid)
    return table


def _best_letter(row, letters, table) -> str | None:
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


class _Control:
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
            return any(m.end() > len(tail) for m in ACTION_DONE.finditer(tail + text))
        return False


def _is_navcot_run(path: Path) -> bool:
    from .peft_methods import METHOD_FILE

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
