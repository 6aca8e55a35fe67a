"""Does the training chain teach? The demo's synthetic-world pipeline over seeds, then the ablations
that localise a failure (issue: "learns the format, not the task").

    python bench/learnability.py                       # seeds 0,1,2: the table, then ablations of seed 0
    python bench/learnability.py --run runs/demo-...   # only the ablations, on a finished demo run

Each seed is `examples/demo.py --synthetic --seed S` (the demo's own functions: landmarks, labels,
build-sft, init-model, finetune CoT and DAP, rollouts, random walk, oracle), scored on the same
val_unseen episodes of unseen scans. The ablations, on one run's trained CoT and DAP agents:

- labels: how often the imagination label names the ground-truth next view (its caption holds it);
- teacher forced: the action of every build-sft val_unseen record, decided as the rollout decides
  (same backend, same parser and letter constraint), against the expert's;
- rollout: per step, the agent's action against the expert's while it is still on the expert path;
- controls: the same records with the options' texts shuffled among their letters (the expert's
  letter now shows another view), and with another path's instruction. A model that reads the
  options and the instruction drops to chance (1 / number of options) on both.

Writes learnability.json beside the runs. Not part of `make bench`: three demo runs. The same recipe over
init seeds x world seeds x CPU kernel settings, with the step each run formed the lookup: bench/spread.py.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import random
import re
import statistics
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_OPTION = re.compile(r"([A-Z])\. (.*?)(?=, [A-Z]\. |$)")


def ints(text: str) -> list[int]:
    """A comma-separated list of integers, as the benches' --seeds take them ('' is none)."""
    return [int(x) for x in text.split(",") if x]


