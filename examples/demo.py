"""`make demo`: the whole NavCoT pipeline, command by command, ending on the agent beside its yardsticks.

    landmarks -> imagination labels -> build-sft -> init-model + finetune (CoT, and DAP)
      -> rollout -> baselines (random walk, shortest-path oracle) -> one comparison table -> report

Every stage runs as the `navcot` command a user would type (printed before it runs), and every
output stays in one run folder, `runs/demo-<timestamp>/`. The data is a small real slice of R2R
when the data folder is found ($NAVCOT_DATA, else ../shared/data next to the repository, else
./data); without it, a small synthetic world that navcot generates (the one the tests use), and
the demo says so. The slice is written as a data folder of its own (`data/`: the real
connectivity and captions linked in, R2R split files with only the sliced paths), so every agent
is scored on exactly the same episodes.

The defaults are the measured ones (docs/results/demo-budget-real-r2r.md; `bench/demo_budget.py` reruns
the sweep): the best budget that keeps the demo under 8 minutes on 2 cores.

Usage: python examples/demo.py [--synthetic] [--quick] [--train-paths N] [--steps N] [--dap-steps N] ...
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MAX_MOVES = 15  # R2R's step limit: an episode with this many moves was stopped by the limit, not the agent

# The measured defaults: the budget of the best cell of `python bench/demo_budget.py` (README) that keeps the
# demo under 8 minutes on 2 cores (3,000 paths x 1,000 steps), trained with the recipe the synthetic world
# found (NavCoT's query without its one-shot example, clip 1, no decay, 5% warm-up): on this slice it gives
# SR 13.00 / 9.67 on seeds 0 / 1 where the sweep's recipe gave 8.67 / 6.67 (docs/results/demo-budget-real-r2r.md).
# --quick is the CI smoke run on the synthetic world.
DEFAULTS = dict(
    train_paths=3000,
    val_paths=100,
    steps=1000,
    dap_steps=300,
    batch=8,
    lr=3e-3,
    size="small",
    scans=72,
    unseen_scans=11,
    template="navcot-no-example",
    warmup=0.05,
    grad_clip=1.0,  # finetune's default is 2.0
    weight_decay=0.0,  # finetune's default is 0.02
    min_lr=5e-6,
)
# --synthetic (or no data found): the synthetic world, a budget that keeps the whole demo under 10 minutes
# on 2 cores (README, "The synthetic world: does the chain teach?"). What it takes for a backbone from scratch
# to learn the chain there, each measured: 1,000 scans (on 4 train scans, or 61, a backbone learns the rooms'
# doors by heart before the rule), NavCoT's query without its one-shot example (which the backbone cannot
# read, and which cost it most of its imagination) and with the options last (with the history between them
# and the answer, the backbone does not learn which option shows the imagined word), the mini-conv backbone
# (convolutions carry each option's letter to its words; two attention layers after them make the
# imagination's two hops: the history's landmark, then the next one in the instruction), clip 1, no decay, and
# 2,000 steps x 32 rather than 1,000 x 64: the lookup of the option that shows the imagined word forms after a
# plateau on the options' direction words, whose length the CPU's rounding decides (bench/spread.py).
SYNTHETIC = dict(
    train_paths=3000,
    val_paths=50,
    steps=2000,  # x 32: the examples of 1,000 x 64, twice the optimizer steps (the lookup forms after a plateau)
    dap_steps=2000,  # CoT's budget: the two finetunes run side by side, one core each
    batch=32,
    lr=3e-3,
    size="mini-conv",
    scans=1000,
    unseen_scans=11,
    template="navcot-observation-last",
    warmup=0.05,
    grad_clip=1.0,
    weight_decay=0.0,
    min_lr=5e-6,
)
QUICK = dict(
    train_paths=20, val_paths=6, steps=30, dap_steps=30, batch=4, lr=3e-3, size="tiny", scans=6, unseen_scans=2,
    template="navcot", warmup=0.1, grad_clip=2.0, weight_decay=0.02, min_lr=5e-6,
)  # fmt: skip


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
    return (
        f"real R2R from {src}: first {train_paths} train paths, "
        f"first {val_paths} val_unseen paths (3 instructions each)"
    )


def make_data_folder(
    navcot: Pipeline,
    data: Path,
    synthetic: bool,
    train_paths: int,
    val_paths: int,
    scans: tuple[int, int] = (6, 2),
    world_seed: int = 0,
) -> str:
    """The demo's data folder: a slice of the real R2R when it is found, else the synthetic world (said so)."""
    src = None if synthetic else find_data()
    if src is not None:
        return slice_real(src, data, train_paths, val_paths)
    why = "--synthetic" if synthetic else "no R2R data folder found ($NAVCOT_DATA, ../shared/data, ./data)"
    print(f"demo: {why}: using a SYNTHETIC world that navcot generates", flush=True)
    navcot(
        "data", "synthetic", "--out", data, "--scans", scans[0], "--unseen-scans", scans[1],
        "--train-paths", train_paths, "--val-paths", val_paths, "--seed", world_seed,
    )  # fmt: skip
    return (
        f"synthetic world (navcot data synthetic --seed {world_seed}): {scans[0] - scans[1]} train scans, "
        f"{scans[1]} unseen, {train_paths} train paths, {val_paths} val_unseen paths"
    )


