"""Cost per decision of a rollout shown images against one shown captions: the same tiny VLM, the same episodes,
`--observations captions`, `images` and `both` side by side, and the text backend on captions beside them.

Rows, for each tiny VLM family (tests/tiny_vlm.py, random weights built offline; one model folder per family
for all its rows) on the synthetic world with views (`navcot data synthetic --views`):
  captions   the VLM given text only (hf_vision.VisionBackend: transformers' `generate`, no prefix cache)
  images     each option shows its view: the processor expands each marker into the view's image tokens and
             the vision tower encodes every view of every prompt again (nothing is cached across steps)
  both       the caption and the view
and once, `text backend`: hf_local.TransformersBackend (our decoding loop: prefix cache, grouped prefill,
drafts) on a tiny Llama of the VLMs' language-model size, on captions.

Columns: wall seconds of the episode loop, decisions, ms per decision; prompt tokens per decision (what the
model was given, image tokens included: the processor's input_ids without padding; the letter re-prompts of
unparsed answers count too), of which image tokens, and of which computed (the text backend takes the rest
from its prefix cache; a VLM computes them all); prompts per generate call (a VLM's batch fill); the ratio
of ms/decision to the family's captions row and to the text backend. Medians of --repeat interleaved runs.

Why images cost more: (1) image tokens per option, 4 options a step (the tiny processors give 1-4 a view,
so the image tokens here are few; with --qwen-pixels real, Qwen2-VL's processor gets the real checkpoint's
pixel limits: 48 tokens per 224x168 view); (2) no prefix cache for images (hf_vision's docstring: a block
after an image would hand one view's keys to another), so the in-context example and the instruction are
prefilled again at every step, where the text backend computes a step's new text only; (3) transformers'
`generate` (a Python logits processor and stopping criterion per token, a fresh cache per call) instead of
our loop, which is what the VLM captions row against the text row shows alone; (4) the processor's image
preprocessing and the vision tower, per view per prompt.

Random weights write to the token budget (`--max-new-tokens`, the same for every row), so this times the
machinery only: the trajectories, and so the decisions, differ by row (a random VLM often stops early; the
random Llama walks to the step limit). A row whose episodes stop early has fewer prompts per generate call,
which raises its ms/decision a little: rows/call shows it; more --episodes steady it. Absolute numbers on a
shared machine are noisy; the ratios are the point.

Usage: PYTHONPATH=src python bench/bench_visual.py [--episodes 12] [--families Qwen2-VL,Idefics3]
       [--mode dap] [--max-new-tokens 8] [--image-size 224] [--qwen-pixels tiny|real] [--threads 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # tiny_vlm: the tests' offline tiny VLM builders

OBSERVATIONS = ("captions", "images", "both")
# Qwen2-VL-2B-Instruct's preprocessor_config.json: min_pixels 3136, max_pixels 12845056
QWEN2_VL_SIZE = {"shortest_edge": 56 * 56, "longest_edge": 28 * 28 * 16384}


def setup(tmp: Path, families: list[str], qwen_pixels: str) -> tuple[Path, dict[str, Path], Path]:
    """The world with views, one tiny VLM folder per family and a tiny Llama of their language model's size,
    each tokenizer trained on the world's caption prompts (so a prompt is as many tokens as it would be)."""
    from tiny_vlm import TEXT, VLM_FAMILIES

    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.models.weights.tiny import make_tiny_llama
    from navcot_cli.records import SFTSample, read_records
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    world = tmp / "world"
    make_synthetic_world(world, train_paths=12, val_paths=10, seed=0, views=True)
    build_sft(world, tmp / "sft.jsonl", BuildSFTConfig(tasks=("dap",), quiet=True))
    texts = [r.prompt + r.completion for _, r in read_records(tmp / "sft.jsonl", SFTSample)]
    vlms = {f: VLM_FAMILIES[f](tmp / f, texts) for f in families}
    if qwen_pixels == "real" and "Qwen2-VL" in vlms:
        conf = vlms["Qwen2-VL"] / "processor_config.json"  # the image processor's pixel limits live in its `size`
        saved = json.loads(conf.read_text())
        saved["image_processor"]["size"] = QWEN2_VL_SIZE
        conf.write_text(json.dumps(saved, indent=2))
    text = make_tiny_llama(
        tmp / "llama",
        texts,
        vocab_size=1000,
        hidden_size=TEXT["hidden_size"],
        num_layers=TEXT["num_hidden_layers"],
        num_heads=TEXT["num_attention_heads"],
        intermediate_size=TEXT["intermediate_size"],
    )
    return world, vlms, text


