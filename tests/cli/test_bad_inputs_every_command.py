"""Bad input to every command.

Each case: one line, nothing touched (the rule: bad_input_world.py).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest
from test_bad_inputs_build_sft import CASES as BUILD_SFT_CASES
from test_bad_inputs_data import CASES as DATA_CASES
from test_bad_inputs_labelling import CASES as LABELLING_CASES
from test_bad_inputs_rollout import CASES as ROLLOUT_CASES
from test_bad_inputs_score_report import CASES as SCORE_REPORT_CASES
from test_bad_inputs_training import CASES as TRAINING_CASES
from test_bad_inputs_visual import CASES as VISUAL_CASES

CASES = [
    *BUILD_SFT_CASES,
    *DATA_CASES,
    *LABELLING_CASES,
    *ROLLOUT_CASES,
    *SCORE_REPORT_CASES,
    *TRAINING_CASES,
    *VISUAL_CASES,
]


def test_at_least_fifty_kinds_over_every_subcommand():
    import typer.main

    from navcot_cli.cli import app, load_commands

    assert len(CASES) >= 50
    load_commands()  # typer builds the group from the commands registered so far
    root = typer.main.get_command(app)
    commands = {n for n, c in root.commands.items() if not hasattr(c, "commands")} - {"label-imagination"}
    commands |= {f"data {n}" for n in root.commands["data"].commands}
    tried = set()
    for _, argv, _ in CASES:
        args = argv(_Any(), Path("o"))
        tried.add(" ".join(args[:2]) if args[0] == "data" else args[0])
    known = {
        "score",
        "data check",
        "data synthetic",
        "data make-r4r",
        "data import-captions",
        "data oracle",
        "data random-walk",
        "caption",
        "extract-landmarks",
        "label",
        "build-sft",
        "init-model",
        "finetune",
        "rollout",
        "merge-rollouts",
        "report",
    }
    assert known <= tried, sorted(known - tried)
    assert not (commands & known) - tried


class _Any:
    """Stands in for the inputs namespace when only the command names are wanted."""

    def __getattr__(self, name):
        return Path(name)


def test_debug_shows_the_traceback(inputs, tmp_path, monkeypatch, capsys):
    import sys

    from navcot_cli.cli import main
    from navcot_cli.errors import NavcotError

    monkeypatch.setenv("NAVCOT_DEBUG", "1")
    monkeypatch.setattr(
        sys,
        "argv",
        ["navcot", "score", str(tmp_path / "none.json"), "--split", "val_unseen", "--data-dir", str(inputs.world)],
    )
    with pytest.raises(NavcotError):
        main()


def test_an_unwritable_place_is_one_line(navcot, inputs, tmp_path):
    """An OSError that no check foresaw is still one line naming the path: a folder that cannot be
    made (under /proc) and, when not root, a folder without write permission."""
    import os

    targets = [Path("/proc") / f"navcot-{os.getpid()}" / "x.json"] if Path("/proc/self").is_dir() else []
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    if not os.access(ro, os.W_OK):  # root may write anywhere
        targets.append(ro / "x.json")
    try:
        for target in targets:
            r = navcot("data", "oracle", "--data-dir", inputs.world, "--split", "val_unseen", "--out", target)
            lines = r.err.strip().splitlines()
            assert r.code == 1 and len(lines) == 1 and "Traceback" not in r.err, r.err
            assert lines[0].startswith("Error: ") and str(target.parent) in lines[0], lines[0]
            assert not target.exists()
    finally:
        ro.chmod(0o700)
    assert list(ro.iterdir()) == []


def test_silent_wrong_runs_say_so(navcot, inputs, tmp_path):
    """Issue 20: a full finetune given as --adapter runs its own weights (--model unused): said before
    anything loads; a rollout whose answers mostly fail to parse (a base model without its adapter)
    ends 0 with a warning line; --quiet hides transformers' "Loading weights" bar too."""
    from navcot_cli.models.weights.peft_methods import MethodConfig
    from navcot_cli.training.finetune import FinetuneConfig, finetune

    full = tmp_path / "full_run"
    finetune(
        FinetuneConfig(
            model=str(inputs.tiny_base),
            out=str(full),
            train=str(inputs.sft),
            max_steps=1,
            global_batch=2,
            micro_batch=2,
            quiet=True,
            method=MethodConfig(method="full"),
        )
    )
    r = navcot(
        "rollout",
        "--data-dir",
        inputs.world,
        "--split",
        "val_unseen",
        "--model",
        inputs.tiny_wide,
        "--adapter",
        full,
        "--out",
        tmp_path / "p.json",
        "--limit",
        "1",
        "--max-moves",
        "2",
        "--quiet",
    )
    lines = r.err.strip().splitlines()
    assert r.code == 0, r.err
    assert lines[0] == (
        f"Warning: --adapter {full} is a full finetune ({full / 'model'} holds every weight): the model "
        f"that runs is {full / 'model'}; --model {inputs.tiny_wide} is not used"
    ), lines[0]
    assert "Loading weights" not in r.err and "it/s" not in r.err, r.err
    r = navcot(
        "rollout",
        "--data-dir",
        inputs.world,
        "--split",
        "val_unseen",
        "--model",
        inputs.tiny_base,
        "--out",
        tmp_path / "q.json",
        "--limit",
        "1",
        "--max-moves",
        "2",
        "--quiet",
        "--json",
    )
    summary = json.loads(r.out)
    asked = sum(n for k, n in summary["parse_status"].items() if k != "not_asked")
    warn = [x for x in r.err.splitlines() if x.startswith("Warning: ")]
    assert r.code == 0 and asked and len(warn) == 1, r.err
    assert f"{asked} of {asked} model answers (100%) did not parse" in warn[0] and "--adapter" in warn[0], warn


def test_a_pipe_path_is_read_once(navcot, inputs):
    """Issue 24: `navcot score <(cat preds.json)` was refused as "not a file"; a pipe is read once."""
    import subprocess

    cmd = (
        f'{sys.executable} -m navcot_cli score <(cat "{inputs.preds}") --data-dir "{inputs.world}" '
        "--split val_unseen --json"
    )
    r = subprocess.run(
        ["bash", "-c", cmd],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")},
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["episodes"] == len(json.loads(inputs.preds.read_text()))
