"""build-sft --observations images|both: records name the views their prompts show, never pixels; captions
(the default) stay byte for byte what they were; a missing image is one line before anything is written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from navcot_cli.datasets.synthetic import make_synthetic_world
from navcot_cli.env.views import view_path
from navcot_cli.errors import NavcotError
from navcot_cli.records import SFTSample, read_records
from navcot_cli.records.view_markers import MARKER, prompt_views


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("world")
    make_synthetic_world(out, train_paths=8, val_paths=3, seed=1, views=True)
    return out


def _build(navcot, world, out, *flags):
    r = navcot(
        "build-sft", "--data-dir", world, "--split", "train", "--tasks", "dap,tfv", "--out", out, "--quiet", *flags
    )
    assert r.code == 0, r.err
    return [rec for _, rec in read_records(out, SFTSample)]


def _query(prompt: str) -> str:
    return prompt.rsplit("Input: ", 1)[1]  # the step itself, after the (text-only) in-context example


def test_captions_is_the_default_byte_for_byte(navcot, world, tmp_path):
    _build(navcot, world, tmp_path / "plain.jsonl")
    recs = _build(navcot, world, tmp_path / "captions.jsonl", "--observations", "captions")
    assert (tmp_path / "plain.jsonl").read_bytes() == (tmp_path / "captions.jsonl").read_bytes()
    plain, captions = (json.loads((tmp_path / f"{n}.jsonl.run.json").read_text()) for n in ("plain", "captions"))
    given = plain.pop("options"), captions.pop("options")  # what each command was given: --out, --observations
    assert plain == captions  # every setting and count the same
    assert "observations" not in given[0] and given[1]["observations"] == "captions"
    assert all(r.images is None and "<|view:" not in r.prompt for r in recs)
    assert "observations" not in json.loads((tmp_path / "plain.jsonl.run.json").read_text())["prompt"]


def test_images_name_each_option_view_and_the_card_says_so(navcot, world, tmp_path):
    out = tmp_path / "images.jsonl"
    recs = _build(navcot, world, out, "--observations", "images", "--image-size", "32")
    assert recs and all(r.images for r in recs)
    for r in recs:
        shown = prompt_views(r.prompt)
        assert [(v.scan, v.viewpoint, v.view) for v in r.images] == shown
        assert all(view_path(world / "views", *v) is not None for v in shown)
        query = _query(r.prompt)
        assert " to <a " not in query and "with a" not in query  # no caption reaches the step
        if r.task == "dap":  # one image per option but stop
            assert len(MARKER.findall(query)) == len(r.letters) - 1
            assert "B. " in query and " to <|view:" in query
    assert "pixel" not in out.read_text() and max(len(x) for x in out.read_text().splitlines()) < 4000
    card = json.loads(Path(str(out) + ".run.json").read_text())
    assert card["prompt"]["observations"] == "images" and card["prompt"]["image_size"] == 32
    assert card["settings"]["views"] == str((world / "views").resolve())
    # the History repeats the direction, not an image
    later = next(r for r in recs if r.step > 0 and r.task == "dap")
    assert "<|view:" not in _query(later.prompt).split("History:")[1]


def test_both_shows_caption_then_image(navcot, world, tmp_path):
    recs = _build(navcot, world, tmp_path / "both.jsonl", "--observations", "both")
    q = _query(recs[0].prompt)
    assert "B. " in q and " to <a " in q and "> <|view:" in q


def test_a_missing_view_is_one_line_and_nothing_is_written(navcot, world, tmp_path):
    views = tmp_path / "views"
    shutil.copytree(world / "views", views)
    shown = _build(navcot, world, tmp_path / "ok.jsonl", "--observations", "images")[0].images[0]
    gone = view_path(views, shown.scan, shown.viewpoint, shown.view)
    gone.unlink()  # a view an expert step shows
    out = tmp_path / "sft.jsonl"
    r = navcot(
        "build-sft", "--data-dir", world, "--out", out, "--tasks", "dap", "--observations", "images", "--views", views
    )
    assert r.code == 1 and r.err.count("\n") == 1, r.err
    assert "view image missing" in r.err and gone.parent.name in r.err
    assert not out.exists() and not Path(str(out) + ".run.json").exists()
    r = navcot("build-sft", "--data-dir", world, "--tasks", "dap", "--out", out, "--observations", "pixels")
    assert r.code == 2 and not out.exists()


def test_a_record_whose_images_disagree_with_its_prompt_is_refused_on_read(navcot, world, tmp_path):
    out = tmp_path / "images.jsonl"
    _build(navcot, world, out, "--observations", "images")
    line = json.loads(out.read_text().splitlines()[0])
    line["images"] = line["images"][::-1] + [{"scan": "x", "viewpoint": "y", "view": 3}]
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps(line) + "\n")
    with pytest.raises(NavcotError, match=r"bad.jsonl:1: field 'images'"):
        list(read_records(bad, SFTSample))
