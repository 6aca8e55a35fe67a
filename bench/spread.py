"""The synthetic-world proof under what another machine brings: the demo's recipe over init seeds x world
seeds x CPU kernel settings, and the spread of what it learns (issue: "learning that holds on any machine").

    python bench/spread.py                                   # 5 init seeds x 2 worlds x 3 kernels (+ DAP)
    python bench/spread.py --seeds 0,1 --worlds 0 --settings mkl-compatible,mkl-avx2,threads-2
    python bench/spread.py --demo-args "--steps 1000 --batch 64"   # another recipe, same grid

A run is the demo's own commands (examples/demo.py `--synthetic`): per world seed W, `data synthetic --seed W`,
landmarks, labels and build-sft once; per init seed S, `init-model --seed S`; per setting, the CoT finetune
(`--seed S`), its rollout and score under that setting's environment. Another CPU changes float rounding
through the kernels torch picks (`ATEN_CPU_CAPABILITY`), MKL's code path (`MKL_CBWR`) and the number of
threads (the order of a sum): each setting here is one of them, on this machine (on a CPU without AVX-512,
leave `avx512` out). DAP runs once per world and --dap-seeds init seed (the first setting). A run "forms the
lookup" when the mean training loss of 50 steps falls under --formed-loss (the completion's tokens are then
right but for the letter's ~1/20: a run that never
learns which option shows the imagination stays near 0.03); its step is printed.

A killed bench resumes: a finished run (its row.json) is not redone; `--finished-only` prints the table of the
runs finished so far without running any. Not part of `make bench` (30 demo
finetunes: about 1.5 h on two cores, two runs at a time, one thread each).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from learnability import ints, load_demo  # bench/ is the script's own folder on sys.path

from navcot_cli.files.atomic import write_json

REPO = Path(__file__).resolve().parents[1]
SETTINGS = {  # each: the environment a run gets on top of one thread (OMP/MKL_NUM_THREADS=1)
    "native": {},  # what torch and MKL pick on this CPU
    "default": {"ATEN_CPU_CAPABILITY": "default"},  # torch's unvectorised kernels
    "avx2": {"ATEN_CPU_CAPABILITY": "avx2"},
    "avx512": {"ATEN_CPU_CAPABILITY": "avx512"},
    "mkl-compatible": {"MKL_CBWR": "COMPATIBLE"},
    "mkl-avx2": {"MKL_CBWR": "AVX2"},
    "threads-2": {"OMP_NUM_THREADS": "2", "MKL_NUM_THREADS": "2"},  # the finetune (the rollout runs --threads 1)
}
WORLD_FILES = ("data", "landmarks_val_unseen.jsonl", "labels_val_unseen.jsonl") + tuple(
    f"{p}_{s}.jsonl" for p in ("sft", "sft_dap") for s in ("train", "val_unseen")
)


def prepare_world(demo, navcot, root: Path, world: int, a) -> tuple[Path, dict]:
    """One world's data, labels and SFT files (both tasks), and its random walk's row."""
    wdir = root / f"world-{world}"
    if not (wdir / "random_walk.row.json").exists():
        shutil.rmtree(wdir, ignore_errors=True)  # a kill during the data stages: this world again
        wdir.mkdir(parents=True)
        scans = (a.scans, a.unseen_scans)
        demo.make_data_folder(navcot, wdir / "data", True, a.train_paths, a.val_paths, scans, world)
        demo.build_data(navcot, wdir, wdir / "data", True, a.template)
        (name, walk), _ = demo.baselines(navcot, wdir, wdir / "data")
        write_json(wdir / "random_walk.row.json", demo.score(navcot, name, walk, wdir / "data"))
    return wdir, json.loads((wdir / "random_walk.row.json").read_text())


def prepare_seed(demo, navcot, wdir: Path, seed: int, size: str) -> Path:
    """A run folder for one init seed on one world: the world's files linked in, its own backbone."""
    run = wdir / f"seed-{seed}"
    if not (run / "model" / "config.json").exists():
        shutil.rmtree(run, ignore_errors=True)
        run.mkdir()
        for name in WORLD_FILES:
            (run / name).symlink_to(Path("..") / name)
        demo.init_model(navcot, run, size, dap=True, seed=seed)
    return run


