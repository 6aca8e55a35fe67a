"""Bad input to init-model, finetune and export.

Each case: one line, nothing touched (the rule: bad_input_world.py).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest
from bad_input_world import (
    VISUAL,
    D,
    _snapshot,
    check_one_line,
)

# (id, argv(p, out) -> tuple, a needle the one line must contain)
CASES = [
    # init-model
    (
        "init-model-no-sft",
        lambda p, o: ("init-model", "--sft", p.root / "nosft.jsonl", "--out", o / "m"),
        "nosft.jsonl",
    ),
    ("init-model-size", lambda p, o: ("init-model", "--sft", p.sft, "--out", o / "m", "--size", "huge"), "'huge'"),
    ("init-model-onto-sft", lambda p, o: ("init-model", "--sft", p.sft, "--out", p.sft), "is a file"),
    # finetune
    (
        "finetune-not-a-model",
        lambda p, o: ("finetune", "--model", p.not_model, "--train", p.sft, "--out", o / "r"),
        "not a model folder",
    ),
    (
        "finetune-model-missing",
        lambda p, o: ("finetune", "--model", p.root / "nomodel", "--train", p.sft, "--out", o / "r"),
        "nomodel",
    ),
    (
        "finetune-max-steps-0",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--max-steps", "0"),
        "--max-steps",
    ),
    (
        "finetune-lr-nan",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--lr", "nan"),
        "--lr",
    ),
    (
        "finetune-lr-inf",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--lr", "inf"),
        "--lr",
    ),
    (
        "finetune-micro-0",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--micro-batch", "0"),
        "--micro-batch",
    ),
    (
        "finetune-global-0",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--global-batch", "0"),
        "--global-batch",
    ),
    (
        "finetune-warmup-2",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--warmup-frac", "2"),
        "--warmup-frac",
    ),
    (
        "finetune-method",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--method", "bais"),
        "'bais' is not one of 'bias', 'adapter', 'lora', 'full'",
    ),
    (
        "finetune-precision",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--precision", "fp8"),
        "'fp8'",
    ),
    (
        "finetune-train-and-hf",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--hf-dataset", "x/y", "--out", o / "r"),
        "exactly one",
    ),
    ("finetune-no-train", lambda p, o: ("finetune", "--model", p.model, "--out", o / "r"), "--train FILE"),
    (
        "finetune-train-is-dir",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.a_dir, "--out", o / "r"),
        "a_dir",
    ),
    (
        "finetune-eval-bad-line",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--eval", p.bad_sft, "--out", o / "r"),
        "bad_sft.jsonl:2: field 'completion'",
    ),
    (
        "finetune-train-bad-line",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.bad_sft, "--out", o / "r"),
        "bad_sft.jsonl:2: field 'completion'",
    ),
    (
        "finetune-eval-empty",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--eval", p.empty, "--out", o / "r"),
        "empty.jsonl: no records",
    ),
    (
        "finetune-out-is-model",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", p.model),
        "input",
    ),
    (
        "finetune-out-is-file",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", p.a_file),
        "a_file.txt: is a file, expected a folder",
    ),
    (
        "finetune-cut-weights",
        lambda p, o: ("finetune", "--model", p.cut_weights, "--train", p.sft, "--out", o / "r"),
        "cut_weights: model.safetensors: cut short",
    ),
    (
        "finetune-config-only",
        lambda p, o: ("finetune", "--model", p.config_only, "--train", p.sft, "--out", o / "r"),
        "config_only: holds no weights",
    ),
    (
        "finetune-no-tokenizer",
        lambda p, o: ("finetune", "--model", p.no_tokenizer, "--train", p.sft, "--out", o / "r"),
        "no_tokenizer: holds no tokenizer",
    ),
    # export
    ("export-unfinished", lambda p, o: ("export", p.unfinished_run, "--out", o / "e"), "unfinished"),
    (
        "export-into-earlier-export",
        lambda p, o: ("export", p.tiny_run, "--out", p.earlier_export),
        "earlier_export: holds an earlier navcot output; pass --overwrite to replace it",
    ),
    ("export-bad-card", lambda p, o: ("export", p.badcard_run, "--out", o / "e"), "run_card.json:1"),
    (
        "export-other-base",
        lambda p, o: ("export", p.tiny_run, "--base-model", p.tiny_other, "--out", o / "e"),
        "field 'base_model'",
    ),
    (
        "finetune-init-from-unfinished",
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_base,
            "--train",
            p.sft,
            "--init-from",
            p.unfinished_run,
            "--out",
            o / "r",
        ),
        "unfinished",
    ),
    (
        "finetune-init-from-other-base",
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_other,
            "--train",
            p.sft,
            "--init-from",
            p.tiny_run,
            "--out",
            o / "r",
        ),
        "field 'base_model'",
    ),
    (
        "finetune-micro-above-global",
        lambda p, o: (
            "finetune",
            "--model",
            p.model,
            "--train",
            p.sft,
            "--out",
            o / "r",
            "--global-batch",
            "2",
            "--micro-batch",
            "4",
        ),
        "--micro-batch 4 is larger than --global-batch 2",
    ),
    (
        "finetune-dry-run-micro-above-global",
        lambda p, o: ("finetune", "--model", p.model, "--dry-run", "--global-batch", "2", "--micro-batch", "4"),
        "--micro-batch 4 is larger than --global-batch 2",
    ),
    (
        "finetune-resume-torn-checkpoint",
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_base,
            "--train",
            p.sft,
            "--out",
            p.torn_run,
            "--resume",
            "--max-steps",
            "2",
            "--global-batch",
            "2",
            "--micro-batch",
            "2",
        ),
        "step-1/state.pt: not a whole checkpoint",
    ),
    (
        "finetune-resume-finished-no-checkpoint",  # it trained from step 0 and replaced the run
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_base,
            "--train",
            p.sft,
            "--out",
            p.tiny_run,
            "--resume",
            "--max-steps",
            "2",
            "--global-batch",
            "2",
            "--micro-batch",
            "2",
        ),
        "whose checkpoints are gone); pass --overwrite to train it anew",
    ),
    (
        "finetune-resume-unfinished-no-checkpoint",  # it trained from step 0 and replaced the run
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_base,
            "--train",
            p.sft,
            "--out",
            p.unfinished_run,
            "--resume",
            "--max-steps",
            "2",
            "--global-batch",
            "2",
            "--micro-batch",
            "2",
        ),
        "unfinished_run: no checkpoint to continue from (no ",
    ),
    (
        "finetune-images-text-model",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft_images, "--out", o / "r"),
        "is text-only",
    ),
    (
        "finetune-vlm-adapter-method",
        lambda p, o: VISUAL["finetune"](p, o) + ("--method", "adapter"),
        "--method adapter is not offered for a vision-language model",
    ),
    (
        "finetune-out-onto-views",
        lambda p, o: ("finetune", "--model", p.vlm, "--train", p.sft_images, "--views", p.views, "--out", p.views),
        "is an input of this command",
    ),
    (
        "finetune-vlm-init-from",
        lambda p, o: VISUAL["finetune"](p, o) + ("--init-from", "org/a-hub-run"),
        "--init-from is not offered for a vision-language model",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_touches_nothing(navcot, inputs, tmp_path, monkeypatch, case):
    check_one_line(navcot, inputs, tmp_path, monkeypatch, case)


@pytest.mark.parametrize("method,limit", [("full", 100_000), ("bias", 20_000), ("bias", 2_000)])
def test_a_full_disk_under_finetune_is_one_line(inputs, tmp_path, method, limit):
    """Issue 20: a full disk while finetune saves (the weights: safetensors' own I/O error; the tokenizer:
    the tokenizers library's) was a traceback. A file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored) makes
    every write past `limit` bytes fail as a full disk does, without a mount."""
    import resource
    import signal
    import subprocess

    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    before = _snapshot(inputs.tiny_base)
    out = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "navcot_cli",
            "finetune",
            "--model",
            str(inputs.tiny_base),
            "--train",
            str(inputs.sft),
            "--out",
            str(out),
            "--method",
            method,
            "--max-steps",
            "1",
            "--global-batch",
            "2",
            "--micro-batch",
            "2",
            "--save-every",
            "1",
            "--quiet",
        ],
        preexec_fn=limited,
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")},
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and "Traceback" not in r.stderr and len(lines) == 1, r.stderr[-3000:]
    assert lines[0].startswith(f"Error: {out}/") and "the disk is full or a size limit was reached" in lines[0], lines
    assert not (out / "run_card.json").exists()
    assert _snapshot(inputs.tiny_base) == before


@pytest.mark.parametrize("command", ["init-model", "export"])
def test_a_full_disk_under_init_model_and_export_is_one_error_line(inputs, tmp_path, command):
    """Issue 20: a full disk while init-model or export saved the weights was safetensors' traceback; the
    file-size limit of the finetune case above stands in for it. (transformers' own save bars may precede it.)"""
    import resource
    import signal
    import subprocess

    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    out = tmp_path / "out"
    argv = {
        "init-model": ["init-model", "--sft", str(inputs.sft), "--out", str(out), "--size", "tiny"],
        "export": ["export", str(inputs.tiny_run), "--out", str(out)],
    }[command]
    before = _snapshot(inputs.root)
    r = subprocess.run(
        [sys.executable, "-m", "navcot_cli", *argv],
        preexec_fn=limited,
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")},
    )
    errors = [x for x in r.stderr.splitlines() if x.startswith("Error: ")]
    assert r.returncode == 1 and "Traceback" not in r.stderr and len(errors) == 1, r.stderr[-3000:]
    assert errors[0].startswith(f"Error: {out}") and "the disk is full or a size limit was reached" in errors[0]
    assert not out.exists() and _snapshot(inputs.root) == before


@pytest.mark.parametrize("command", ["init-model", "export"])
def test_quiet_hides_transformers_bars_under_init_model_and_export(inputs, tmp_path, command):
    """Issue 20: init-model and export had no --quiet, and transformers' "Loading weights" and "Writing model
    shards" bars filled stderr. Each run is a fresh process: in this one transformers' bars may already be off."""
    import subprocess

    argv = {
        "init-model": ["init-model", "--sft", str(inputs.sft), "--size", "tiny", "--bench-steps", "0"],
        "export": ["export", str(inputs.tiny_run)],
    }[command]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
    env.pop("HF_HUB_DISABLE_PROGRESS_BARS", None)
    errs = {}
    for quiet in ((), ("--quiet",)):
        out = tmp_path / f"out{len(quiet)}"
        r = subprocess.run(
            [sys.executable, "-m", "navcot_cli", *argv, "--out", str(out), *quiet],
            capture_output=True,
            text=True,
            check=False,
            timeout=300,
            env=env,
        )
        assert r.returncode == 0 and (out / "config.json").is_file(), r.stderr[-3000:]
        errs[quiet] = r.stderr
    assert "Writing model shards" in errs[()] and "it/s" in errs[()], errs[()]  # what --quiet is to hide
    assert "Loading weights" not in errs[("--quiet",)] and "Writing model shards" not in errs[("--quiet",)]
    assert "it/s" not in errs[("--quiet",)], errs[("--quiet",)]


def test_an_exported_model_keeps_its_runs_prompt_checks(navcot, inputs, tmp_path):
    """An exported folder is refused under other prompts as its run is (it ran with exit 0: the export's own
    record held the settings, and rollout did not read it)."""
    out = tmp_path / "export"
    assert navcot("export", inputs.tiny_run, "--out", out, "--quiet").code == 0, "export failed"
    assert json.loads((out / "navcot_export.json").read_text())["prompt"]["template"] == "navcot"
    r = navcot(
        "rollout", *D(inputs.world), "--split", "val_unseen", "--model", out, "--template", "navcot-no-example",
        "--out", tmp_path / "p.json",
    )  # fmt: skip
    lines = r.err.strip().splitlines()
    assert r.code != 0 and len(lines) == 1 and "navcot_export.json: field 'prompt'" in lines[0], r.err
    assert not (tmp_path / "p.json").exists()
