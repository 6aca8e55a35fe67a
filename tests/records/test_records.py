"""Records: every file the stages write reads back through its record type; schemas; validate.

The stages run on the synthetic world (no real data needed): captions (import-captions),
landmarks (extract-landmarks, a fake LLM), imagination labels (label-imagination, MiniLM),
SFT samples (build-sft), a rollout's work file, steps and predictions (a fake agent), the
oracle's predictions and the scorer's per-episode rows.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from navcot_cli.datasets.synthetic import make_synthetic_world
from navcot_cli.errors import NavcotError
from navcot_cli.records import (
    FORMATS,
    Caption,
    ImaginationLabel,
    Landmarks,
    Prediction,
    RolloutEpisode,
    RolloutStep,
    ScoreRow,
    SFTSample,
    read_record_list,
    read_records,
    validate,
)


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    make_synthetic_world(out, seed=0)
    return out


@pytest.fixture(scope="module")
def pipeline(world, tmp_path_factory) -> dict[str, Path]:
    """Every stage once on the synthetic world; {format: a file it wrote}."""
    from navcot_cli.evaluation.scorer import ScoreConfig, run_score
    from navcot_cli.labelling.label import LabelConfig, label_imagination
    from navcot_cli.labelling.landmarks import LandmarkConfig, extract_landmarks
    from navcot_cli.models.backends.fake import FakeBackend
    from navcot_cli.navigation.baselines import OracleConfig, write_oracle
    from navcot_cli.navigation.loop import run_rollout
    from navcot_cli.navigation.rollout import RolloutConfig
    from navcot_cli.text.captions import import_captions
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    d = tmp_path_factory.mktemp("files")
    files = {
        "captions": d / "captions.jsonl",
        "landmarks": d / "landmarks.jsonl",
        "labels": d / "labels.jsonl",
        "sft": d / "sft.jsonl",
        "predictions": d / "preds.json",
        "steps": d / "steps.jsonl",
        "rollout-episodes": d / "preds.json.episodes.jsonl",
        "scores": d / "scores.jsonl",
        "r2r": world / "R2R" / "R2R_val_seen.json",
    }
    import_captions("", "langnav", files["captions"], data_dir=world)
    lm = FakeBackend(respond=lambda p: "kitchen, the red door, stairs")
    extract_landmarks(
        world, files["landmarks"], LandmarkConfig(split="val_seen", backend="fake", quiet=True), backend=lm
    )
    label_imagination(world, files["landmarks"], files["labels"], LabelConfig(split="val_seen", quiet=True))
    build_sft(
        world,
        files["sft"],
        BuildSFTConfig(
            split="val_seen",
            tasks=("cot", "fi", "vif", "ap", "dap"),
            labels=files["labels"],
            captions=str(files["captions"]),
            quiet=True,
        ),
    )
    agent = FakeBackend(
        respond=lambda p: "Imagination: door. Filtered observation: B matches the imagination. Action: B."
    )
    run_rollout(
        world,
        files["predictions"],
        RolloutConfig(split="val_seen", max_moves=3, quiet=True),
        agent,
        reasoning=files["steps"],
    )
    write_oracle(world, d / "oracle.json", OracleConfig(split="val_seen"))
    run_score(d / "oracle.json", world, ScoreConfig(split="val_seen"), per_episode=files["scores"])
    files["oracle"] = d / "oracle.json"
    return files


READ_AS = {
    "captions": Caption,
    "landmarks": Landmarks,
    "labels": ImaginationLabel,
    "sft": SFTSample,
    "steps": RolloutStep,
    "rollout-episodes": RolloutEpisode,
    "scores": ScoreRow,
}


@pytest.mark.parametrize("fmt", sorted(READ_AS))
def test_every_jsonl_a_stage_writes_reads_back_line_for_line(pipeline, fmt):
    path = pipeline[fmt]
    lines = path.read_text().splitlines()
    recs = list(read_records(path, READ_AS[fmt]))
    assert len(recs) == len(lines) > 0
    for (lineno, rec), text in zip(recs, lines):
        assert isinstance(rec, READ_AS[fmt])
        # to_json gives back the very line the stage wrote (same keys, same order, same values)
        assert json.dumps(rec.to_json(), ensure_ascii=False) == text, (fmt, lineno)
    assert validate(path, fmt) == (len(lines), [])


def test_predictions_read_back_and_agree_with_the_work_file(pipeline):
    preds = read_record_list(pipeline["predictions"], Prediction)
    assert [p.to_json() for _, p in preds] == json.loads(pipeline["predictions"].read_text())
    work = {r.instr_id: r for _, r in read_records(pipeline["rollout-episodes"], RolloutEpisode)}
    assert {p.instr_id for _, p in preds} == set(work)
    for _, p in preds:
        assert p.trajectory == work[p.instr_id].trajectory
        assert p.viewpoints[0] == work[p.instr_id].steps[0].viewpoint
    oracle = read_record_list(pipeline["oracle"], Prediction)
    assert len(oracle) == len(preds) and validate(pipeline["oracle"], "predictions") == (len(oracle), [])
    assert validate(pipeline["r2r"], "r2r")[1] == []


def test_sft_samples_carry_their_letters_and_target(pipeline):
    from navcot_cli.text.parser import parse_cot

    for _, s in read_records(pipeline["sft"], SFTSample):
        assert s.letters[0] == "A" and s.action in s.letters
        assert f"{s.letters[-1]}. " in s.prompt
        if s.task in ("cot", "ap", "dap"):
            assert parse_cot(s.completion, list(s.letters)).action == s.action


def test_rollout_steps_are_the_work_files_steps(pipeline):
    steps = [s for _, s in read_records(pipeline["steps"], RolloutStep)]
    work = [s for _, r in read_records(pipeline["rollout-episodes"], RolloutEpisode) for s in r.steps]
    assert sorted(steps, key=lambda s: (s.instr_id, s.step)) == sorted(work, key=lambda s: (s.instr_id, s.step))
    assert all(s.options[0].letter == "A" and s.options[0].viewpoint is None for s in steps)


# ---------------------------------------------------------------- schemas


def test_schema_of_every_format(navcot):
    code, out, _ = navcot("schema")
    assert code == 0
    everything = json.loads(out)
    assert sorted(everything) == sorted(FORMATS)
    for name, cls in FORMATS.items():
        code, out, _ = navcot("schema", name)
        assert code == 0
        schema = json.loads(out)
        assert schema == everything[name] and schema["title"] == name and schema["type"] == "object"
        fields = [f.name for f in dataclasses.fields(cls) if f.name != "extras"]
        assert list(schema["properties"]) == fields
        required = [
            f.name
            for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        ]
        assert schema["required"] == required


def test_schema_says_types_choices_and_nesting():
    s = FORMATS["steps"].json_schema()
    assert s["properties"]["options"] == {
        "type": "array",
        "items": {"$ref": "#/$defs/StepOption"},
        "description": "the options offered, A (stop) first",
    }
    assert s["$defs"]["ParsedAnswer"]["required"] == ["imagination", "filtered_observation", "action", "status"]
    assert "forced_stop" in s["properties"]["resolution"]["enum"]
    c = FORMATS["captions"].json_schema()["properties"]["view"]
    assert (c["type"], c["minimum"], c["maximum"]) == ("integer", 0, 35)
    assert FORMATS["sft"].json_schema()["properties"]["task"]["enum"] == [
        "cot",
        "fi",
        "vif",
        "vif_all",
        "ap",
        "dap",
        "tfv",
        "mev",
    ]


def test_unknown_schema_name_fails_at_parse_time(navcot):
    code, _, err = navcot("schema", "captionz")
    assert code == 2 and "captions" in err


# ---------------------------------------------------------------- validate and errors


def test_validate_finds_every_planted_bad_line(pipeline, tmp_path, navcot):
    lines = pipeline["labels"].read_text().splitlines()
    bad = tmp_path / "labels.jsonl"
    planted = list(lines)
    planted[1] = json.dumps({**json.loads(lines[1]), "step": -1})
    planted[3] = "{not json"
    planted[5] = json.dumps({k: v for k, v in json.loads(lines[5]).items() if k != "label"})
    planted[6] = json.dumps({**json.loads(lines[6]), "scores": {"door": "high"}})
    bad.write_text("\n".join(planted) + "\n")
    code, out, err = navcot("data", "validate", bad, "--format", "labels")
    assert code == 1
    assert out.splitlines() == [
        f"{bad}:2: field 'step' must be an integer >= 0, got -1",
        f"{bad}:4: not valid JSON (Expecting property name enclosed in double quotes)",
        f"{bad}:6: field 'label' is missing",
        f"{bad}:7: field 'scores['door']' must be a number, got string",
    ]
    assert f"{len(lines) - 1} records, 4 bad" in err
    code, out, _ = navcot("data", "validate", pipeline["labels"], "--format", "labels", "--json")
    assert code == 0 and json.loads(out)["bad"] == [] and json.loads(out)["records"] == len(lines)


def test_a_bad_line_stops_a_consumer_with_file_line_and_field(pipeline, tmp_path):
    from navcot_cli.training.build_sft import load_labels

    lines = pipeline["labels"].read_text().splitlines()
    bad = tmp_path / "labels.jsonl"
    bad.write_text("\n".join(lines[:2] + [json.dumps({**json.loads(lines[2]), "view": 40})] + lines[3:]) + "\n")
    with pytest.raises(NavcotError, match=r"labels.jsonl:3: field 'view' must be an integer 0..35, got 40$"):
        load_labels(bad)


def test_nested_field_paths_in_errors():
    step = {
        "instr_id": "1_0",
        "step": 0,
        "viewpoint": "v",
        "prompt": None,
        "raw_output": "",
        "action": "A",
        "action_viewpoint": None,
        "resolution": "parsed",
        "parsed": {"imagination": None, "filtered_observation": None, "action": None, "status": "ok"},
        "options": [{"letter": "A", "viewpoint": None, "text": "stop"}, {"letter": 2, "viewpoint": "w", "text": "x"}],
    }
    with pytest.raises(NavcotError, match=r"^s.jsonl:9: field 'options\[1\].letter' must be a string, got integer$"):
        RolloutStep.from_json(step, "s.jsonl", 9)
    with pytest.raises(NavcotError, match=r"field 'resolution' is 'guessed', expected one of parsed"):
        RolloutStep.from_json({**step, "options": step["options"][:1], "resolution": "guessed"}, "s.jsonl", 9)
    with pytest.raises(NavcotError, match=r"field 'action' is 'C', not one of the offered letters A, B"):
        SFTSample.from_json(
            {
                "id": "x",
                "instr_id": "1",
                "step": 0,
                "task": "dap",
                "prompt": "p",
                "completion": "c",
                "letters": ["A", "B"],
                "action": "C",
            },
            "sft.jsonl",
            1,
        )


def test_records_are_frozen_and_unknown_keys_are_ignored():
    c = Caption.from_json({"scan": "s", "viewpoint": "v", "view": 0, "caption": "a door", "score": 0.9}, "c", 1)
    assert c.to_json() == {"scan": "s", "viewpoint": "v", "view": 0, "caption": "a door"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.caption = "x"  # type: ignore[misc]


def test_resuming_onto_a_file_with_a_bad_middle_record_names_it_and_keeps_the_file(tmp_path):
    """The writer keeps torn last lines and bad JSON to itself (tests/test_jsonl_writer.py); a line that is
    JSON but not this stage's record is found by the record type, named by file:line, and nothing changes."""
    from navcot_cli.records import RecordWriter

    out = tmp_path / "lm.jsonl"
    with RecordWriter(out, Landmarks, key=lambda r: r.instr_id) as w:
        for i in range(4):
            w.write(Landmarks(f"{i}_0", ("door",), instruction="go"))
    lines = out.read_text().splitlines()
    lines[1] = json.dumps({"instr_id": "1_0", "instruction": "go", "landmarks": "door"})
    out.write_text("\n".join(lines) + "\n")
    before = out.read_bytes()
    with pytest.raises(
        NavcotError,
        match=r"lm.jsonl:2: field 'landmarks' must be a list of strings, got string; "
        r"the file is left as it is",
    ):
        RecordWriter(out, Landmarks, key=lambda r: r.instr_id)
    assert out.read_bytes() == before
    with RecordWriter(out, Landmarks, key=lambda r: r.instr_id, overwrite=True) as w:  # --overwrite starts again
        assert w.done == set()