def formed_at(history: list[dict], threshold: float, window: int = 50) -> int | None:
    """The first step at which the mean loss of the last `window` steps is under `threshold` (None: never)."""
    losses = [h["loss"] for h in history]
    for i in range(window, len(losses) + 1):
        if statistics.fmean(losses[i - window : i]) < threshold:
            return i
    return None


def reads_the_options(reasoning: Path) -> dict:
    """How the agent reads its options at rollout, on every step with an imagined word (not stop): the share
    whose chosen option shows the word (the lookup), and the share where some option shows it at all."""
    chosen = shown = steps = 0
    for line in reasoning.read_text().splitlines():
        s = json.loads(line)
        word = (s.get("parsed") or {}).get("imagination")
        if not word or word == "stop" or s["resolution"] == "forced_stop":
            continue
        having = {o["letter"] for o in s["options"] if word in o["text"]}
        steps, shown, chosen = steps + 1, shown + bool(having), chosen + (s["action"] in having)
    return {"lookup": chosen / steps if steps else None, "word_shown": shown / steps if steps else None}


def agent_run(demo, run: Path, task: str, setting: str, a) -> dict:
    """One finetune + rollout + score under `setting`'s environment; its row is kept in row.json."""
    out = run / f"{task}-{setting}"
    done = out / "row.json"
    if done.exists():
        return json.loads(done.read_text())
    shutil.rmtree(out, ignore_errors=True)  # a kill inside the run: redo it whole
    out.mkdir()
    seed = int(run.name.split("-")[1])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", **SETTINGS[setting]}
    schedule = demo.schedule_flags(a)
    steps = a.steps if task == "cot" else a.dap_steps
    preds, reasoning = out / "predictions.json", out / "reasoning.jsonl"
    commands = [
        demo.finetune_command(run, task, steps, a.batch, a.lr, out / "finetune", seed, schedule),
        demo.rollout_command(run, run / "data", task, out / "finetune", preds, reasoning, a.template),
        demo.score_command(preds, run / "data"),
    ]
    t0, seconds = time.perf_counter(), []
    for args in commands:
        _, argv = demo.Pipeline._command(args)
        r = subprocess.run(argv, env=env, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"spread: {out}: {' '.join(map(str, args[:1]))} failed:\n{r.stderr[-2000:]}")
        seconds.append(round(time.perf_counter() - t0, 1))
    row = demo.agent_row(task, json.loads(r.stdout), preds, reasoning)
    card = json.loads((out / "finetune" / "run_card.json").read_text())
    row.update(
        world=run.parent.name,
        seed=seed,
        setting=setting,
        task=task,
        action_acc=card["metrics"]["action_acc"],
        imagination_acc=card["metrics"].get("imagination_acc"),
        formed_at=formed_at(card["history"], a.formed_loss) if task == "cot" else None,
        **(reads_the_options(reasoning) if task == "cot" else {}),
        final_loss=statistics.fmean(h["loss"] for h in card["history"][-50:]),
        finetune_s=seconds[0],
        seconds=seconds[-1],
    )
    write_json(done, row, indent=1)  # atomic: a kill leaves no half row for the resume to read
    print(
        f"spread: {run.parent.name} seed {seed} {setting:14} {task}: SR {row['sr']:.2f} "
        f"(teacher-forced action {row['action_acc']:.2f}, lookup formed at step {row['formed_at']}), "
        f"{row['seconds']:.0f} s",
        flush=True,
    )
    return row


def summary(rows: list[dict], walks: dict[str, dict], bar: tuple[float, float]) -> dict:
    cot = [r for r in rows if r["task"] == "cot"]
    dap = {(r["world"], r["seed"]): r["sr"] for r in rows if r["task"] == "dap"}
    srs = sorted(r["sr"] for r in cot)
    clears = [r for r in cot if r["sr"] >= bar[0] and r["sr"] >= walks[r["world"]]["sr"] + bar[1]]
    return {
        "runs": len(cot),
        "sr_min": srs[0],
        "sr_median": statistics.median(srs),
        "sr_max": srs[-1],
        "clear_the_bar": len(clears),
        "formed_lookup": sum(r["formed_at"] is not None for r in cot),
        "formed_at_max": None if any(r["formed_at"] is None for r in cot) else max(r["formed_at"] for r in cot),
        "dap_below_cot": sum(dap[(r["world"], r["seed"])] < r["sr"] for r in cot if (r["world"], r["seed"]) in dap),
        "dap_runs": len(dap),
    }


