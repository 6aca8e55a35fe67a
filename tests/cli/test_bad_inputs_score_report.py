"""Bad input to score and report.

Each case: one line, nothing touched (the rule: bad_input_world.py).
"""

from __future__ import annotations

import json

import pytest
from bad_input_world import (
    D,
    check_one_line,
)

# (id, argv(p, out) -> tuple, a needle the one line must contain)
CASES = [
    (
        "score-deeply-nested",
        lambda p, o: ("score", p.deep_doc, *D(p.world), "--split", "val_unseen"),
        "deep.json: not valid JSON (nested deeper than navcot reads)",
    ),
    (
        "score-duplicate",
        lambda p, o: ("score", p.preds_dup, *D(p.world), "--split", "val_unseen"),
        "preds_dup.json:10: field 'instr_id': duplicate instr_id",
    ),
    (
        "score-integer-instr-id",  # RxR's 1 was read as "1" and scored
        lambda p, o: ("score", p.preds_int_id, *D(p.world), "--dataset", "rxr", "--split", "val_unseen"),
        "preds_int_id.json:2: field 'instr_id' must be a string, got integer",
    ),
    (
        "score-numbers-as-strings",
        lambda p, o: ("score", p.preds_strnum, *D(p.world), "--split", "val_unseen"),
        "preds_strnum.json:1: field 'trajectory[0]' heading and elevation must be numbers, got strings",
    ),
    # score
    (
        "score-missing",
        lambda p, o: ("score", p.root / "nopreds.json", *D(p.world), "--split", "val_unseen"),
        "nopreds.json",
    ),
    ("score-dir", lambda p, o: ("score", p.a_dir, *D(p.world), "--split", "val_unseen"), "a_dir"),
    ("score-gzip-json", lambda p, o: ("score", p.gz_json, *D(p.world), "--split", "val_unseen"), "preds_gz.json"),
    (
        "score-bom-list",
        lambda p, o: ("score", p.preds_bom, *D(p.world), "--split", "val_unseen"),
        "preds_bom.json:1: field 'trajectory' is empty",
    ),
    (
        "score-bad-line",
        lambda p, o: ("score", p.preds_badline, *D(p.world), "--split", "val_unseen"),
        "preds_badline.jsonl:2",
    ),
    (
        "score-per-episode-onto-preds",
        lambda p, o: ("score", p.preds, *D(p.world), "--split", "val_unseen", "--per-episode", p.preds),
        "preds.json",
    ),
    (
        "score-heading-nan",
        lambda p, o: ("score", p.preds_heading_nan, *D(p.world), "--split", "val_unseen"),
        "preds_heading_nan.json:1: field 'trajectory[0][1]' must be a finite number, got NaN",
    ),
    (
        "score-elevation-infinity",
        lambda p, o: ("score", p.preds_heading_inf, *D(p.world), "--split", "val_unseen"),
        "preds_heading_inf.json:1: field 'trajectory[0][2]' must be a finite number, got Infinity",
    ),
    (
        "score-heading-word",
        lambda p, o: ("score", p.preds_heading_north, *D(p.world), "--split", "val_unseen"),
        "preds_heading_north.json:1: field 'trajectory[0][1]' must be a number, got string",
    ),
    (
        "score-heading-word-quoted",
        lambda p, o: ("score", p.preds_heading_north_quoted, *D(p.world), "--split", "val_unseen"),
        "field 'trajectory[0]' heading and elevation must be numbers (radians), got 'north', '0'",
    ),
    (
        "score-symlink-loop",
        lambda p, o: ("score", p.loop, *D(p.world), "--split", "val_unseen"),
        "loop_a: a symbolic link loop",
    ),
    ("score-unknown-split", lambda p, o: ("score", p.preds, *D(p.world), "--split", "val_nope"), "val_nope"),
    # issue 20, the second sweep: these ended 0 with a wrong result, or in a traceback
    (
        "score-partial-empty-list",
        lambda p, o: ("score", p.empty_list, *D(p.world), "--split", "val_unseen", "--partial"),
        "empty_list.json: holds no predictions",
    ),
    (
        "report-reasoning-cut-short",
        lambda p, o: (
            "report",
            p.preds_last,
            "--reasoning",
            p.steps_cut,
            *D(p.world),
            "--split",
            "val_unseen",
            "--out",
            o / "r",
        ),
        "a reasoning file cut short",
    ),  # fmt: skip
    (
        "report-reasoning-of-another-rollout",
        lambda p, o: (
            "report",
            p.preds_first,
            "--reasoning",
            p.steps_last,
            *D(p.world),
            "--split",
            "val_unseen",
            "--out",
            o / "r",
        ),
        "predictions and reasoning of two rollouts?",
    ),
    (
        "report-landmarks-of-another-split",
        lambda p, o: (
            "report",
            p.preds_last,
            "--reasoning",
            p.steps_last,
            *D(p.world),
            "--split",
            "val_unseen",
            "--landmarks",
            p.landmarks_train,
            "--out",
            o / "r",
        ),
        "names none of the 2 episodes shown (of another split?)",
    ),  # fmt: skip
    # report
    (
        "report-no-reasoning",
        lambda p, o: ("report", p.preds, "--reasoning", p.root / "noreason.jsonl", *D(p.world), "--out", o / "r"),
        "noreason.jsonl",
    ),
    (
        "report-out-is-file",
        lambda p, o: ("report", p.preds, "--reasoning", p.labels, *D(p.world), "--out", p.a_file),
        "is a file",
    ),
    (
        "report-sample-0",
        lambda p, o: ("report", p.preds, "--reasoning", p.labels, "--out", o / "r", "--sample", "0"),
        "--sample",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_touches_nothing(navcot, inputs, tmp_path, monkeypatch, case):
    check_one_line(navcot, inputs, tmp_path, monkeypatch, case)


@pytest.mark.parametrize("name", ["preds_dup", "preds_strnum", "preds_badline", "preds_int_id"])
def test_data_validate_and_score_apply_one_set_of_rules(navcot, inputs, name):
    """What `score` refuses, `data validate` reports as a bad line, in the same words."""
    f = getattr(inputs, name)
    s = navcot("score", f, "--data-dir", inputs.world, "--split", "val_unseen")
    v = navcot("data", "validate", f, "--format", "predictions")
    assert s.code == 1 and v.code == 1, (s.err, v.out, v.err)
    assert s.err.strip().removeprefix("Error: ") in v.out.splitlines(), (s.err, v.out)
    assert v.err.strip().endswith("1 bad (predictions)"), v.err


def test_rxr_predictions_with_string_ids_still_score(navcot, inputs):
    """RxR's integer instruction_id is turned into a string when its split is read, so navcot's own RxR
    predictions ("0", "1", ...) score; only a JSON number in the predictions file is refused."""
    r = navcot("score", inputs.preds_rxr, *D(inputs.world), "--dataset", "rxr", "--split", "val_unseen", "--json")
    assert r.code == 0, r.err
    assert json.loads(r.out)["sr"] == 100.0, r.out
