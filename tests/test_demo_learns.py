"""The training chain teaches (issue: "learns the format, not the task"): `make demo DEMO_ARGS=--synthetic`, the
demo's own recipe on the synthetic world, gives a CoT agent and a DAP agent that beat the random walk on the same
unseen episodes, read the options, and do not write one imagination at every step.

Calibrated on seeds 0-2 (README, "The synthetic world: does the chain teach?"): CoT SR 27.3-30.7 and DAP SR
26.0-31.3 against the random walk's 17.3; nDTW 12-16 (CoT) and 7-8 (DAP) points above it. Before this round's
fixes (NavCoT's one-shot example, four heads of 16, 72 scans) the same demo gave SR 10.3 against the random
walk's 18.3, and its agent wrote three imaginations for most of its steps. The margins below are about half the
smallest seed's (teacher-forced on the 48 held-out records the demo evaluates: action 0.71-0.75, imagination
0.58). About ten minutes on 2 cores.
"""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _demo_module():
    spec = importlib.util.spec_from_file_location("navcot_demo", REPO / "examples" / "demo.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_synthetic_demo_agents_beat_the_random_walk(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")]))
    run = _demo_module().main(["--synthetic", "--runs-dir", str(tmp_path)])
    rows = {r["agent"]: r for r in json.loads((run / "comparison.json").read_text())}
    walk = rows["random walk (5 moves)"]
    for name in ("navcot CoT (trained agent)", "same backbone, DAP"):
        agent = rows[name]
        assert agent["episodes"] == walk["episodes"] == 150
        assert agent["sr"] >= walk["sr"] + 4, (name, agent["sr"], walk["sr"])
        assert agent["ndtw"] >= walk["ndtw"] + 3, (name, agent["ndtw"], walk["ndtw"])
        assert agent["stop_rate"] >= 90, name  # it ends its episodes itself, not at the move limit
    cot = rows["navcot CoT (trained agent)"]["imaginations"]
    assert not cot["collapsed"] and cot["distinct"] >= 10 and cot["top_share"] < 0.35, cot
    # teacher-forced on held-out records: the letter well above chance (1 / options ~ 0.3), the imagination learnt
    metrics = json.loads((run / "finetune" / "run_card.json").read_text())["metrics"]
    assert metrics["action_acc"] >= 0.5 and metrics["imagination_acc"] >= 0.4, metrics
