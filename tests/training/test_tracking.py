"""`finetune --report-to`: what the tracker holds is what the run card says; a tracker that is not installed
is one line before anything loads."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.synthetic_world


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, data_dir):
    from navcot_cli.models.weights.tiny import make_tiny_llama
    from navcot_cli.records import SFTSample, read_records
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    root = tmp_path_factory.mktemp("tracking")
    sft = root / "sft.jsonl"
    build_sft(data_dir, sft, BuildSFTConfig(split="val_unseen", tasks=("dap",), quiet=True))
    texts = [r.prompt + r.completion for _, r in read_records(sft, SFTSample)]
    return sft, make_tiny_llama(root / "model", texts)


def test_tensorboard_holds_the_run_cards_losses_and_metrics(navcot, inputs, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    sft, model = inputs
    out = tmp_path / "run"
    r = navcot(
        "finetune", "--model", model, "--train", sft, "--eval", sft, "--eval-limit", "4", "--max-steps", "6",
        "--global-batch", "2", "--lr", "1e-2", "--out", out, "--report-to", "tensorboard", "--quiet",
    )  # fmt: skip
    assert r.code == 0, r.err
    card = json.loads((out / "run_card.json").read_text())
    assert card["training"]["report_to"] == "tensorboard" and card["training"]["logs"] == "logs/navcot-finetune"
    events = EventAccumulator(str(out / card["training"]["logs"]))
    events.Reload()
    logged = [(e.step, e.value) for e in events.Scalars("train/loss")]
    assert [s for s, _ in logged] == [h["step"] for h in card["history"]] == list(range(1, 7))
    assert [v for _, v in logged] == pytest.approx([h["loss"] for h in card["history"]], rel=1e-6)
    lrs = [e.value for e in events.Scalars("train/lr")]
    assert lrs == pytest.approx([h["lr"] for h in card["history"]], rel=1e-6, abs=1e-12)
    (eval_loss,) = events.Scalars("eval/eval_loss")
    assert eval_loss.step == 6 and eval_loss.value == pytest.approx(card["metrics"]["eval_loss"], rel=1e-6)
    marker = json.loads((out / ".navcot").read_text())
    assert any(f.startswith("logs/navcot-finetune/") for f in marker["files"])  # the run's own files


def test_a_tracker_that_is_not_installed_is_one_line(navcot, inputs, tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a))
    sft, model = inputs
    out = tmp_path / "run"
    r = navcot("finetune", "--model", model, "--train", sft, "--out", out, "--report-to", "wandb")
    assert r.code != 0 and r.err.strip() == (
        "Error: --report-to wandb: the wandb package is not installed (pip install wandb)"
    )
    assert not out.exists()


def test_no_tracker_writes_no_logs(navcot, inputs, tmp_path):
    sft, model = inputs
    out = tmp_path / "run"
    r = navcot("finetune", "--model", model, "--train", sft, "--max-steps", "2", "--global-batch", "2", "--out", out)
    assert r.code == 0 and not (out / "logs").exists()
    assert "report_to" not in json.loads((out / "run_card.json").read_text())["training"]
