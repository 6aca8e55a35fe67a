"""`make demo` on the synthetic world (`--synthetic --quick`, as CI runs it): the run folder holds
every stage's output, one comparison table of the same episodes, and the report; and at the `--synthetic`
defaults (slow), the agents it trains beat the random walk."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# the slow learnability test's bars: inside the spread of bench/spread.py's runs (docs/results/synthetic-world.md)
# (lowest over its first 13 runs on an AMD EPYC: SR walk + 35.3, nDTW walk + 32.1, action 0.77, imagination 0.92;
# last round's recipe on the row this test runs: SR walk + 15.3, nDTW walk + 16.4)
WALK_MARGIN_SR, WALK_MARGIN_NDTW, ACTION_BAR, IMAGINATION_BAR = 25, 20, 0.7, 0.85


def _demo_module():
    spec = importlib.util.spec_from_file_location("navcot_demo", REPO / "examples" / "demo.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_demo_run_folder_holds_every_stage(tmp_path, monkeypatch, capsys):
    # The demo runs `python -m navcot_cli`; make its children import this checkout.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")]))
    run = _demo_module().main(["--synthetic", "--quick", "--runs-dir", str(tmp_path)])
    out = capsys.readouterr().out

    # Every stage's output, for both splits and both tasks.
    for split in ("train", "val_unseen"):
        for name in (
            f"landmarks_{split}.jsonl",
            f"labels_{split}.jsonl",
            f"sft_{split}.jsonl",
            f"sft_dap_{split}.jsonl",
        ):
            assert (run / name).stat().st_size > 0, name
    assert (run / "model" / "config.json").exists()
    for ft in ("finetune", "finetune_dap"):
        card = json.loads((run / ft / "run_card.json").read_text())
        assert card["config"]["tasks"] == (["cot"] if ft == "finetune" else ["dap"])
    for preds in ("predictions.json", "predictions_dap.json", "random_walk.json", "oracle.json"):
        assert json.loads((run / preds).read_text()), preds
    assert (run / "reasoning.jsonl").stat().st_size > 0 and (run / "reasoning_dap.jsonl").stat().st_size > 0

    # One table, every agent scored on the same episodes; the oracle is perfect, the random walk stops itself.
    episodes = {e["instr_id"] for e in json.loads((run / "predictions.json").read_text())}
    for preds in ("predictions_dap.json", "random_walk.json", "oracle.json"):
        assert {e["instr_id"] for e in json.loads((run / preds).read_text())} == episodes
    rows = {r["agent"]: r for r in json.loads((run / "comparison.json").read_text())}
    assert list(rows) == [
        "navcot CoT (trained agent)",
        "same backbone, DAP",
        "random walk (5 moves)",
        "shortest-path oracle",
    ]
    assert all(r["episodes"] == len(episodes) for r in rows.values())
    assert rows["shortest-path oracle"]["sr"] == 100 and rows["shortest-path oracle"]["ne"] == 0
    assert rows["random walk (5 moves)"]["stop_rate"] == 100
    # the collapse check: what the trained agents imagined (the DAP one writes no imagination)
    cot_imag = rows["navcot CoT (trained agent)"]["imaginations"]
    assert cot_imag["steps"] == sum(
        s["resolution"] != "forced_stop" for s in map(json.loads, (run / "reasoning.jsonl").read_text().splitlines())
    )
    assert "imaginations" in rows["same backbone, DAP"]
    assert "imaginations" not in rows["random walk (5 moves)"]
    for name in rows:
        assert name in out  # the printed table names every agent

    # The report on the agent's rollout, with the same parse-failure count the rollout's reasoning holds.
    report = run / "report" / "report.html"
    page = report.read_text()
    assert page.count('<section class="episode"') == len(episodes)
    summary = json.loads((run / "report" / "summary.json").read_text())
    steps = [json.loads(x) for x in (run / "reasoning.jsonl").read_text().splitlines()]
    assert summary["parse_failures"] == sum(s["parsed"]["status"] not in ("ok", "not_asked") for s in steps)

    # The last lines say where the report is and how to read it; demo_summary.json lists the commands.
    last = out.strip().splitlines()[-2:]
    assert str(report) in last[0] and "browser" in last[1]
    stages = json.loads((run / "demo_summary.json").read_text())["stages"]
    commands = [re.match(r"navcot (\S+(?: (?:random-walk|oracle|synthetic))?)", s["command"]).group(1) for s in stages]
    for cmd in (
        "data synthetic",
        "extract-landmarks",
        "label-imagination",
        "build-sft",
        "init-model",
        "finetune",
        "rollout",
        "data random-walk",
        "data oracle",
        "score",
        "report",
    ):
        assert cmd in commands, cmd
    assert all(s["exit"] == 0 for s in stages)


def test_stops_itself_counts_only_stops_the_agent_chose(tmp_path):
    # Three episodes of two moves or fewer: a stop the model chose, a stop forced by unreadable output,
    # and one cut off at the move limit; only the first stopped by itself.
    demo = _demo_module()
    traj = lambda n: [[f"v{i}", 0.0, 0.0] for i in range(n + 1)]  # noqa: E731
    preds = tmp_path / "p.json"
    preds.write_text(
        json.dumps(
            [
                {"instr_id": "a", "trajectory": traj(2)},
                {"instr_id": "b", "trajectory": traj(1)},
                {"instr_id": "c", "trajectory": traj(demo.MAX_MOVES)},
            ]
        )
    )
    step = lambda i, n, vp, res: {"instr_id": i, "step": n, "action_viewpoint": vp, "resolution": res}  # noqa: E731
    steps = [
        step("a", 0, "v1", "parsed"),
        step("a", 1, "v2", "constrained"),
        step("a", 2, None, "parsed"),
        step("b", 0, "v1", "parsed"),
        step("b", 1, None, "fallback_stop"),
        step("c", demo.MAX_MOVES, None, "forced_stop"),
    ]
    reasoning = tmp_path / "r.jsonl"
    reasoning.write_text("".join(json.dumps(s) + "\n" for s in steps[::-1]))  # order in the file does not matter
    scores = dict.fromkeys(("tl", "ne", "osr", "sr", "spl", "ndtw"), 0.0)
    row = demo.agent_row("agent", scores, preds, reasoning)
    assert row["stop_rate"] == 100 / 3 and row["episodes"] == 3
    # Without reasoning (the baselines) an episode under the move limit counts as a stop.
    assert demo.agent_row("walk", scores, preds)["stop_rate"] == 200 / 3


def _bench_module(name: str):
    sys.path.insert(0, str(REPO / "bench"))  # a bench imports its neighbours by name, as when run as a script
    try:
        spec = importlib.util.spec_from_file_location(f"navcot_bench_{name}", REPO / "bench" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(REPO / "bench"))


# The training chain teaches (issue: "learning that holds on any machine"): the demo's `--synthetic` recipe,
# run as `bench/spread.py` runs each of its rows (world 0, init seed 1, this CPU's own kernels, one thread), gives
# a CoT agent far above the random walk on the same unseen episodes, that imagines the instruction's next
# landmark and does not write one imagination at every step.
#
# The bars sit inside the spread measured over init seeds, world seeds and CPU kernel settings
# (docs/results/synthetic-world.md), with room for rounding: a run whose lookup (the option that shows the
# imagined landmark) never formed still imagines right (teacher-forced 1.00) but names the letter the
# options' direction words suggest (action 0.79, SR 32.67 on an AMD EPYC with AVX-512: the last recipe,
# 1,000 x 64, on this same run).
# CoT alone (no DAP, no report): about 8 minutes on 2 cores.
@pytest.mark.slow
def test_synthetic_recipe_cot_agent_clears_the_walk_with_a_margin(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")]))
    spread = _bench_module("spread")
    out = spread.main(
        ["--seeds", "1", "--worlds", "0", "--settings", "native", "--dap-seeds", "", "--runs-dir", str(tmp_path)]
    )
    (cot,) = out["rows"]
    walk = out["walks"]["world-0"]
    assert cot["episodes"] == walk["episodes"] == 150
    assert cot["sr"] >= walk["sr"] + WALK_MARGIN_SR, (cot["sr"], walk["sr"])
    assert cot["ndtw"] >= walk["ndtw"] + WALK_MARGIN_NDTW, (cot["ndtw"], walk["ndtw"])
    assert cot["stop_rate"] >= 90  # it ends its episodes itself, not at the move limit
    assert cot["imagination_acc"] >= IMAGINATION_BAR and cot["action_acc"] >= ACTION_BAR, cot
    imaginations = cot["imaginations"]
    assert not imaginations["collapsed"] and imaginations["distinct"] >= 10 and imaginations["top_share"] < 0.35


def test_spread_finds_where_the_lookup_formed_and_summarises_the_runs():
    spread = _bench_module("spread")
    plateau = [{"loss": 0.03}] * 100
    assert spread.formed_at(plateau, 0.02) is None
    # the first step whose 50-step mean is under 0.02: 17 steps of 0 after the plateau (0.03 x 33 / 50 = 0.0198)
    assert spread.formed_at(plateau + [{"loss": 0.0}] * 100, 0.02) == 100 + 17
    row = dict(task="cot", world="world-0", seed=0, sr=70.0, formed_at=900)
    rows = [row, {**row, "seed": 1, "sr": 40.0, "formed_at": None}, {**row, "task": "dap", "sr": 45.0}]
    s = spread.summary(rows, {"world-0": {"sr": 17.0}}, (60.0, 30.0))
    assert (s["runs"], s["sr_min"], s["sr_max"], s["clear_the_bar"], s["formed_lookup"]) == (2, 40.0, 70.0, 1, 1)
    assert s["dap_runs"] == 1 and s["dap_below_cot"] == 1  # seed 0's DAP (45) is below its CoT (70)
    rows = [{**r, "setting": "avx2"} for r in rows]
    table = spread.markdown(rows, {"world-0": {"sr": 17.0}}, s).splitlines()
    assert table[2:] == [
        "| world-0 | 0 | 17.00 | 70.00 | 900 | 45.00 (avx2) |",
        "| world-0 | 1 | 17.00 | 40.00 | never | – |",
    ]


def test_spread_refuses_an_unknown_setting():
    with pytest.raises(SystemExit, match="unknown --settings avx9"):
        _bench_module("spread").main(["--settings", "avx9"])


def test_commands_run_together_each_logged_and_a_failure_ends_the_demo(monkeypatch, capsys):
    # The demo's two finetunes run side by side: each command's exit and time are logged, its output printed
    # whole when it ends, and one that fails stops the demo naming it (after the other has finished).
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")]))
    pipeline = _demo_module().Pipeline()
    pipeline.together(("--help",), ("score", "--help"))
    assert sorted(e["command"] for e in pipeline.log) == ["navcot --help", "navcot score --help"]
    assert all(e["exit"] == 0 and e["seconds"] > 0 for e in pipeline.log)
    assert "Usage" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no-such-command"):
        pipeline.together(("--help",), ("no-such-command",))
    assert [e["exit"] != 0 for e in pipeline.log[2:]].count(True) == 1 and len(pipeline.log) == 4
    # a child it did not start keeps its own exit status (the wait is on its own children only)
    other = subprocess.Popen([sys.executable, "-c", "import sys; sys.exit(3)"])
    pipeline.together(("--help",), ("score", "--help"))
    assert other.wait() == 3


@pytest.mark.parametrize(
    "args, says",
    [
        (["--dap-steps", "-5"], "--dap-steps must be >= 0"),
        (["--steps", "0"], "--steps must be >= 1"),
        (["--batch", "0"], "--batch must be >= 1"),
        (["--size", "huge"], "--size 'huge'"),
        (["--lr", "nan"], "--lr nan"),
        (["--warmup", "2"], "--warmup 2.0"),
        (["--synthetic", "--scans", "5", "--unseen-scans", "5"], "--unseen-scans 5 must be fewer"),
    ],
)
def test_demo_refuses_arguments_it_cannot_run_before_its_run_folder(tmp_path, capsys, args, says):
    with pytest.raises(SystemExit) as e:
        _demo_module().main([*args, "--runs-dir", str(tmp_path / "runs")])
    assert e.value.code == 2 and says in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_demo_refuses_a_runs_dir_that_is_a_file(tmp_path, capsys):
    (tmp_path / "notes").write_text("mine\n")
    with pytest.raises(SystemExit):
        _demo_module().main(["--synthetic", "--quick", "--runs-dir", str(tmp_path / "notes")])
    assert "a file, not a folder" in capsys.readouterr().err and (tmp_path / "notes").read_text() == "mine\n"


def test_spread_refuses_to_mix_the_runs_of_two_recipes(tmp_path):
    spread = _bench_module("spread")
    spread.check_recipe(tmp_path / "runs", {"steps": 2000, "batch": 32})
    spread.check_recipe(tmp_path / "runs", {"steps": 2000, "batch": 32})  # the same recipe resumes
    with pytest.raises(SystemExit, match="another recipe \\(steps 2000, now 3000\\)"):
        spread.check_recipe(tmp_path / "runs", {"steps": 3000, "batch": 32})