class Counts:
    """What one rollout handed its model: prompt rows, generate calls, tokens (padding not counted)."""

    def __init__(self):
        self.rows = self.calls = self.prompt = self.image = self.computed = 0


def counting_vision_backend(model: Path, views: Path, image_size: int, threads: int, rows: int):
    """A VisionBackend that counts the tokens its processor hands the model into `.counts`."""
    from navcot_cli.models.backends.hf_vision import VisionBackend

    class Counted(VisionBackend):
        counts = Counts()

        def inputs(self, prompts):
            enc = super().inputs(prompts)
            n = int(enc["attention_mask"].sum())
            c = self.counts
            c.rows, c.calls, c.prompt, c.computed = c.rows + len(prompts), c.calls + 1, c.prompt + n, c.computed + n
            c.image += int((enc["input_ids"] == self.model.config.image_token_id).sum())
            return enc

    return Counted(model, threads=threads, batch_size=rows, views=views, image_size=image_size, device="cpu")


def time_rollout(world: Path, out: Path, backend, args, observations: str) -> tuple[float, int]:
    """(seconds of the episode loop, decisions) of one rollout of the first --episodes val_unseen episodes."""
    from navcot_cli.navigation.loop import run_rollout
    from navcot_cli.navigation.rollout import RolloutConfig

    cfg = RolloutConfig(
        split="val_unseen",
        mode=args.mode,
        limit=args.episodes,
        batch_size=args.batch_size,
        max_new_tokens=args.max_new_tokens,
        observations=observations,
        image_size=args.image_size,
        quiet=True,
    )
    res = run_rollout(world, out, cfg, backend)  # a new `out` each time: the same one would resume
    return res.seconds, res.decisions


def text_rollout(world: Path, out: Path, llama: Path, args) -> tuple[float, int, Counts]:
    """The text backend on captions, fresh (nothing in its prefix cache from an earlier repeat)."""
    from navcot_cli.models.backends.hf_local import TransformersBackend

    text = TransformersBackend(llama, threads=args.threads, device="cpu")
    seconds, decisions = time_rollout(world, out, text, args, "captions")
    c, st = Counts(), text.store
    c.prompt, c.computed = st.hit_tokens + st.miss_tokens, st.miss_tokens
    return seconds, decisions, c


