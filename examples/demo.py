"""`make demo`: the whole NavCoT pipeline, command by command, on a small slice of R2R.

    landmarks -> imagination labels -> build-sft -> init-model + finetune -> rollout -> score

Every stage runs as the `navcot` command a user would type (printed before it runs), and
every output stays in one run folder, `runs/demo-<timestamp>/`. The data is a small real
slice of R2R when the data folder is found ($NAVCOT_DATA, else ../shared/data next to the
repository, else ./data); without it, a small synthetic world that navcot generates (the one
the tests use), and the demo says so. The slice is written as a data folder of its own
(`data/`: the real connectivity and captions linked in, R2R split files with only the
sliced paths), so the scorer scores exactly the episodes rolled out.

Usage: python examples/demo.py [--runs-dir runs] [--train-paths 120] [--val-paths 40] [--steps 300] [--synthetic]
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NAVCOT = str(Path(sys.executable).parent / "navcot")


def find_data() -> Path | None:
    """$NAVCOT_DATA, else ../shared/data beside the repo (as the tests look), else ./data; it needs R2R/."""
    from navcot_cli.datadir import find_data_dir

    return find_data_dir(REPO, extra=(Path("data"),), need=("connectivity", "R2R"))


def slice_real(src: Path, dst: Path, train_paths: int, val_paths: int) -> str:
    """A data folder with the first N train paths and M val_unseen paths of the real R2R."""
    (dst / "R2R").mkdir(parents=True, exist_ok=True)
    for name in ("connectivity", "captions", "REVERIE"):
        if (src / name).exists() and not (dst / name).exists():
            (dst / name).symlink_to((src / name).resolve())
    for split, n in (("train", train_paths), ("val_unseen", val_paths)):
        entries = json.loads((src / "R2R" / f"R2R_{split}.json").read_text())
        (dst / "R2R" / f"R2R_{split}.json").write_text(json.dumps(entries[:n]))
    return f"real R2R from {src}: first {train_paths} train paths, first {val_paths} val_unseen paths (3 instructions each)"


def navcot(*args, log: list, quiet_json: bool = False) -> dict | None:
    cmd = [NAVCOT, *map(str, args)]
    shown = "navcot " + " ".join(shlex.quote(str(a)) for a in args)
    print(f"\n$ {shown}", flush=True)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, stdout=subprocess.PIPE if quiet_json else None, text=True)
    dt = time.perf_counter() - t0
    log.append({"command": shown, "seconds": round(dt, 1), "exit": r.returncode})
    if r.returncode != 0:
        sys.exit(f"demo: step failed (exit {r.returncode}): {shown}")
    print(f"  ({dt:.1f} s)", flush=True)
    return json.loads(r.stdout) if quiet_json else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-dir", type=Path, default=Path("runs"))
    ap.add_argument("--train-paths", type=int, default=120)
    ap.add_argument("--val-paths", type=int, default=40)
    ap.add_argument("--steps", type=int, default=300, help="finetune optimizer steps (300 x 8 learns the CoT format and to stop)")
    ap.add_argument("--batch", type=int, default=8, help="finetune global batch")
    ap.add_argument("--size", default="small", help="init-model size: tiny or small")
    ap.add_argument("--synthetic", action="store_true", help="use the synthetic world even if real data is found")
    a = ap.parse_args()

    t_start = time.perf_counter()
    run = a.runs_dir / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    data = run / "data"
    run.mkdir(parents=True)
    log: list = []
    src = None if a.synthetic else find_data()
    if src is not None:
        what = slice_real(src, data, a.train_paths, a.val_paths)
    else:
        print("demo: no R2R data folder found ($NAVCOT_DATA, ../shared/data, ./data): "
              "using a small SYNTHETIC world that navcot generates instead", flush=True)
        navcot("data", "synthetic", "--out", data, "--scans", 6, "--train-paths", a.train_paths,
               "--val-paths", a.val_paths, log=log)
        what = f"synthetic world (navcot data synthetic): {a.train_paths} train paths, {a.val_paths} val_unseen paths"
    print(f"demo: {what}\ndemo: run folder {run}", flush=True)
    d = ["--data-dir", data]
    q = ["--quiet"]

    for split in ("train", "val_unseen"):
        navcot("extract-landmarks", "--split", split, *d, "--out", run / f"landmarks_{split}.jsonl", *q, log=log)
        navcot("label-imagination", "--split", split, *d, "--landmarks", run / f"landmarks_{split}.jsonl",
               "--captions", "langnav", "--out", run / f"labels_{split}.jsonl", *q, log=log)
        navcot("build-sft", "--split", split, *d, "--tasks", "cot", "--labels", run / f"labels_{split}.jsonl",
               "--out", run / f"sft_{split}.jsonl", *q, log=log)
    navcot("init-model", "--sft", run / "sft_train.jsonl", "--out", run / "model", "--size", a.size,
           "--bench-steps", 0, log=log)
    navcot("finetune", "--model", run / "model", "--train", run / "sft_train.jsonl", "--eval", run / "sft_val_unseen.jsonl",
           "--tasks", "cot", "--method", "full", "--max-steps", a.steps, "--global-batch", a.batch, "--lr", "3e-3", "--warmup-frac", "0.1", "--eval-limit", 48, "--out", run / "finetune",
           *q, log=log)
    navcot("rollout", "--split", "val_unseen", *d, "--model", run / "model", "--adapter", run / "finetune",
           "--out", run / "predictions.json", "--reasoning", run / "reasoning.jsonl", "--threads", 1, *q, log=log)
    navcot("score", run / "predictions.json", "--split", "val_unseen", *d, log=log)
    summary = {"data": what, "run": str(run), "seconds": round(time.perf_counter() - t_start, 1), "stages": log}
    (run / "demo_summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(f"\ndemo: done in {summary['seconds']:.0f} s; every output is in {run}/ (demo_summary.json lists the commands)")


if __name__ == "__main__":
    main()
