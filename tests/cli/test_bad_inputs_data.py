"""Bad input to `navcot data ...` and `navcot schema`.

Each case: one line, nothing touched (the rule: bad_input_world.py).
"""

from __future__ import annotations

import pytest
from bad_input_world import (
    D,
    check_one_line,
)

# (id, argv(p, out) -> tuple, a needle the one line must contain)
CASES = [
    # navcot data ...
    ("check-no-folder", lambda p, o: ("data", "check", "--data-dir", p.root / "nowhere"), "nowhere"),
    (
        "check-path-jump",
        lambda p, o: ("data", "check", *D(p.w_jump), "--split", "val_unseen"),
        "1 path jumping between viewpoints that are not adjacent (instr_id ",
    ),
    (
        "oracle-follow-reference-jump",
        lambda p, o: (
            "data",
            "oracle",
            *D(p.w_jump),
            "--split",
            "val_unseen",
            "--follow-reference",
            "--out",
            o / "x.json",
        ),
        "not adjacent",
    ),
    ("check-unknown-split", lambda p, o: ("data", "check", *D(p.world), "--split", "val_nope"), "val_nope"),
    ("synthetic-out-is-file", lambda p, o: ("data", "synthetic", "--out", p.a_file), "is a file"),
    ("synthetic-scans-1", lambda p, o: ("data", "synthetic", "--out", o / "w", "--scans", "1"), "--scans"),
    (
        "make-r4r-onto-r2r",
        lambda p, o: ("data", "make-r4r", *D(p.world), "--split", "train", "--out", p.train_split),
        "R2R_train.json",
    ),
    (
        "make-r4r-unknown-split",
        lambda p, o: ("data", "make-r4r", *D(p.world), "--split", "nope", "--out", o / "r.json"),
        "nope",
    ),
    (
        "make-r4r-out-dir",
        lambda p, o: ("data", "make-r4r", *D(p.world), "--split", "train", "--out", p.a_dir),
        "is a directory",
    ),
    (
        "import-captions-no-source",
        lambda p, o: ("data", "import-captions", "--format", "jsonl", "--out", o / "c.jsonl"),
        "--source",
    ),
    (
        "import-captions-onto-source",
        lambda p, o: ("data", "import-captions", "--format", "jsonl", "--source", p.captions, "--out", p.captions),
        "captions.jsonl",
    ),
    (
        "import-captions-bad-format",
        lambda p, o: ("data", "import-captions", "--format", "blip", "--out", o / "c.jsonl"),
        "'blip' is not one of",
    ),
    (
        "oracle-out-under-file",
        lambda p, o: ("data", "oracle", *D(p.world), "--split", "val_unseen", "--out", p.a_file / "x.json"),
        "is a file, not a folder",
    ),
    (
        "oracle-bad-dataset",
        lambda p, o: ("data", "oracle", "--dataset", "r3r", "--split", "x", "--out", o / "x.json"),
        "'r3r'",
    ),
    (
        "oracle-onto-split",
        lambda p, o: ("data", "oracle", *D(p.world), "--split", "val_unseen", "--out", p.split),
        "R2R_val_unseen.json",
    ),
    (
        "random-walk-steps-0",
        lambda p, o: (
            "data",
            "random-walk",
            *D(p.world),
            "--split",
            "val_unseen",
            "--out",
            o / "r.json",
            "--steps",
            "0",
        ),
        "--steps",
    ),
    (
        "random-walk-steps-huge",
        lambda p, o: (
            "data",
            "random-walk",
            *D(p.world),
            "--split",
            "val_unseen",
            "--out",
            o / "r.json",
            "--steps",
            "1000000000000",
        ),
        "--steps",
    ),
    (
        "synthetic-train-paths-huge",
        lambda p, o: ("data", "synthetic", "--out", o / "w", "--train-paths", "100000000"),
        "--train-paths",
    ),
    (
        "synthetic-val-paths-huge",
        lambda p, o: ("data", "synthetic", "--out", o / "w", "--val-paths", "100000000"),
        "--val-paths",
    ),
    ("synthetic-scans-huge", lambda p, o: ("data", "synthetic", "--out", o / "w", "--scans", "100000000"), "--scans"),
    (
        "random-walk-onto-connectivity",
        lambda p, o: ("data", "random-walk", *D(p.world), "--split", "val_unseen", "--out", p.conn),
        "_connectivity.json",
    ),
    (
        "oracle-out-symlink-loop",
        lambda p, o: ("data", "oracle", *D(p.world), "--split", "val_unseen", "--out", p.loop),
        "loop_a: a symbolic link loop (it leads back to itself); give another path",
    ),
    (
        "import-captions-unknown-scan",
        lambda p, o: (
            "data",
            "import-captions",
            "--format",
            "jsonl",
            "--source",
            p.captions_unknown_scan,
            *D(p.world),
            "--out",
            o / "c.jsonl",
        ),
        "scans have no connectivity file",
    ),
    (
        "import-captions-unknown-viewpoint",
        lambda p, o: (
            "data",
            "import-captions",
            "--format",
            "jsonl",
            "--source",
            p.captions_unknown_vp,
            *D(p.world),
            "--out",
            o / "c.jsonl",
        ),
        "is not in scan",
    ),
    (
        "import-captions-empty-source",
        lambda p, o: ("data", "import-captions", "--format", "jsonl", "--source", p.empty, "--out", o / "c.jsonl"),
        "no captions in it",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_touches_nothing(navcot, inputs, tmp_path, monkeypatch, case):
    check_one_line(navcot, inputs, tmp_path, monkeypatch, case)