def measure(args) -> tuple[list[dict], float]:
    """Each row's medians over --repeat interleaved runs (this shared machine's speed drifts), its counts from
    the first (greedy: every repeat decides the same); then each row's ratios."""
    import statistics

    families = args.families.split(",")
    names = ["text backend, captions"] + [f"{f}, {obs}" for f in families for obs in OBSERVATIONS]
    seconds: dict[str, list[float]] = {name: [] for name in names}
    first: dict[str, tuple[int, Counts]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_visual_") as d:
        tmp = Path(d)
        t0 = time.perf_counter()
        world, vlms, llama = setup(tmp, families, args.qwen_pixels)
        built = time.perf_counter() - t0
        vlm = {f: counting_vision_backend(vlms[f], world / "views", args.image_size, args.threads, args.batch_size)
               for f in families}  # fmt: skip
        for rep in range(args.repeat):
            s, n, c = text_rollout(world, tmp / f"text-{rep}.json", llama, args)
            seconds[names[0]].append(s)
            first.setdefault(names[0], (n, c))
            for f in families:
                for obs in OBSERVATIONS:
                    vlm[f].counts = Counts()
                    s, n = time_rollout(world, tmp / f"{f}-{obs}-{rep}.json", vlm[f], args, obs)
                    seconds[f"{f}, {obs}"].append(s)
                    first.setdefault(f"{f}, {obs}", (n, vlm[f].counts))
    rows = [row(name, statistics.median(seconds[name]), *first[name]) for name in names]
    for r in rows:
        captions = next(c for c in rows if c["row"] == r["row"].split(",")[0] + ", captions")
        r["vs_captions"] = round(r["ms_per_decision"] / captions["ms_per_decision"], 2)
        r["vs_text_backend"] = round(r["ms_per_decision"] / rows[0]["ms_per_decision"], 2)
    return rows, built


def row(name: str, seconds: float, decisions: int, c: Counts) -> dict:
    n = max(1, decisions)
    return dict(
        row=name,
        seconds=round(seconds, 3),
        decisions=decisions,
        ms_per_decision=round(1000 * seconds / n, 2),
        prompt_tokens_per_decision=round(c.prompt / n, 1),
        image_tokens_per_decision=round(c.image / n, 1),
        computed_tokens_per_decision=round(c.computed / n, 1),
        rows_per_call=round(c.rows / c.calls, 1) if c.calls else None,
    )


def print_table(rows: list[dict], args, built: float) -> None:
    print(
        f"{args.episodes} val_unseen episodes of the synthetic world, --mode {args.mode}, --max-new-tokens "
        f"{args.max_new_tokens}, --image-size {args.image_size} (Qwen2-VL pixel limits: {args.qwen_pixels}), "
        f"{args.batch_size} episodes in flight, torch threads {args.threads}, median of {args.repeat} interleaved "
        f"runs; random tiny models (timing only), built in {built:.1f} s"
    )
    head = ("wall s", "decisions", "ms/dec", "prompt tok", "image tok", "computed", "rows/call", "vs captions")
    print(f"{'':24}" + "".join(f"{h:>12}" for h in head) + f"{'vs text':>10}")
    for r in rows:
        per_call = f"{r['rows_per_call']:12.1f}" if r["rows_per_call"] is not None else f"{'-':>12}"
        cells = (
            f"{r['seconds']:12.2f}{r['decisions']:12d}{r['ms_per_decision']:12.1f}"
            f"{r['prompt_tokens_per_decision']:12.1f}{r['image_tokens_per_decision']:12.1f}"
            f"{r['computed_tokens_per_decision']:12.1f}{per_call}{r['vs_captions']:11.2f}x{r['vs_text_backend']:9.2f}x"
        )
        print(f"{r['row']:24}{cells}")
    print(
        "tokens per decision; computed: not served from a prefix cache (a VLM has none); rows/call: prompts per "
        "generate call (a VLM's batch fill)"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--families", default="Qwen2-VL,Idefics3", help="tiny_vlm.VLM_FAMILIES names, comma-separated")
    ap.add_argument("--mode", default="dap", choices=("dap", "navcot", "zero-shot"))
    ap.add_argument("--max-new-tokens", type=int, default=8, help="the same budget for every row")
    ap.add_argument("--image-size", type=int, default=224, help="a view's longer side (rollout's default)")
    ap.add_argument(
        "--qwen-pixels",
        default="real",
        choices=("tiny", "real"),
        help="Qwen2-VL's processor limits: the tests' (1-4 tokens a view) or the real checkpoint's",
    )
    ap.add_argument("--batch-size", type=int, default=8, help="episodes in flight, every row (a VLM's default)")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved runs of every row; medians reported")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="also one JSON line of the rows on stdout")
    a = ap.parse_args()
    from tiny_vlm import VLM_FAMILIES

    unknown = [f for f in a.families.split(",") if f not in VLM_FAMILIES]
    if unknown:
        sys.exit(f"Error: --families {','.join(unknown)}: choose from {', '.join(VLM_FAMILIES)}")
    if min(a.episodes, a.repeat, a.batch_size, a.max_new_tokens, a.threads) < 1:
        sys.exit("Error: --episodes, --repeat, --batch-size, --max-new-tokens and --threads must be >= 1")
    from transformers.utils import logging

    logging.set_verbosity_error()  # the loading and saving progress bars of the models built here
    logging.disable_progress_bar()
    rows, built = measure(a)
    print_table(rows, a, built)
    if a.json:
        print(json.dumps({"settings": vars(a), "setup_seconds": round(built, 1), "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