def print_table(rows: list[dict], walks: dict[str, dict], s: dict, bar: tuple[float, float]) -> None:
    print(f"\n{'world':9}{'seed':>5}{'setting':>16}{'task':>6}{'SR':>8}{'nDTW':>8}{'walk SR':>9}{'action':>8}"
          f"{'imag.':>7}{'formed at':>11}{'lookup':>8}{'seconds':>9}")  # fmt: skip
    for r in sorted(rows, key=lambda r: (r["task"] != "cot", r["world"], r["seed"], r["setting"])):
        im = "-" if r["imagination_acc"] is None else f"{r['imagination_acc']:.2f}"
        print(
            f"{r['world']:9}{r['seed']:5}{r['setting']:>16}{r['task']:>6}{r['sr']:8.2f}{r['ndtw']:8.2f}"
            f"{walks[r['world']]['sr']:9.2f}{r['action_acc']:8.2f}{im:>7}{str(r['formed_at'] or 'never'):>11}"
            f"{'-' if r.get('lookup') is None else format(r['lookup'], '8.1%'):>8}{r['seconds']:9.0f}"
        )
    print(
        f"\nCoT over {s['runs']} runs: SR min {s['sr_min']:.2f} / median {s['sr_median']:.2f} / max {s['sr_max']:.2f}; "
        f"{s['clear_the_bar']} of {s['runs']} clear the bar (SR >= {bar[0]:g} and >= the walk + {bar[1]:g}); "
        f"{s['formed_lookup']} formed the lookup (the last at step {s['formed_at_max'] or 'never'}); DAP below CoT in "
        f"{s['dap_below_cot']} of the runs with a DAP row ({s['dap_runs']} DAP runs)"
    )


def markdown(rows: list[dict], walks: dict[str, dict], s: dict) -> str:
    """The CoT runs as a markdown table, one row per world and init seed, a column pair per setting."""
    settings = sorted({r["setting"] for r in rows if r["task"] == "cot"})
    cells = {(r["world"], r["seed"], r["setting"], r["task"]): r for r in rows}
    head = "| world | init seed | walk SR | " + " | ".join(f"CoT SR ({k}) | formed at" for k in settings)
    lines = [head + " | DAP SR |", "|" + "---|" * (3 + 2 * len(settings) + 1)]
    for world, seed in sorted({(r["world"], r["seed"]) for r in rows}):
        out = [world, str(seed), f"{walks[world]['sr']:.2f}"]
        for k in settings:
            r = cells.get((world, seed, k, "cot"))
            out += [f"{r['sr']:.2f}", str(r["formed_at"] or "never")] if r else ["–", "–"]
        dap = [r for (w, sd, _, t), r in cells.items() if (w, sd, t) == (world, seed, "dap")]
        out.append(f"{dap[0]['sr']:.2f} ({dap[0]['setting']})" if dap else "–")
        lines.append("| " + " | ".join(out) + " |")
    return "\n".join(lines) + "\n"


