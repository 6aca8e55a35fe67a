"""Our rollout vs a loop written the released NavCoT code's way, same model, same episodes.

The released loop (finetune_src/r2r + LLaMA2-Accessory `MetaModel.generate`):
  * fixed batches of 32 episodes, each batch runs until all 32 have stopped;
  * every step prompts all 32, finished episodes included (their answers are thrown away);
  * always decodes 64 new tokens past the longest prompt (eos does not stop a batch; the
    text is cut at eos afterwards), no constraint on the action letter;
  * a random action on a parse failure -- replaced here by our resolution (score the letters
    after "Action:") so that the two loops' trajectories are comparable.
Ours: episodes in flight step together, finished ones leave and new ones join (batch 64),
each sequence stops at its own `Action: X` and leaves the decoding batch, the letter after
"Action:" is constrained, and a prompt reuses the key/value states of the prefix it shares
with earlier prompts (the in-context example, the episode's instruction; `--prefix-cache-mb`).

Under greedy decoding the trajectories should be the same; a difference can come from
(1) floating-point: the same prompt padded to another batch width, or its prefix's keys and
values computed in another batch, gives logits that differ in the last bits, which can flip a
near-tie; (2) a parse failure resolved from a re-tokenized prefix (released loop) vs the
constrained letter at the same position (ours).

Usage: python bench/bench_rollout.py [--run runs/demo-...] [--episodes 200] [--data-dir DIR] [--ablate]
Uses the newest demo run folder (model/ + finetune/) under runs/ or /work/runs; without one,
a random tiny model (timing only: it never writes a CoT).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def find_data() -> Path | None:
    from navcot_cli.datadir import find_data_dir

    return find_data_dir(REPO)


def newest_demo_run() -> Path | None:
    runs = [
        p
        for d in (REPO / "runs", REPO.parent.parent / "runs", Path("/work/runs"))
        if d.is_dir()
        for p in d.glob("demo-*")
        if (p / "finetune" / "run_card.json").exists()
    ]
    return max(runs, key=lambda p: p.stat().st_mtime) if runs else None


def released_loop(builder, backend, episodes, cfg, batch: int = 32, new_tokens: int = 64):
    """The released code's loop; returns ({instr_id: trajectory}, decisions, prompts sent)."""
    from navcot_cli.navigation.decision import NO_PARSE, Decision, decide

    trajs, decisions, sent = {}, 0, 0
    for b in range(0, len(episodes), batch):
        runs = [builder.start(k, e) for k, e in episodes[b : b + batch]]
        for t in range(cfg.max_moves + 1):
            opts = [builder.options(r) for r in runs]
            prompts = [builder.prompt(r, o) for r, o in zip(runs, opts)]
            ds = decide(backend, prompts, opts, cfg.mode, new_tokens)  # all of them, ended or not
            sent += len(prompts)
            for r, o, p, d in zip(runs, opts, prompts, ds):
                if r.done:
                    continue  # the released code keeps prompting it and ignores the answer
                if t >= cfg.max_moves:
                    builder.apply(r, o, None, Decision("", NO_PARSE, "A", "forced_stop"))
                else:
                    builder.apply(r, o, p, d)
                    decisions += 1
            if all(r.done for r in runs):
                break
        trajs.update({r.ep.instr_id: r.trajectory for r in runs})
    return trajs, decisions, sent