def _children_cpu() -> float:
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


class Pipeline:
    """Runs `navcot` commands, prints each one, and logs its wall time for demo_summary.json."""

    def __init__(self):
        self.log: list[dict] = []

    @staticmethod
    def _command(args: tuple) -> tuple[str, list[str]]:
        """(the command as printed and logged, the argv that runs it with this Python)."""
        shown = "navcot " + " ".join(shlex.quote(str(a)) for a in args)
        return shown, [sys.executable, "-m", "navcot_cli", *map(str, args)]

    def __call__(self, *args, capture: bool = False) -> str:
        shown, cmd = self._command(args)
        print(f"\n$ {shown}", flush=True)
        t0, c0 = time.perf_counter(), _children_cpu()
        r = subprocess.run(cmd, stdout=subprocess.PIPE if capture else None, text=True)
        dt = time.perf_counter() - t0
        # CPU seconds as well as wall: on a shared machine the wall time says more about the neighbours.
        self.log.append(
            {
                "command": shown,
                "seconds": round(dt, 1),
                "cpu_seconds": round(_children_cpu() - c0, 1),
                "exit": r.returncode,
            }
        )
        if r.returncode != 0:
            sys.exit(f"demo: step failed (exit {r.returncode}): {shown}")
        print(f"  ({dt:.1f} s)", flush=True)
        return r.stdout if capture else ""

    def together(self, *commands: tuple) -> None:
        """Run `commands` at once, one thread each, and print each one's output when it ends. At the demo's
        sizes a finetune runs nearly as fast on one thread as on two, with the same losses to the last digit
        (measured), so on 2 cores the pair takes about as long as the longer one alone. Each logged `seconds`
        counts from the common start: the pair's wall time is the larger, not the sum."""
        if len(commands) == 1:
            self(*commands[0])
            return
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        t0 = time.perf_counter()
        failed = []
        running: dict[int, tuple] = {}

        def stop_the_rest():  # on an interrupt or error here: no finetune left holding a core
            for p, _, _ in running.values():
                p.kill()
                p.wait()

        with contextlib.ExitStack() as stack:
            stack.callback(stop_the_rest)
            for args in commands:
                shown, cmd = self._command(args)
                print(f"\n$ {shown} &", flush=True)
                log = stack.enter_context(tempfile.TemporaryFile("w+b"))  # a full pipe would block the child
                p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
                running[p.pid] = (p, shown, log)
            while running:
                time.sleep(0.2)
                for pid in list(running):
                    # our own children only, each with its own CPU time (waiting on any child would reap others')
                    done, status, usage = os.wait4(pid, os.WNOHANG)
                    if done == 0:
                        continue
                    p, shown, log = running.pop(pid)
                    p.returncode = os.waitstatus_to_exitcode(status)
                    dt = time.perf_counter() - t0
                    cpu = round(usage.ru_utime + usage.ru_stime, 1)
                    entry = {"command": shown, "seconds": round(dt, 1), "cpu_seconds": cpu, "exit": p.returncode}
                    self.log.append(entry)
                    log.seek(0)
                    out = log.read().decode(errors="replace")
                    print(f"\n$ {shown}\n{out}  ({dt:.1f} s, beside the others)", flush=True)
                    if p.returncode != 0:
                        failed.append(f"(exit {p.returncode}) {shown}")
        if failed:
            sys.exit("demo: step failed: " + "; ".join(failed))


