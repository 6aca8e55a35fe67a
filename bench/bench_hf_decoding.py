"""Our decoding loop vs transformers' own: batched `generate`, prompt-lookup `generate`, `generate_batch`.

Same model, same R2R step prompts (first steps of val_unseen episodes, letters offered as rollout
offers them), greedy, `--new-tokens` per prompt:
  ours              models/prefix_cache.py: prefix cache, grouped prefill, prompt-lookup drafts, letter mask
  generate          transformers' batched generate + our letter mask (LogitsProcessor) and per-row stop
                    (StoppingCriteria): the local backend's fallback path (models/hf_generate.py)
  prompt_lookup     generate(prompt_lookup_num_tokens=8) with the same processor and stop; transformers
                    runs assisted decoding one prompt at a time (batch_size > 1 raises)
  generate_batch    continuous batching (paged cache); it takes no per-request logits processor or
                    stopping criterion, so it runs unconstrained to the token budget: its answers are not
                    the constrained ones (counted), its speed is an upper bound for it
Prints one line per loop: seconds, speed relative to ours, answers equal to ours.
Usage: PYTHONPATH=src python bench/bench_hf_decoding.py [--model DIR] [--prompts 16] [--new-tokens 32]
Without --model: a random tiny Llama (timing only) with a tokenizer trained on the prompts.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path)
    ap.add_argument("--prompts", type=int, default=16)
    ap.add_argument("--new-tokens", type=int, default=32)
    ap.add_argument("--data-dir", type=Path)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()

    import torch
    from gpu_check import TINY, find_data, make_model
    from transformers import GenerationConfig

    from navcot_cli.env import NavGraphs
    from navcot_cli.models.backends.hf_local import RowControl, TransformersBackend
    from navcot_cli.models.decoding.hf_generate import generate_with_transformers
    from navcot_cli.models.weights.tiny import train_tokenizer
    from navcot_cli.navigation.agent import AgentSteps
    from navcot_cli.navigation.loop import select_episodes
    from navcot_cli.navigation.rollout import RolloutConfig
    from navcot_cli.text.captions import CaptionStore

    torch.set_num_threads(a.threads)
    data = find_data(a.data_dir)
    if data is None:
        from navcot_cli.datasets.synthetic import make_synthetic_world

        data = Path(tempfile.mkdtemp()) / "synthetic"
        make_synthetic_world(data, val_paths=a.prompts)
    cfg = RolloutConfig(split="val_unseen", limit=a.prompts, quiet=True).resolved()
    builder = AgentSteps(NavGraphs.from_data_dir(data), CaptionStore.open(cfg.captions, data_dir=data), cfg)
    runs = [builder.start(k, e) for k, e in select_episodes(data, cfg)]
    opts = [builder.options(r) for r in runs]
    prompts = [builder.prompt(r, o) for r, o in zip(runs, opts)]
    letters = [[o.letter for o in os_] for os_ in opts]
    if a.model:
        be = TransformersBackend(a.model, device="cpu", threads=a.threads)
    else:
        tok = train_tokenizer(prompts, vocab_size=1024)
        be = TransformersBackend.from_model(make_model(TINY, "cpu", torch.float32, len(tok)), tok)
    n = a.new_tokens
    tok = be.tok
    ids = be._encode(prompts, n)

    def timed(fn):
        t0 = time.perf_counter()
        out = fn()
        return out, time.perf_counter() - t0

    results = {}
    with torch.inference_mode():
        be.generate(
            prompts, n, letters=letters
        )  # warm-up; also fills the prefix cache as a rollout's later steps find it
        results["ours"] = timed(lambda: [g.text for g in be.generate(prompts, n, letters=letters)])
        be.why_slow = "bench"
        results["generate"] = timed(lambda: [g.text for g in be.generate(prompts, n, letters=letters)])
        be.why_slow = None

        def lookup():
            out = []
            for i, p in enumerate(ids):
                res = generate_with_transformers(
                    _Lookup(be.model),
                    [p],
                    n,
                    _one(RowControl(tok, [prompts[i]], [letters[i]], None, be._letter_ids)),
                    tok.eos_token_id,
                    tok.pad_token_id,
                )
                out.append(tok.decode(_cut(res.tokens[0], tok.eos_token_id), skip_special_tokens=True))
            return [_finish(t) for t in out]

        results["prompt_lookup"] = timed(lookup)

        def batch():
            gc = GenerationConfig(
                max_new_tokens=n, do_sample=False, eos_token_id=tok.eos_token_id, pad_token_id=tok.pad_token_id
            )
            out = be.model.generate_batch(ids, generation_config=gc, progress_bar=False)
            return [
                _finish(tok.decode(_cut(out[k].generated_tokens, tok.eos_token_id), skip_special_tokens=True))
                for k in sorted(out, key=lambda k: int(k.split("_")[-1]))
            ]

        try:
            results["generate_batch"] = timed(batch)
        except Exception as e:  # noqa: BLE001 - report, do not crash the bench
            print(f"generate_batch failed: {type(e).__name__}: {str(e)[:160]}")
    ours, t_ours = results["ours"]
    print(f"{len(prompts)} R2R step prompts, {n} new tokens, letters constrained, torch threads {a.threads}")
    for name, (texts, secs) in results.items():
        same = sum(x == y for x, y in zip(texts, ours))
        print(f"{name:16}{secs:8.2f} s   speed vs ours {t_ours / secs:5.2f}x   same answers {same}/{len(ours)}")


class _Lookup:
    """The model with prompt-lookup decoding switched on in every generate call."""

    def __init__(self, model):
        self._m = model

    def __getattr__(self, k):
        return getattr(self._m, k)

    def generate(self, **kw):
        return self._m.generate(**kw, prompt_lookup_num_tokens=8)


def _one(control):
    return control


def _cut(ids, eos):
    ids = list(ids)
    return ids[: ids.index(eos)] if eos in ids else ids


def _finish(text):
    from navcot_cli.models.base import finish_text

    return finish_text(text, None, ["A"])


if __name__ == "__main__":
    main()