class ReleasedStyleGenerate:
    """LLaMA2-Accessory's way: `model.generate` over the whole batch, always `new_tokens` tokens
    (eos does not stop it; the text is cut at eos afterwards), no letter constraint."""

    def __init__(self, ours):
        self.model, self.tok, self.pick_letter = ours.model, ours.tok, ours.pick_letter
        self.name = "released-style"
        self.tok.padding_side = "left"  # generate() appends on the right

    def generate(self, prompts, max_new_tokens, stop=None, letters=None):
        import torch

        from navcot_cli.models.base import Generation, finish_text

        enc = self.tok(list(prompts), return_tensors="pt", padding=True)
        never = self.tok.pad_token_id  # an id that is never generated stands in for eos
        with torch.inference_mode():
            out = self.model.generate(
                **enc,
                max_new_tokens=max_new_tokens,
                min_new_tokens=max_new_tokens,
                do_sample=False,
                eos_token_id=never,
                pad_token_id=never,
            )
        gens = []
        for row in out[:, enc["input_ids"].shape[1] :].tolist():
            if self.tok.eos_token_id in row:
                row = row[: row.index(self.tok.eos_token_id)]
            gens.append(Generation(finish_text(self.tok.decode(row, skip_special_tokens=True), stop, letters)))
        return gens


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, help="demo run folder with model/ and finetune/")
    ap.add_argument("--model", type=Path, help="a model folder (instead of --run)")
    ap.add_argument("--adapter", type=Path, help="a finetune run folder for --model")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--data-dir", type=Path)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--ablate", action="store_true", help="also time ours without the prefix cache and/or the drafts")
    ap.add_argument(
        "--repeat", type=int, default=1, help="interleaved runs of each loop; medians are reported (README: 3)"
    )
    a = ap.parse_args()

    import torch

    from navcot_cli.env import NavGraphs
    from navcot_cli.models.backends.hf_local import TransformersBackend
    from navcot_cli.navigation.agent import AgentSteps
    from navcot_cli.navigation.loop import run_rollout, select_episodes
    from navcot_cli.navigation.rollout import RolloutConfig
    from navcot_cli.text.captions import CaptionStore

    torch.set_num_threads(a.threads)
    tmp = Path(tempfile.mkdtemp(prefix="bench_rollout_"))
    data = a.data_dir or find_data()
    if data is None:
        from navcot_cli.datasets.synthetic import make_synthetic_world

        data = tmp / "synthetic"
        make_synthetic_world(data, val_paths=max(1, a.episodes // 3 + 1))
        print("no real data found: synthetic world", file=sys.stderr)
    run = None if a.model else (a.run or newest_demo_run())
    if a.model:
        model, adapter = a.model, a.adapter
        what = f"model {a.model} (adapter {a.adapter})"
    elif run is not None:
        model, adapter = run / "model", run / "finetune"
        what = f"trained model from {run}"
    else:
        from navcot_cli.datasets import load_episodes
        from navcot_cli.models.weights.tiny import make_tiny_llama

        texts = [e.instruction for e in load_episodes(data, "r2r", "val_unseen")[:500]]
        model, adapter = make_tiny_llama(tmp / "tiny", texts), None
        what = "random tiny model (no demo run found: timing only, it writes no CoT)"

    cfg = RolloutConfig(split="val_unseen", limit=a.episodes, batch_size=64, max_new_tokens=64, quiet=True).resolved()
    builder = AgentSteps(NavGraphs.from_data_dir(data), CaptionStore.open(cfg.captions, data_dir=data), cfg)
    episodes = select_episodes(data, cfg)
    naive_be = ReleasedStyleGenerate(TransformersBackend(model, adapter, threads=a.threads, prefix_cache_mb=0))
    variants = [("ours", {})]
    if a.ablate:  # what each part of ours is worth
        variants += [
            ("ours, no prefix cache", dict(prefix_cache_mb=0)),
            ("ours, no drafts", dict(lookahead=0)),
            ("ours, neither", dict(prefix_cache_mb=0, lookahead=0)),
        ]
    times: dict[str, list[float]] = {name: [] for name, _ in [("released-style", {})] + variants}
    runs = {}
    # Interleaved repeats, medians reported: this shared machine's speed drifts by +-20% over minutes.
    for rep in range(a.repeat):
        t0 = time.perf_counter()
        naive, naive_dec, sent = released_loop(builder, naive_be, episodes, cfg)
        times["released-style"].append(time.perf_counter() - t0)
        for v, (name, kw) in enumerate(variants):
            be = TransformersBackend(model, adapter, threads=a.threads, **kw)  # fresh: nothing cached from before
            out = tmp / f"run{rep}_{v}.json"  # a new file: a rerun into the same one would resume it
            res = run_rollout(data, out, cfg, be, reasoning=out.with_suffix(".steps.jsonl"))
            times[name].append(res.seconds)  # the episode loop alone, as the released loop's (no loading, no scoring)
            runs[name] = (res, be, {p["instr_id"]: p["trajectory"] for p in json.loads(out.read_text())}, out)
    med = {k: statistics.median(v) for k, v in times.items()}
    res, ours_be, ours, ours_out = runs["ours"]
    t_naive, t_ours = med["released-style"], med["ours"]

    # compared as data: the released loop keeps (vp, heading, elevation) tuples, ours come back from
    # JSON as lists (comparing the two as they are counted no trajectory as identical)
    as_data = lambda t: json.loads(json.dumps(t))  # noqa: E731
    same = sum(as_data(ours[k]) == as_data(naive[k]) for k in ours)
    print(
        f"model: {what}; data: {data}; {len(ours)} val_unseen episodes; torch threads {a.threads}; "
        f"median of {a.repeat} interleaved runs"
    )
    print(f"{'':22}{'released-style':>16}{'ours':>12}")
    print(f"{'episode loop (s)':22}{t_naive:16.1f}{t_ours:12.1f}")
    print(f"{'decisions':22}{naive_dec:16d}{res.decisions:12d}")
    print(f"{'prompts sent':22}{sent:16d}{res.decisions:12d}")
    print(f"{'decisions / s':22}{naive_dec / t_naive:16.2f}{res.decisions / t_ours:12.2f}")
    print(f"speed-up: {t_naive / t_ours:.1f}x   identical trajectories: {same}/{len(ours)}")
    st = ours_be.store
    print(
        f"prompt tokens: {st.hit_tokens + st.miss_tokens} "
        f"({st.hit_tokens / max(1, st.hit_tokens + st.miss_tokens):.0%} "
        f"reused from the prefix cache, {st.bytes / 2**20:.0f} MB held at the end)"
    )
    print(f"our resolutions: {res.resolutions}")
    for name, v in times.items():
        print(
            f"{name:24}{med[name]:7.1f} s  speed-up {t_naive / med[name]:4.1f}x   runs: "
            + ", ".join(f"{x:.1f}" for x in v)
        )
    if same != len(ours):
        diff = [k for k in ours if as_data(ours[k]) != as_data(naive[k])][:5]
        print(f"differing episodes (first 5): {diff}")
    roofline(ours_be, res, ours_out.with_suffix(".steps.jsonl"), t_ours, a.threads)


def matmul_flops_per_s(rows: int, hidden: int, inter: int, threads: int) -> float:
    """What this CPU does on the model's own matmul shapes: (rows, hidden) @ (hidden, inter), best of 5."""
    import torch

    torch.set_num_threads(threads)
    x, w = torch.randn(rows, hidden), torch.randn(hidden, inter)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(20):
            x @ w
        best = min(best, (time.perf_counter() - t0) / 20)
    return 2 * rows * hidden * inter / best


def roofline(backend, res, reasoning: Path, seconds: float, threads: int) -> None:
    """Decisions/s against the forward-FLOP bound: every prompt token the prefix cache did not serve and
    every generated token costs 2 x (non-embedding parameters) FLOPs (attention over the context not counted,
    so the bound is generous); at the matmul rate this CPU reaches on the model's shapes, that many
    decisions per second is the limit. The fraction says how much of it the rollout loop gets."""
    model = backend.model
    params = sum(p.numel() for n, p in model.named_parameters() if "embed_tokens" not in n)
    gen = (
        sum(
            len(backend.tok(json.loads(line)["raw_output"], add_special_tokens=False)["input_ids"])
            for line in reasoning.read_text().splitlines()
        )
        if reasoning.exists()
        else 0
    )
    tokens = backend.store.miss_tokens + gen
    c = model.config
    rate = matmul_flops_per_s(64, c.hidden_size, c.intermediate_size, threads)
    flops = 2 * params * tokens
    bound = res.decisions / (flops / rate)  # decisions/s if every FLOP ran at the matmul rate
    print(
        f"roofline: {tokens} tokens computed ({backend.store.miss_tokens} prompt, {gen} generated) x "
        f"{params / 1e6:.2f} M parameters = {flops / 1e9:.1f} GFLOP; this CPU's matmul at the model's shapes: "
        f"{rate / 1e9:.1f} GFLOP/s -> bound {bound:.0f} decisions/s; ours {res.decisions / seconds:.1f}/s = "
        f"{100 * res.decisions / seconds / bound:.1f}% of it"
    )


if __name__ == "__main__":
    main()