def agent_row(name: str, scores: dict, predictions: Path, reasoning: Path | None = None) -> dict:
    """One line of the comparison: the scorer's metrics, plus how often the agent stopped by itself.

    With the rollout's reasoning, "stopped by itself" is an episode whose last decision is a stop the
    model chose (read from its answer, or its likeliest letter when none could be read: `constrained`,
    `scored`), not one forced by the move limit or by a server that could not constrain the letter
    (`fallback_stop`); the baselines have no reasoning and stop by construction (fewer than MAX_MOVES moves)."""
    trajectories = [e["trajectory"] for e in json.loads(predictions.read_text())]
    moves = [sum(1 for a, b in zip(t, t[1:]) if a[0] != b[0]) for t in trajectories]
    steps = [json.loads(line) for line in reasoning.read_text().splitlines()] if reasoning is not None else None
    if steps is None:
        stopped = sum(m < MAX_MOVES for m in moves)
    else:
        last: dict[str, dict] = {}
        for step in steps:
            if step["step"] >= last.get(step["instr_id"], {"step": -1})["step"]:
                last[step["instr_id"]] = step
        stopped = sum(
            s["action_viewpoint"] is None and s["resolution"] not in ("forced_stop", "fallback_stop")
            for s in last.values()
        )
    row = {
        "agent": name,
        **{k: scores[k] for k in ("tl", "ne", "osr", "sr", "spl", "ndtw")},
        "stop_rate": 100.0 * stopped / len(moves),
        "moves": sum(moves) / len(moves),
        "episodes": len(moves),
    }
    if steps is not None:  # the collapse check: one imagination at every step = the format, not the task
        from navcot_cli.text.imagination import imagination_distribution

        row["imaginations"] = imagination_distribution(
            (s.get("parsed") or {}).get("imagination") for s in steps if s["resolution"] != "forced_stop"
        )
    return row


