"""Bad input to build-sft.

Each case: one line, nothing touched (the rule: bad_input_world.py).
"""

from __future__ import annotations

import pytest
from bad_input_world import (
    SFT_DAP,
    D,
    check_one_line,
)

# (id, argv(p, out) -> tuple, a needle the one line must contain)
CASES = [
    (  # ignored without a word under captions
        "build-sft-views-under-captions",
        lambda p, o: (
            *SFT_DAP(p),
            "--views",
            "/nonexistent",
            "--out",
            o / "s",
        ),
        "--views is read only with --observations images|both",
    ),  # fmt: skip
    (
        "build-sft-image-size-under-captions",
        lambda p, o: (
            *SFT_DAP(p),
            "--image-size",
            "112",
            "--out",
            o / "s",
        ),
        "--image-size is read only with --observations images|both",
    ),  # fmt: skip
    (
        "build-sft-deeply-nested-labels",
        lambda p, o: ("build-sft", *D(p.world), "--split", "val_unseen", "--labels", p.deep_lines, "--out", o / "s"),
        "deep.jsonl:1: not valid JSON (nested deeper",
    ),
    (
        "build-sft-deeply-nested-captions",
        lambda p, o: (
            *SFT_DAP(p),
            "--captions",
            p.deep_lines,
            "--out",
            o / "s",
        ),
        "deep.jsonl:1: not valid JSON (nested deeper",
    ),  # fmt: skip
    # build-sft
    (
        "build-sft-onto-labels",
        lambda p, o: ("build-sft", *D(p.world), "--split", "val_unseen", "--labels", p.labels, "--out", p.labels),
        "labels.jsonl",
    ),
    (
        "build-sft-onto-extra",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--tasks",
            "dap",
            "--extra-episodes",
            p.train_split,
            "--out",
            p.train_split,
        ),
        "R2R_train.json",
    ),
    (
        "build-sft-onto-captions",
        lambda p, o: ("build-sft", *D(p.world), "--tasks", "dap", "--captions", p.captions, "--out", p.captions),
        "captions.jsonl",
    ),
    ("build-sft-no-labels", lambda p, o: ("build-sft", *D(p.world), "--out", o / "s.jsonl"), "--labels"),
    (
        "build-sft-n-scans-alone",
        lambda p, o: ("build-sft", *D(p.world), "--tasks", "dap", "--n-scans", "2", "--out", o / "s.jsonl"),
        "--n-scans needs --n-paths",
    ),
    (
        "build-sft-bad-label-step",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--split",
            "val_unseen",
            "--labels",
            p.bad_labels,
            "--out",
            o / "s.jsonl",
        ),
        "bad_labels.jsonl:1: field 'step'",
    ),
    (
        "build-sft-extra-is-dir",
        lambda p, o: ("build-sft", *D(p.world), "--tasks", "dap", "--extra-episodes", p.a_dir, "--out", o / "s.jsonl"),
        "a_dir",
    ),
    ("build-sft-template", lambda p, o: ("build-sft", "--template", "llama", "--out", o / "s.jsonl"), "'llama'"),
    (
        "build-sft-captions-missing",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--tasks",
            "dap",
            "--captions",
            p.root / "nocaps.jsonl",
            "--out",
            o / "s.jsonl",
        ),
        "nocaps.jsonl",
    ),
    (
        "build-sft-unknown-scan",
        lambda p, o: ("build-sft", *D(p.w_scan), "--split", "val_unseen", "--tasks", "dap", "--out", o / "s.jsonl"),
        "noSuchScan",
    ),
    (
        "build-sft-labels-conflict",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--split",
            "val_unseen",
            "--labels",
            p.labels_conflict,
            "--out",
            o / "s.jsonl",
        ),
        "step 0 (first at line 1)",
    ),
    (
        "build-sft-label-past-end",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--split",
            "val_unseen",
            "--labels",
            p.labels_past_end,
            "--out",
            o / "s.jsonl",
        ),
        "whose path has steps 0 to",
    ),
    (
        "build-sft-tokenizer-not-one",
        lambda p, o: ("build-sft", *D(p.world), "--tasks", "dap", "--tokenizer", p.a_dir, "--out", o / "s.jsonl"),
        "--tokenizer",
    ),
    (
        "build-sft-tokenizer-missing",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--tasks",
            "dap",
            "--tokenizer",
            p.root / "no_tok",
            "--out",
            o / "s.jsonl",
        ),
        "no_tok: not found",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_touches_nothing(navcot, inputs, tmp_path, monkeypatch, case):
    check_one_line(navcot, inputs, tmp_path, monkeypatch, case)