def check_recipe(root: Path, recipe: dict) -> None:
    """A runs folder holds one recipe's rows (they are resumed by name): another recipe is refused, not mixed in."""
    card = root / "recipe.json"
    if card.exists():
        old = json.loads(card.read_text())
        changed = [k for k in recipe if old.get(k) != recipe[k]]
        if changed:
            k = changed[0]
            raise SystemExit(
                f"spread: {root} holds the runs of another recipe ({k} {old.get(k)!r}, now {recipe[k]!r}): "
                "give another --runs-dir"
            )
    else:
        root.mkdir(parents=True, exist_ok=True)
        write_json(card, recipe, indent=1)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4", help="init seeds (init-model and finetune --seed)")
    ap.add_argument("--worlds", default="0,1", help="world seeds (data synthetic --seed)")
    ap.add_argument("--settings", default="default,avx2,avx512", help=f"of {', '.join(SETTINGS)}")
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time, one thread each (default 2)")
    ap.add_argument("--dap-seeds", default="0,1", help="init seeds that also train DAP ('' for none)")
    ap.add_argument("--formed-loss", type=float, default=0.02, help="the loss under which the lookup has formed")
    ap.add_argument("--demo-args", default="", help="examples/demo.py arguments that change the recipe")
    ap.add_argument("--runs-dir", type=Path, default=REPO / "runs" / "spread")
    ap.add_argument("--finished-only", action="store_true", help="run nothing: the table of the runs finished so far")
    a = ap.parse_args(argv)
    unknown = [s for s in a.settings.split(",") if s not in SETTINGS]
    if unknown:
        raise SystemExit(f"spread: unknown --settings {', '.join(unknown)} (known: {', '.join(SETTINGS)})")
    demo = load_demo()
    recipe = demo.recipe_args(["--synthetic", *a.demo_args.split()])  # the demo's --synthetic recipe
    for k, v in vars(recipe).items():
        if not hasattr(a, k):
            setattr(a, k, v)
    settings = a.settings.split(",")
    navcot = demo.Pipeline()
    root = a.runs_dir.resolve()
    if not a.finished_only:  # (the threshold too: each row.json keeps the step it gave)
        check_recipe(root, {**{k: getattr(a, k) for k in demo.SYNTHETIC}, "formed_loss": a.formed_loss})
    walks, runs = {}, {}
    for world in ints(a.worlds):
        if a.finished_only:  # read what is there, build nothing
            wdir = root / f"world-{world}"
            if (wdir / "random_walk.row.json").exists():
                walks[wdir.name] = json.loads((wdir / "random_walk.row.json").read_text())
                runs.update({(seed, world): wdir / f"seed-{seed}" for seed in ints(a.seeds)})
            continue
        wdir, walks[f"world-{world}"] = prepare_world(demo, navcot, root, world, a)
        for seed in ints(a.seeds):
            runs[(seed, world)] = prepare_seed(demo, navcot, wdir, seed, a.size)
    # seed by seed (CoT on every world and setting, then its DAP), so that a bench stopped early has whole seeds
    jobs = []
    for seed in ints(a.seeds):
        mine = [k for k in sorted(runs) if k[0] == seed]
        jobs += [(runs[k], "cot", s) for k in mine for s in settings]
        jobs += [(runs[k], "dap", settings[0]) for k in mine if seed in ints(a.dap_seeds)]
    if a.finished_only:  # a bench still running, or stopped: the table of the runs it has finished
        rows = []
        for run, task, s in jobs:
            if (done := run / f"{task}-{s}" / "row.json").exists():
                rows.append(json.loads(done.read_text()))
                if task == "cot" and "lookup" not in rows[-1]:  # a row from before the lookup column
                    rows[-1].update(reads_the_options(done.parent / "reasoning.jsonl"))
    else:
        print(f"spread: {len(jobs)} runs, {a.jobs} at a time", file=sys.stderr, flush=True)
        with ThreadPoolExecutor(a.jobs) as pool:
            rows = list(pool.map(lambda job: agent_run(demo, *job, a), jobs))
    if not any(r["task"] == "cot" for r in rows):
        raise SystemExit("spread: no CoT run has finished yet")
    bar = (60.0, 30.0)
    s = summary(rows, walks, bar)
    print_table(rows, walks, s, bar)
    result = {"recipe": {k: getattr(a, k) for k in demo.SYNTHETIC}, "summary": s, "walks": walks, "rows": rows}
    out = root / ("spread-finished.json" if a.finished_only else "spread.json")
    out.write_text(json.dumps(result, indent=1) + "\n")
    out.with_suffix(".md").write_text(markdown(rows, walks, s))
    print(f"-> {out} and {out.with_suffix('.md').name}")
    return result


if __name__ == "__main__":
    main()