def test_stdout_writer_does_not_resume(capsys):
    from navcot_cli.records import RecordWriter

    with RecordWriter("-", Caption, key=lambda r: (r.scan, r.viewpoint, r.view)) as w:
        assert w.done == set()
        w.write(Caption("s", "v", 1, "a door"))
    assert capsys.readouterr().out == '{"scan": "s", "viewpoint": "v", "view": 1, "caption": "a door"}\n'


def _navcot_pipe(*commands, cwd):
    """Run `navcot A | navcot B | ...` (this checkout's sources) and return the last one's result."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src"), "NAVCOT_DATA": ""}
    data = None
    for args in commands:
        r = subprocess.run(
            [sys.executable, "-m", "navcot_cli", *map(str, args)],
            input=data,
            capture_output=True,
            text=True,
            cwd=cwd,
            env=env,
        )
        assert r.returncode in (0, 1), r.stderr
        data = r.stdout
    return r


def test_dash_pipes_data_through_stdout_and_stdin(world, tmp_path):
    # predictions on stdout, scored from stdin; the scorer's table goes to stderr when its rows take stdout
    r = _navcot_pipe(
        ("data", "oracle", "--split", "val_seen", "--out", "-", "--data-dir", world),
        ("score", "-", "--split", "val_seen", "--data-dir", world, "--json"),
        cwd=tmp_path,
    )
    assert r.returncode == 0 and json.loads(r.stdout)["sr"] == 100.0
    r = _navcot_pipe(
        ("data", "oracle", "--split", "val_seen", "--out", "-", "--data-dir", world),
        ("score", "-", "--split", "val_seen", "--data-dir", world, "--per-episode", "-"),
        cwd=tmp_path,
    )
    rows = [ScoreRow.from_json(json.loads(x), "<stdout>", k) for k, x in enumerate(r.stdout.splitlines(), 1)]
    assert rows and all(row.sr == 100.0 for row in rows) and "SPL" in r.stderr
    # build-sft's samples on stdout, checked by `data validate -`
    r = _navcot_pipe(
        ("build-sft", "--split", "val_seen", "--tasks", "dap", "--out", "-", "--data-dir", world, "--quiet"),
        ("data", "validate", "-", "--format", "sft"),
        cwd=tmp_path,
    )
    assert r.returncode == 0 and r.stdout == "" and " 0 bad (sft)" in r.stderr
    assert not list(tmp_path.iterdir())  # no file named '-', nothing else written


def test_validate_names_a_stage_settings_card_given_as_a_run_card(tmp_path, navcot):
    """`data validate OUT.run.json --format run-card` said "field 'command' is missing" of build-sft's own card:
    it is a stage's settings card, not a finetune run card, and the line says which it is."""
    w, sft = tmp_path / "w", tmp_path / "sft.jsonl"
    assert navcot("data", "synthetic", "--out", w, "--scans", "3", "--train-paths", "1").code == 0
    assert navcot("build-sft", "--data-dir", w, "--split", "train", "--tasks", "dap", "--out", sft).code == 0
    r = navcot("data", "validate", f"{sft}.run.json", "--format", "run-card")
    assert r.code == 1 and "a stage's settings card" in r.out and "field 'command'" not in r.out, r.out