def load_demo():
    """examples/demo.py as a module (its functions and recipes; the benchmarks that run the demo share this)."""
    spec = importlib.util.spec_from_file_location("navcot_demo", REPO / "examples" / "demo.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ------------------------------------------------------------------ prompt surgery for the controls
def _instruction_span(prompt: str) -> tuple[int, int]:
    """Where the query's instruction starts and ends, for either order of the fields that follow it."""
    k = prompt.rindex("Input: Instruction: ") + len("Input: Instruction: ")
    q = prompt[k:]
    return k, k + min(i for i in (q.find(" Observation: ["), q.find(" History: ")) if i >= 0)


def _split_query(prompt: str) -> tuple[str, str, str, str]:
    """(everything before the query's options, instruction, options text, everything after them), for
    either order of the query's fields (Observation before History, or after it: *-observation-last)."""
    k, instruction_end = _instruction_span(prompt)
    start = prompt.index("Observation: [", k) + len("Observation: [")
    end = prompt.index("].", start)
    return prompt[:start], prompt[k:instruction_end], prompt[start:end], prompt[end:]


def shuffled_options(prompt: str, rng: random.Random) -> str:
    """The options' texts (all but `A. stop`) permuted among their letters."""
    before, _, options, after = _split_query(prompt)
    opts = _OPTION.findall(options)
    texts = [t for _, t in opts[1:]]
    if len(texts) > 1:
        for _ in range(10):  # a derangement where one exists: the expert's text must move
            rng.shuffle(texts)
            if all(t != o for t, (_, o) in zip(texts, opts[1:])):
                break
    new = [f"{opts[0][0]}. {opts[0][1]}"] + [f"{L}. {t}" for (L, _), t in zip(opts[1:], texts)]
    return f"{before}{', '.join(new)}{after}"


def other_instruction(prompt: str, instruction: str) -> str:
    k, end = _instruction_span(prompt)
    return prompt[:k] + instruction + prompt[end:]


# ------------------------------------------------------------------ measures
def label_accuracy(run: Path) -> dict:
    """Imagination labels (val_unseen, moves only) that the ground-truth next view's caption names, and of
    those, how many name its object (a synthetic caption reads "a <room> with a <object>"): a label that is
    the room on some moves and the object on others, by the sentence model's quirks, cannot be learnt."""
    import re

    from navcot_cli.datasets import load_episodes
    from navcot_cli.env import NavGraphs
    from navcot_cli.labelling.label import expert_steps
    from navcot_cli.records import ImaginationLabel, read_records
    from navcot_cli.text.captions import CaptionStore

    data = run / "data"
    graphs, captions = NavGraphs.from_data_dir(data), CaptionStore.open("langnav", data_dir=data)
    eps = {e.instr_id: e for e in load_episodes(data, "r2r", "val_unseen")}
    hit = n = objects = 0
    for _, r in read_records(run / "labels_val_unseen.jsonl", ImaginationLabel):
        if r.view is None:
            continue
        vp = expert_steps(graphs[eps[r.instr_id].scan], eps[r.instr_id])[r.step][0]
        n += 1
        caption = captions.caption(eps[r.instr_id].scan, vp, r.view).lower()
        hit += r.label is not None and r.label.lower() in caption
        obj = re.search(r" with an? (.+)$", caption)
        objects += r.label is not None and obj is not None and r.label.lower() == obj.group(1)
    return {"labels": n, "names_next_view": hit / max(1, n), "names_next_object": objects / max(1, n)}


def decided_accuracy(run: Path, adapter: Path, sft: Path, mode: str) -> dict:
    """Teacher-forced accuracy of one trained agent, and under the two controls."""
    from navcot_cli.models.backends.hf_local import TransformersBackend
    from navcot_cli.navigation.decision import decide
    from navcot_cli.records import SFTSample, read_records
    from navcot_cli.text.options import Option

    recs = [r for _, r in read_records(sft, SFTSample)]
    backend = TransformersBackend(run / "model", adapter, threads=1)
    rng = random.Random(0)
    by_path = {}
    for r in recs:
        by_path.setdefault(r.instr_id.rsplit("_", 1)[0], _split_query(r.prompt)[1])
    paths = sorted(by_path)
    out = {"records": len(recs), "chance": statistics.fmean(1 / len(r.letters) for r in recs)}
    variants = {
        "teacher_forced": [r.prompt for r in recs],
        "shuffled_options": [shuffled_options(r.prompt, rng) for r in recs],
        "wrong_instruction": [
            other_instruction(r.prompt, by_path[paths[(paths.index(r.instr_id.rsplit("_", 1)[0]) + 1) % len(paths)]])
            for r in recs
        ],
    }
    for name, prompts in variants.items():
        right = 0
        for j in range(0, len(recs), 64):
            chunk = recs[j : j + 64]
            opts = [[Option(L, "") for L in r.letters] for r in chunk]
            ds = decide(backend, prompts[j : j + 64], opts, mode, 96)
            right += sum(d.action == r.action for d, r in zip(ds, chunk))
        out[name] = right / len(recs)
    return out


def rollout_step_accuracy(run: Path, reasoning: Path, imagines: bool = False) -> dict:
    """Per step index: the agent's action is the expert's, over the steps taken while still on the expert path;
    for an agent that `imagines` (CoT) also its imagination against the step's label (`stop` at the last; a
    missing one counts as wrong), which tells a wrong imagination from a wrong lookup of the right one."""
    from navcot_cli.datasets import load_episodes
    from navcot_cli.records import ImaginationLabel, read_records
    from navcot_cli.text.imagination import words

    eps = {e.instr_id: e for e in load_episodes(run / "data", "r2r", "val_unseen")}
    labels = {(r.instr_id, r.step): r.label for _, r in read_records(run / "labels_val_unseen.jsonl", ImaginationLabel)}
    steps: dict[str, list[dict]] = {}
    for line in reasoning.read_text().splitlines():
        s = json.loads(line)
        steps.setdefault(s["instr_id"], []).append(s)
    right: dict[int, list[int]] = {}
    imagined: list[int] = []
    for iid, ss in steps.items():
        path = eps[iid].path
        for s in sorted(ss, key=lambda s: s["step"]):
            t = s["step"]
            if t >= len(path) or s["viewpoint"] != path[t]:
                break
            want = path[t + 1] if t + 1 < len(path) else None
            right.setdefault(t, []).append(int(s["action_viewpoint"] == want))
            label = labels.get((iid, t))
            if imagines and label is not None:  # no label (no landmark to name): nothing to score it against
                imagination = (s.get("parsed") or {}).get("imagination") or ""
                imagined.append(int(words(imagination) == words(label) != ""))
    total = [x for v in right.values() for x in v]
    return {
        "on_path_steps": len(total),
        "accuracy": statistics.fmean(total) if total else 0.0,
        "imagination": statistics.fmean(imagined) if imagined else None,
        "by_step": {t: round(statistics.fmean(v), 3) for t, v in sorted(right.items())},
    }


def ablations(run: Path) -> dict:
    out = {"run": str(run), "labels": label_accuracy(run)}
    for name, adapter, sft, reasoning, mode in (
        ("cot", run / "finetune", run / "sft_val_unseen.jsonl", run / "reasoning.jsonl", "navcot"),
        ("dap", run / "finetune_dap", run / "sft_dap_val_unseen.jsonl", run / "reasoning_dap.jsonl", "dap"),
    ):
        if adapter.exists():
            rollout = rollout_step_accuracy(run, reasoning, imagines=name == "cot")
            out[name] = {**decided_accuracy(run, adapter, sft, mode), "rollout": rollout}
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--runs-dir", type=Path, default=REPO / "runs" / "learnability")
    ap.add_argument("--run", type=Path, help="only the ablations, on this finished demo run")
    ap.add_argument("--demo-args", default="", help="more examples/demo.py arguments, e.g. '--steps 600'")
    a = ap.parse_args(argv)
    result: dict = {}
    run = a.run
    if run is None:
        demo = load_demo()
        rows = {}
        for seed in [int(s) for s in a.seeds.split(",")]:
            r = demo.main(
                [
                    "--synthetic",
                    "--seed",
                    str(seed),
                    "--runs-dir",
                    str(a.runs_dir / f"seed-{seed}"),
                    *a.demo_args.split(),
                ]
            )
            rows[seed] = {
                "run": str(r),
                "comparison": json.loads((r / "comparison.json").read_text()),
                "seconds": json.loads((r / "demo_summary.json").read_text())["seconds"],
            }
            run = run or r
        result["seeds"] = rows
        print("\nlearnability: the synthetic world's val_unseen (unseen scans), by seed")
        agents = [row["agent"] for row in next(iter(rows.values()))["comparison"]]
        print(f"{'agent':28}" + "".join(f"{'SR s' + str(s):>9}" for s in rows) + f"{'mean SR':>9}{'nDTW':>8}")
        for k, agent in enumerate(agents):
            srs = [rows[s]["comparison"][k]["sr"] for s in rows]
            nd = statistics.fmean(rows[s]["comparison"][k]["ndtw"] for s in rows)
            print(f"{agent:28}" + "".join(f"{x:9.1f}" for x in srs) + f"{statistics.fmean(srs):9.1f}{nd:8.1f}")
        print("demo wall seconds: " + ", ".join(f"seed {s}: {rows[s]['seconds']:.0f}" for s in rows))
    ab = ablations(run)
    result["ablations"] = ab
    print(f"\nablations on {run}")
    print(
        f"imagination labels naming the ground-truth next view: {100 * ab['labels']['names_next_view']:.1f}% "
        f"of {ab['labels']['labels']}, its object: {100 * ab['labels']['names_next_object']:.1f}%"
    )
    print(
        f"{'agent':6}{'chance':>8}{'teacher-forced':>16}{'rollout (on path)':>19}{'shuffled options':>18}"
        f"{'wrong instruction':>19}"
    )
    for name in ("cot", "dap"):
        if name in ab:
            x = ab[name]
            print(
                f"{name:6}{100 * x['chance']:8.1f}{100 * x['teacher_forced']:16.1f}"
                f"{100 * x['rollout']['accuracy']:19.1f}"
                f"{100 * x['shuffled_options']:18.1f}{100 * x['wrong_instruction']:19.1f}"
            )
            if x["rollout"]["imagination"] is not None:
                print(f"      imagination right on the expert path: {100 * x['rollout']['imagination']:.1f}%")
            print(f"      rollout accuracy by step: {x['rollout']['by_step']}")
    out = (a.runs_dir if a.run is None else run) / "learnability.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"-> {out}")
    return result


if __name__ == "__main__":
    main()