def print_comparison(rows: list[dict], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    from navcot_cli.text.imagination import describe

    for col in ("agent", "TL", "NE", "OSR", "SR", "SPL", "nDTW", "stops itself", "moves", "imaginations"):
        table.add_column(col, justify="left" if col in ("agent", "imaginations") else "right")
    for r in rows:
        im = r.get("imaginations")
        table.add_row(
            r["agent"],
            *(f"{r[k]:.2f}" for k in ("tl", "ne", "osr", "sr", "spl", "ndtw")),
            f"{r['stop_rate']:.0f}%",
            f"{r['moves']:.1f}",
            describe(im) if im and im["top"] else "–",
        )
    Console(width=150).print(table)
    for r in rows:
        if r.get("imaginations", {}).get("collapsed"):
            print(
                f"demo: {r['agent']} COLLAPSED: it writes '{r['imaginations']['top'][0][0]}' in "
                f"{100 * r['imaginations']['top_share']:.0f}% of its steps whatever it sees (the format, not the task)"
            )


def build_data(navcot: Pipeline, run: Path, data: Path, dap: bool, template: str = "navcot") -> None:
    """Landmarks, imagination labels, and the SFT files of both tasks, for the train and val_unseen slices."""
    d, q, t = ["--data-dir", data], ["--quiet"], ["--template", template]
    for split in ("train", "val_unseen"):
        navcot("extract-landmarks", "--split", split, *d, "--out", run / f"landmarks_{split}.jsonl", *q)
        navcot(
            "label-imagination",
            "--split",
            split,
            *d,
            "--landmarks",
            run / f"landmarks_{split}.jsonl",
            "--captions",
            "langnav",
            "--out",
            run / f"labels_{split}.jsonl",
            *q,
        )
        navcot(
            "build-sft",
            "--split",
            split,
            *d,
            "--tasks",
            "cot",
            "--labels",
            run / f"labels_{split}.jsonl",
            "--out",
            run / f"sft_{split}.jsonl",
            *t,
            *q,
        )
        if dap:
            navcot("build-sft", "--split", split, *d, "--tasks", "dap", "--out", run / f"sft_dap_{split}.jsonl", *t, *q)


def init_model(navcot: Pipeline, run: Path, size: str, dap: bool, seed: int = 0) -> None:
    """The embedded backbone, its tokenizer trained on the SFT text of every task the demo trains."""
    sft = ["--sft", run / "sft_train.jsonl"] + (["--sft", run / "sft_dap_train.jsonl"] if dap else [])
    navcot("init-model", *sft, "--out", run / "model", "--size", size, "--bench-steps", 0, "--seed", seed)


def finetune_command(
    run: Path,
    task: str,
    steps: int,
    batch: int,
    lr: float,
    out: Path,
    seed: int = 0,
    schedule: tuple = ("--warmup-frac", 0.1),
) -> tuple:
    """The command of one full finetune of the backbone on one task's SFT file (cot: sft_*.jsonl, dap:
    sft_dap_*.jsonl); `schedule`: more finetune flags (warm-up, clipping, weight decay)."""
    prefix = "sft" if task == "cot" else "sft_dap"
    return (
        "finetune",
        "--model",
        run / "model",
        "--train",
        run / f"{prefix}_train.jsonl",
        "--eval",
        run / f"{prefix}_val_unseen.jsonl",
        "--tasks",
        task,
        "--max-steps",
        steps,
        "--method",
        "full",
        "--global-batch",
        batch,
        "--lr",
        lr,
        *schedule,
        "--eval-limit",
        48,
        "--seed",
        seed,
        "--out",
        out,
        "--quiet",
    )


def rollout_command(
    run: Path, data: Path, task: str, adapter: Path, out: Path, reasoning: Path, template: str = "navcot"
) -> tuple:
    """The finetuned agent on the val_unseen slice, one thread (the numbers do not depend on the machine's cores);
    `template`: the CoT template its SFT files were built with (a DAP rollout reads the DAP one that goes with it)."""
    from navcot_cli.text.prompts import dap_template

    mode = ["--template", template] if task == "cot" else ["--mode", "dap", "--template", dap_template(template)]
    return (
        "rollout", "--split", "val_unseen", "--data-dir", data, *mode, "--model", run / "model",
        "--adapter", adapter, "--out", out, "--reasoning", reasoning, "--threads", 1, "--quiet",
    )  # fmt: skip


def rollout(
    navcot: Pipeline,
    run: Path,
    data: Path,
    task: str,
    adapter: Path,
    out: Path,
    reasoning: Path,
    template: str = "navcot",
) -> None:
    navcot(*rollout_command(run, data, task, adapter, out, reasoning, template))


def baselines(navcot: Pipeline, run: Path, data: Path) -> list[tuple[str, Path]]:
    """The random walk and the shortest-path oracle on the same episodes."""
    navcot("data", "random-walk", "--split", "val_unseen", "--data-dir", data, "--out", run / "random_walk.json")
    navcot("data", "oracle", "--split", "val_unseen", "--data-dir", data, "--out", run / "oracle.json")
    return [("random walk (5 moves)", run / "random_walk.json"), ("shortest-path oracle", run / "oracle.json")]


def score_command(predictions: Path, data: Path) -> tuple:
    """`navcot score` of one agent's predictions on the val_unseen slice, as JSON on stdout."""
    return ("score", predictions, "--split", "val_unseen", "--data-dir", data, "--json")


def schedule_flags(a: argparse.Namespace) -> tuple:
    """The finetune flags of the recipe's schedule (warm-up, clipping, weight decay, the cosine's floor)."""
    return (
        "--warmup-frac", a.warmup, "--grad-clip", a.grad_clip, "--weight-decay", a.weight_decay, "--min-lr", a.min_lr,
    )  # fmt: skip


def score(navcot: Pipeline, name: str, predictions: Path, data: Path, reasoning: Path | None = None) -> dict:
    scores = json.loads(navcot(*score_command(predictions, data), capture=True))
    return agent_row(name, scores, predictions, reasoning)


def recipe_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The demo's arguments, each one not given filled from the recipe it runs (QUICK, SYNTHETIC or DEFAULTS)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-dir", type=Path, default=Path("runs"))
    ap.add_argument("--synthetic", action="store_true", help="use the synthetic world even if real data is found")
    ap.add_argument("--quick", action="store_true", help="a smoke run in a minute or two (tiny model, few steps): CI")
    ap.add_argument(
        "--train-paths",
        type=int,
        help=f"R2R train paths (default {DEFAULTS['train_paths']}, --synthetic {SYNTHETIC['train_paths']})",
    )
    ap.add_argument(
        "--val-paths",
        type=int,
        help=f"val_unseen paths, 3 episodes each (default {DEFAULTS['val_paths']}, --synthetic "
        f"{SYNTHETIC['val_paths']})",
    )
    ap.add_argument(
        "--steps",
        type=int,
        help=f"CoT finetune optimizer steps (default {DEFAULTS['steps']}, --synthetic {SYNTHETIC['steps']})",
    )
    ap.add_argument(
        "--dap-steps",
        type=int,
        help=f"DAP finetune optimizer steps, 0 to skip (default {DEFAULTS['dap_steps']}, --synthetic "
        f"{SYNTHETIC['dap_steps']})",
    )
    ap.add_argument(
        "--batch",
        type=int,
        help=f"finetune global batch (default {DEFAULTS['batch']}, --synthetic {SYNTHETIC['batch']})",
    )
    ap.add_argument(
        "--lr",
        type=float,
        help=f"finetune peak learning rate (default {DEFAULTS['lr']}, --synthetic {SYNTHETIC['lr']})",
    )
    ap.add_argument(
        "--size",
        help=f"init-model size: tiny, small, mini, mini-conv (default {DEFAULTS['size']}, "
        f"--synthetic {SYNTHETIC['size']})",
    )
    ap.add_argument("--scans", type=int, help=f"synthetic world's scans (--synthetic {SYNTHETIC['scans']})")
    ap.add_argument("--unseen-scans", type=int, help=f"of them, val_unseen's (--synthetic {SYNTHETIC['unseen_scans']})")
    ap.add_argument(
        "--template",
        choices=("navcot", "navcot-no-example", "navcot-observation-last"),
        help=f"build-sft's CoT template (default {DEFAULTS['template']}, --synthetic {SYNTHETIC['template']})",
    )
    schedule_flags = (
        ("warmup", "warm-up fraction"),
        ("grad-clip", "gradient clip"),
        ("weight-decay", "weight decay"),
        ("min-lr", "final learning rate of the cosine"),
    )
    for flag, what in schedule_flags:
        key = flag.replace("-", "_")
        ap.add_argument(
            f"--{flag}", type=float, help=f"finetune {what} (default {DEFAULTS[key]}, --synthetic {SYNTHETIC[key]})"
        )
    ap.add_argument("--seed", type=int, default=0, help="seed of the backbone's weights and of finetuning (default 0)")
    ap.add_argument(
        "--world-seed", type=int, default=0, help="the synthetic world's seed (data synthetic --seed; default 0)"
    )
    a = ap.parse_args(argv)
    synthetic = a.synthetic or find_data() is None
    for k, v in (QUICK if a.quick else SYNTHETIC if synthetic else DEFAULTS).items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    why = recipe_problem(a)
    if why:
        ap.error(why)  # one line and exit 2, before the run folder or any command
    return a


def recipe_problem(a: argparse.Namespace) -> str | None:
    """What makes these arguments unable to run the demo (the commands would refuse them minutes in)."""
    from navcot_cli.cli.options import MAX_SEED
    from navcot_cli.models.weights.tiny import SIZES

    at_least = dict(train_paths=1, val_paths=1, steps=1, dap_steps=0, batch=1, scans=3, unseen_scans=1)
    for k, low in at_least.items():
        if getattr(a, k) < low:
            return f"--{k.replace('_', '-')} must be >= {low}, got {getattr(a, k)}"
    for k in ("seed", "world_seed"):  # navcot's own --seed range
        if not 0 <= getattr(a, k) <= MAX_SEED:
            return f"--{k.replace('_', '-')} must be in 0..{MAX_SEED}, got {getattr(a, k)}"
    if a.unseen_scans >= a.scans:
        return f"--unseen-scans {a.unseen_scans} must be fewer than --scans {a.scans}"
    if a.size not in SIZES:
        return f"--size {a.size!r}: choose from {', '.join(SIZES)}"
    for k in ("lr", "warmup", "grad_clip", "weight_decay", "min_lr"):
        v = getattr(a, k)
        if not (math.isfinite(v) and v >= 0) or (k == "lr" and v == 0) or (k == "warmup" and v > 1):
            return f"--{k.replace('_', '-')} {v}: expected a finite number " + (
                "> 0" if k == "lr" else "in [0, 1]" if k == "warmup" else ">= 0"
            )
    if a.runs_dir.exists() and not a.runs_dir.is_dir():
        return f"--runs-dir {a.runs_dir}: a file, not a folder"
    return None


def main(argv: list[str] | None = None) -> Path:
    a = recipe_args(argv)
    t_start = time.perf_counter()
    run = a.runs_dir / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    data = run / "data"
    run.mkdir(parents=True)
    navcot = Pipeline()
    what = make_data_folder(
        navcot, data, a.synthetic, a.train_paths, a.val_paths, (a.scans, a.unseen_scans), a.world_seed
    )
    print(f"demo: {what}\ndemo: run folder {run}", flush=True)

    # 1. Data: landmarks, imagination labels, and the SFT files of both tasks.
    dap = a.dap_steps > 0
    build_data(navcot, run, data, dap, a.template)

    # 2. One embedded backbone, finetuned twice: NavCoT's chain of thought, and direct action (DAP).
    init_model(navcot, run, a.size, dap, a.seed)
    schedule = schedule_flags(a)
    finetunes = [finetune_command(run, "cot", a.steps, a.batch, a.lr, run / "finetune", a.seed, schedule)]
    if dap:
        finetunes.append(
            finetune_command(run, "dap", a.dap_steps, a.batch, a.lr, run / "finetune_dap", a.seed, schedule)
        )
    navcot.together(*finetunes)

    # 3. The same val_unseen episodes for every agent: two rollouts, two baselines.
    agents = [("navcot CoT (trained agent)", run / "predictions.json", run / "reasoning.jsonl")]
    rollout(navcot, run, data, "cot", run / "finetune", *agents[0][1:], a.template)
    if dap:
        agents.append(("same backbone, DAP", run / "predictions_dap.json", run / "reasoning_dap.jsonl"))
        rollout(navcot, run, data, "dap", run / "finetune_dap", *agents[1][1:], a.template)
    agents += [(name, pred, None) for name, pred in baselines(navcot, run, data)]
    rows = [score(navcot, name, pred, data, reasoning) for name, pred, reasoning in agents]

    # 4. The report on the trained agent's rollout.
    navcot(
        "report",
        run / "predictions.json",
        "--reasoning",
        run / "reasoning.jsonl",
        "--split",
        "val_unseen",
        "--data-dir",
        data,
        "--landmarks",
        run / "landmarks_val_unseen.jsonl",
        "--out",
        run / "report",
        "--quiet",
    )

    seconds = round(time.perf_counter() - t_start, 1)
    settings = {
        k: getattr(a, k)
        for k in (
            "train_paths",
            "val_paths",
            "steps",
            "dap_steps",
            "batch",
            "lr",
            "size",
            "seed",
            "world_seed",
            "scans",
            "unseen_scans",
            "template",
            "warmup",
            "grad_clip",
            "weight_decay",
            "min_lr",
        )
    }
    (run / "comparison.json").write_text(json.dumps(rows, indent=1) + "\n")
    cpu = round(sum(s["cpu_seconds"] for s in navcot.log), 1)
    summary = {
        "data": what,
        "run": str(run),
        "settings": settings,
        "seconds": seconds,
        "cpu_seconds": cpu,
        "comparison": rows,
        "stages": navcot.log,
    }
    (run / "demo_summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print()
    dap_note = f", the DAP one {a.dap_steps} steps" if dap else ""
    print(f"demo: the CoT agent trained {a.steps} steps x batch {a.batch} on {a.train_paths} train paths{dap_note}")
    print_comparison(
        rows,
        f"{rows[0]['episodes']} val_unseen episodes, the same for every agent (stops itself: ends on a stop it chose)",
    )
    print(
        f"demo: done in {seconds:.0f} s ({cpu:.0f} CPU s); every output is in {run}/ (demo_summary.json lists the "
        "commands)"
    )
    print(f"demo: the report is {run / 'report' / 'report.html'}")
    print(
        "demo: open it in a browser: the charts show where the agent succeeds, then each episode puts the map "
        "(green: ground truth, orange: the agent) beside the step-by-step reasoning, red where an action left the path."
    )
    return run


if __name__ == "__main__":
    main()
