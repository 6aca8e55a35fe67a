"""What the demo's agent learns for its training budget: train paths x CoT optimizer steps, on real R2R.

Each cell is exactly the demo's CoT pipeline (examples/demo.py: the same slice of R2R, labels, SFT files,
`init-model --size small`, full finetune at the demo's lr and batch, one-thread rollout), scored on the
same val_unseen episodes as the random walk. The defaults of `make demo` were chosen from this table
(docs/results/demo-budget-real-r2r.md).

    python bench/demo_budget.py                      # 300/1,000/3,000 paths x 300/1,000/3,000 steps
    python bench/demo_budget.py --paths 1000 --steps 600 --seeds 0,1,2

A killed sweep resumes: a finished cell (its cell.json) is not redone. Not part of `make bench`:
the default grid takes about an hour on two cores.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

from learnability import ints, load_demo  # noqa: E402  (bench/ is the script's own folder on sys.path)


def prepare(demo, navcot, root: Path, paths: int, val_paths: int, size: str) -> tuple[Path, dict]:
    """One demo run folder per number of train paths: data, labels, SFT files, backbone, random walk."""
    run = root / f"paths-{paths}"
    data = run / "data"
    if not (run / "random_walk.row.json").exists():
        shutil.rmtree(run, ignore_errors=True)  # a kill during the data stages: start this folder again
        run.mkdir(parents=True)
        demo.make_data_folder(navcot, data, False, paths, val_paths)
        demo.build_data(navcot, run, data, dap=True)  # the demo's tokenizer also sees the DAP text
        demo.init_model(navcot, run, size, dap=True)
        (name, walk), _ = demo.baselines(navcot, run, data)
        (run / "random_walk.row.json").write_text(json.dumps(demo.score(navcot, name, walk, data)))
    return run, json.loads((run / "random_walk.row.json").read_text())


def cell(demo, navcot, run: Path, steps: int, seed: int, batch: int, lr: float) -> dict:
    """One finetune + rollout + score; its row is kept in cell.json so a rerun skips it."""
    out = run / f"cot-{steps}-seed{seed}"
    done = out / "cell.json"
    if done.exists():
        return json.loads(done.read_text())
    shutil.rmtree(out, ignore_errors=True)  # a kill inside the cell: redo it whole
    t0 = len(navcot.log)
    navcot(*demo.finetune_command(run, "cot", steps, batch, lr, out / "finetune", seed=seed))
    train = navcot.log[-1]
    preds = out / "predictions.json"
    demo.rollout(navcot, run, run / "data", "cot", out / "finetune", preds, out / "reasoning.jsonl")
    row = demo.score(navcot, "navcot CoT", preds, run / "data", out / "reasoning.jsonl")
    card = json.loads((out / "finetune" / "run_card.json").read_text())
    row.update(
        steps=steps,
        seed=seed,
        train_seconds=train["seconds"],
        train_cpu_seconds=train["cpu_seconds"],
        cell_seconds=round(sum(s["seconds"] for s in navcot.log[t0:]), 1),
        tokens_per_s=card["training"]["tokens_per_s"],
    )
    done.write_text(json.dumps(row, indent=1) + "\n")
    return row


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=ints, default=[300, 1000, 3000], help="train paths, comma-separated")
    ap.add_argument("--steps", type=ints, default=[300, 1000, 3000], help="CoT optimizer steps, comma-separated")
    ap.add_argument("--seeds", type=ints, default=[0], help="finetune seeds, comma-separated")
    ap.add_argument("--val-paths", type=int, default=100, help="val_unseen paths (3 episodes each)")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--size", default="small")
    ap.add_argument("--out", type=Path, default=Path("runs/demo_budget"))
    ap.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    a = ap.parse_args(argv)
    demo = load_demo()
    if demo.find_data() is None:
        raise SystemExit("demo_budget: needs the real R2R data folder ($NAVCOT_DATA or ../shared/data)")
    navcot = demo.Pipeline()
    root = a.out / f"val{a.val_paths}-batch{a.batch}-lr{a.lr}-{a.size}"
    t0 = time.perf_counter()
    runs = {p: prepare(demo, navcot, root, p, a.val_paths, a.size) for p in a.paths}
    rows = []
    for steps in a.steps:  # cheapest cells first, so an interrupted sweep has its small budgets
        for p in a.paths:
            for seed in a.seeds:
                run, walk = runs[p]
                row = cell(demo, navcot, run, steps, seed, a.batch, a.lr)
                rows.append({"train_paths": p, **row, "walk_sr": walk["sr"], "walk_ndtw": walk["ndtw"]})
    (root / "budget.json").write_text(json.dumps(rows, indent=1) + "\n")
    if a.json:
        print(json.dumps(rows, indent=1))
    else:
        from rich.console import Console
        from rich.table import Table

        table = Table(
            title=f"demo agent vs training budget: {rows[0]['episodes']} val_unseen episodes, "
            f"batch {a.batch}, lr {a.lr} ({time.perf_counter() - t0:.0f} s this run)"
        )
        for col in (
            "train paths",
            "steps",
            "seed",
            "SR",
            "SPL",
            "nDTW",
            "stops itself",
            "moves",
            "walk SR / nDTW",
            "train s (CPU s)",
            "cell s",
        ):
            table.add_column(col, justify="right")
        for r in rows:
            table.add_row(
                str(r["train_paths"]),
                str(r["steps"]),
                str(r["seed"]),
                f"{r['sr']:.2f}",
                f"{r['spl']:.2f}",
                f"{r['ndtw']:.2f}",
                f"{r['stop_rate']:.0f}%",
                f"{r['moves']:.1f}",
                f"{r['walk_sr']:.2f} / {r['walk_ndtw']:.2f}",
                f"{r['train_seconds']:.0f} ({r['train_cpu_seconds']:.0f})",
                f"{r['cell_seconds']:.0f}",
            )
        Console(width=160).print(table)
    return rows


if __name__ == "__main__":
    main()
