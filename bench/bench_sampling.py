"""Cost of generate-then-select: K sampled chains per decision (vote, and verify) against one greedy rollout and
against K independent greedy rollouts, same model, same episodes, one run.

K samples of one prompt share its prefix: the hf backend prefills each distinct prompt once and the K copies
find its key/value blocks in the prefix cache, so only decoding grows with K. Target (issue: generate, then
verify): K = 4 at most 2x one greedy rollout. "K x greedy" is what K independent greedy rollouts cost.

Usage: python bench/bench_sampling.py [--episodes 12] [--ks 1,4,8] [--run runs/demo-...] [--threads 1]
With --run (a demo run folder: model/ + finetune/) the trained model writes real chains; without it, a random
tiny model on the synthetic world (timing only: it writes to the token budget every time).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


def setup(tmp: Path, run: Path | None):
    from navcot_cli.datasets import load_episodes
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.models.weights.tiny import make_tiny_llama

    if run is not None:
        return run / "data", run / "model", run / "finetune"
    make_synthetic_world(tmp / "world", seed=0)
    texts = [e.instruction for e in load_episodes(tmp / "world", "r2r", "train")]
    return tmp / "world", make_tiny_llama(tmp / "model", texts, hidden_size=128, num_layers=4, seed=0), None


def one(data, model, adapter, tmp, name, episodes, threads, **kw) -> tuple[float, int]:
    from navcot_cli.models.backends.hf_local import TransformersBackend
    from navcot_cli.navigation.loop import run_rollout
    from navcot_cli.navigation.rollout import RolloutConfig

    backend = TransformersBackend(model, adapter=adapter, threads=threads)
    cfg = RolloutConfig(split="val_unseen", limit=episodes, quiet=True, **kw)
    t = time.perf_counter()
    res = run_rollout(data, tmp / f"{name}.json", cfg, backend)
    return time.perf_counter() - t, res.decisions


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--ks", default="1,4,8")
    ap.add_argument("--run", type=Path, help="a demo run folder (model/, finetune/, data/)")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    ks = [int(k) for k in a.ks.split(",")]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        data, model, adapter = setup(tmp, a.run)
        base_s, base_n = one(data, model, adapter, tmp, "greedy", a.episodes, a.threads)
        rows = [("greedy (K=1, T=0)", base_s, base_n, 1.0)]
        for k in ks:
            kw = dict(samples=k, temperature=0.8, top_p=0.95, seed=0)
            s, n = one(data, model, adapter, tmp, f"vote{k}", a.episodes, a.threads, **kw)
            rows.append((f"vote K={k}", s, n, float(k)))
            if k > 1:
                s, n = one(data, model, adapter, tmp, f"verify{k}", a.episodes, a.threads, select="verify", **kw)
                rows.append((f"verify K={k} (TFV only)", s, n, float(k)))
    print(f"{a.episodes} val_unseen episodes, {'trained model ' + str(a.run) if a.run else 'random tiny model'}")
    print(f"{'':26}{'wall s':>8}{'decisions':>11}{'ms/decision':>13}{'vs greedy':>11}{'vs K x greedy':>15}")
    per = base_s / max(1, base_n)
    out = []
    for name, s, n, k in rows:
        ms = 1000 * s / max(1, n)
        ratio = (s / max(1, n)) / per
        print(f"{name:26}{s:8.2f}{n:11d}{ms:13.1f}{ratio:10.2f}x{ratio / k:14.2f}x")
        out.append({"run": name, "seconds": s, "decisions": n, "ms_per_decision": ms, "vs_greedy": ratio})
    print(json.dumps(out), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
