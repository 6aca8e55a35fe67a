"""label-imagination on the synthetic world: expert-path views, text mode (real MiniLM), image mode
(tiny CLIPs), resume."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from tiny_vision import make_tiny_hf_clip, make_tiny_open_clip

from navcot_cli.errors import NavcotError
from navcot_cli.files.fingerprint import card_path
from navcot_cli.labelling import label as lab
from navcot_cli.labelling.label import LabelConfig, expert_steps, label_imagination

LANDMARKS = ["kitchen", "bathroom", "staircase", "bedroom"]

# Labelling needs an R2R-layout folder with langnav captions: the synthetic world has one.
pytestmark = pytest.mark.synthetic_world


def _lines(p):
    return [json.loads(line) for line in Path(p).read_text().splitlines()]


@pytest.fixture(scope="module")
def episodes(data_dir):
    from navcot_cli.datasets import load_episodes

    return load_episodes(data_dir, "r2r", "val_unseen")[:6]


def _landmarks_file(path, episodes, lms=LANDMARKS):
    path.write_text("".join(json.dumps({"instr_id": e.instr_id, "landmarks": lms}) + "\n" for e in episodes))
    return path


def test_expert_steps_follow_the_simulator_views(graphs, episodes):
    from navcot_cli.env.geometry import candidates, start_state

    e = episodes[0]
    steps = expert_steps(graphs[e.scan], e)
    assert [vp for vp, _ in steps] == e.path and steps[-1][1] is None
    cands = {c.viewpoint: c.view_index for c in candidates(graphs[e.scan], start_state(e.scan, e.path[0], e.heading))}
    assert steps[0][1] == cands[e.path[1]]
    # the view's heading points at the next viewpoint (within half a view)
    from navcot_cli.env.geometry import heading_elevation

    for (vp, view), nxt in zip(steps, e.path[1:]):
        h, _, _ = heading_elevation(graphs[e.scan], vp, nxt)
        diff = (h - (view % 12) * np.pi / 6 + np.pi) % (2 * np.pi) - np.pi
        assert abs(diff) <= np.pi / 6 + 1e-9
    bad = type(e)(**{**e.to_dict(), "path": [e.path[0], e.path[-1]]}) if len(e.path) > 2 else None
    if bad and e.path[-1] not in graphs[e.scan].adjacent(e.path[0]):
        with pytest.raises(NavcotError, match="is not an edge"):
            expert_steps(graphs[e.scan], bad)


def _planted_captions(path, graphs, episodes):
    """Captions JSONL where each GT next view says which landmark it shows; returns the expected labels."""
    expected, recs = {}, {}
    for e in episodes:
        for t, (vp, view) in enumerate(expert_steps(graphs[e.scan], e)):
            if view is None:
                expected[(e.instr_id, t)] = "stop"
                continue
            key = (e.scan, vp, view)
            if key not in recs:
                recs[key] = LANDMARKS[len(recs) % 4]
            expected[(e.instr_id, t)] = recs[key]
    captions = {
        "kitchen": "a kitchen with an oven and a fridge",
        "bathroom": "a bathroom with a toilet and a shower",
        "staircase": "a staircase with wooden steps going up",
        "bedroom": "a bedroom with a large bed and pillows",
    }
    path.write_text(
        "".join(
            json.dumps({"scan": s, "viewpoint": v, "view": ix, "caption": captions[lm]}) + "\n"
            for (s, v, ix), lm in recs.items()
        )
    )
    return expected


def test_text_mode_real_minilm_picks_the_planted_landmark(data_dir, graphs, episodes, tmp_path):
    caps = tmp_path / "caps.jsonl"
    expected = _planted_captions(caps, graphs, episodes)
    lm = _landmarks_file(tmp_path / "lm.jsonl", episodes)
    out = tmp_path / "im.jsonl"
    cfg = LabelConfig(captions=str(caps), limit=6, quiet=True)
    s = label_imagination(data_dir, lm, out, cfg)
    recs = _lines(out)
    assert s["steps_written"] == len(recs) == sum(len(e.path) for e in episodes)
    assert {(r["instr_id"], r["step"]): r["label"] for r in recs} == expected
    for r in recs:
        if r["label"] == "stop":
            assert r["view"] is None and r["scores"] == {}
        else:
            assert set(r["scores"]) == set(LANDMARKS) and r["label"] == max(r["scores"], key=r["scores"].get)

    # the stored scores are MiniLM cosines of landmark vs caption
    from sentence_transformers import SentenceTransformer

    from navcot_cli.models.weights.embedders import default_sentence_model

    m = SentenceTransformer(str(default_sentence_model()), device="cpu")
    r = next(r for r in recs if r["view"] is not None)
    e = next(e for e in episodes if e.instr_id == r["instr_id"])
    vp = expert_steps(graphs[e.scan], e)[r["step"]][0]
    cap = next(c["caption"] for c in _lines(caps) if (c["scan"], c["viewpoint"], c["view"]) == (e.scan, vp, r["view"]))
    a, b = m.encode(["kitchen", cap], normalize_embeddings=True)
    assert r["scores"]["kitchen"] == pytest.approx(float(a @ b), abs=2e-4)


def test_text_mode_langnav_resume_equals_full_and_rerun_loads_nothing(data_dir, episodes, tmp_path, monkeypatch):
    lm = _landmarks_file(tmp_path / "lm.jsonl", episodes, ["hallway", "stairs", "door", "bedroom", "kitchen"])
    cfg = LabelConfig(captions="langnav", limit=6, chunk=2, quiet=True)
    full = tmp_path / "full.jsonl"
    label_imagination(data_dir, lm, full, cfg)
    lines = full.read_text().splitlines(keepends=True)
    part = tmp_path / "part.jsonl"
    part.write_text("".join(lines[:9]) + lines[9][:25])  # killed mid-line
    shutil.copy(card_path(full), card_path(part))  # ... leaving its run card
    s = label_imagination(data_dir, lm, part, cfg)
    assert s["steps_written"] == len(lines) - 9
    assert part.read_text() == full.read_text()
    # complete: no embedder is built
    monkeypatch.setattr(lab._Scorer, "_load", lambda self: (_ for _ in ()).throw(AssertionError("model loaded")))
    s = label_imagination(data_dir, lm, part, cfg)
    assert s["steps_written"] == 0 and not s["model_loaded"]


def test_empty_landmarks_and_bad_landmark_files(data_dir, episodes, tmp_path):
    lm = _landmarks_file(tmp_path / "lm.jsonl", episodes[:1], [])
    out = tmp_path / "o.jsonl"
    label_imagination(data_dir, lm, out, LabelConfig(limit=1, quiet=True))
    recs = _lines(out)
    # no landmarks: text mode falls back to the ground-truth view's caption
    from navcot_cli.text.captions import CaptionStore

    store = CaptionStore.open("langnav", data_dir=data_dir)
    e = episodes[0]
    assert all(r["fallback"] == "caption" and r["scores"] == {} for r in recs[:-1])
    assert [r["label"] for r in recs[:-1]] == [
        store.caption(e.scan, e.path[t], r["view"]) for t, r in enumerate(recs[:-1])
    ]
    assert recs[-1]["label"] == "stop"
    with pytest.raises(NavcotError, match="no landmarks for 5 instructions"):
        label_imagination(data_dir, lm, tmp_path / "p.jsonl", LabelConfig(limit=6, quiet=True))
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps({"instr_id": "x", "landmarks": "door"}) + "\n")
    with pytest.raises(NavcotError, match=r"bad.jsonl:1: field 'landmarks' must be a list"):
        label_imagination(data_dir, bad, tmp_path / "q.jsonl", LabelConfig(limit=1, quiet=True))
    assert not (tmp_path / "q.jsonl").exists()


def _view_images(root, graphs, episodes):
    for e in episodes:
        for vp, view in expert_steps(graphs[e.scan], e):
            if view is None:
                continue
            d = root / e.scan / vp
            d.mkdir(parents=True, exist_ok=True)
            arr = np.random.default_rng(view).integers(0, 255, (48, 64, 3), dtype=np.uint8)
            Image.fromarray(arr).save(d / f"{view}.jpg")


@pytest.mark.parametrize("kind", ["hf", "open_clip"])
def test_image_mode_tiny_clip_scores_are_clip_cosines(kind, data_dir, graphs, episodes, tmp_path):
    imgs = tmp_path / "views"
    _view_images(imgs, graphs, episodes[:3])
    if kind == "hf":
        model, arch = str(make_tiny_hf_clip(tmp_path / "clip")), "ViT-B-32"
    else:
        arch, ckpt = make_tiny_open_clip(tmp_path / "oc")
        model = str(ckpt)
    lm = _landmarks_file(tmp_path / "lm.jsonl", episodes[:3])
    out = tmp_path / "im.jsonl"
    cfg = LabelConfig(mode="image", model_path=model, clip=kind, clip_arch=arch, images=str(imgs), limit=3, quiet=True)
    label_imagination(data_dir, lm, out, cfg)
    recs = _lines(out)
    assert len(recs) == sum(len(e.path) for e in episodes[:3])
    # recompute one step's scores directly with the same embedder
    from navcot_cli.models.weights import embedders

    emb = embedders.HFClipEmbedder(model) if kind == "hf" else embedders.OpenClipEmbedder(arch, model)
    r = next(r for r in recs if r["view"] is not None)
    e = next(e for e in episodes if e.instr_id == r["instr_id"])
    vp = expert_steps(graphs[e.scan], e)[r["step"]][0]
    im = emb.encode_images([Image.open(imgs / e.scan / vp / f"{r['view']}.jpg").convert("RGB")])[0]
    want = {lm_: round(float(t @ im), 4) for lm_, t in zip(LANDMARKS, emb.encode_text(LANDMARKS))}
    assert r["scores"] == pytest.approx(want, abs=2e-4)
    assert r["label"] == max(r["scores"], key=r["scores"].get)


def test_cli_label_and_alias(data_dir, episodes, tmp_path):
    import subprocess
    import sys

    navcot = str(Path(sys.executable).parent / "navcot")
    lm = _landmarks_file(tmp_path / "lm.jsonl", episodes)
    outs = []
    for cmd in ("label-imagination", "label"):
        out = tmp_path / f"{cmd}.jsonl"
        r = subprocess.run(
            [
                navcot,
                cmd,
                "--data-dir",
                str(data_dir),
                "--landmarks",
                str(lm),
                "--limit",
                "2",
                "--out",
                str(out),
                "--quiet",
                "--json",
            ],
            capture_output=True,
            text=True,
        )
        assert r.returncode == 0, r.stderr
        stats = json.loads(r.stdout)
        assert stats["steps_written"] == stats["steps_in_file"] == sum(len(e.path) for e in episodes[:2])
        outs.append(out.read_text())
    assert outs[0] == outs[1]
    r = subprocess.run(
        [
            navcot,
            "label",
            "--data-dir",
            str(data_dir),
            "--landmarks",
            str(tmp_path / "none.jsonl"),
            "--out",
            str(tmp_path / "x.jsonl"),
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1 and r.stderr.strip() == f"Error: {tmp_path / 'none.jsonl'}: file not found"
    for cmd in ("caption", "extract-landmarks", "label-imagination"):
        h = subprocess.run([navcot, cmd, "--help"], capture_output=True, text=True).stdout
        assert "Example" in h and "Reads" in h and "writes" in h


def test_clip_embedders_match_the_models_own_forward(tmp_path):
    import torch

    from navcot_cli.models.weights.embedders import HFClipEmbedder, OpenClipEmbedder

    texts = ["a kitchen", "the wooden door"]
    ims = [Image.fromarray(np.random.default_rng(i).integers(0, 255, (40, 50, 3), dtype=np.uint8)) for i in range(2)]
    hf = HFClipEmbedder(make_tiny_hf_clip(tmp_path / "hf"))
    enc = hf.tok(texts, padding=True, return_tensors="pt")
    px = hf.proc(images=ims, return_tensors="pt")["pixel_values"]
    with torch.no_grad():
        out = hf.model(**enc, pixel_values=px)  # CLIPModel's own normalised embeddings
    assert np.allclose(hf.encode_text(texts), out.text_embeds.numpy(), atol=1e-5)
    assert np.allclose(hf.encode_images(ims), out.image_embeds.numpy(), atol=1e-5)

    arch, ckpt = make_tiny_open_clip(tmp_path / "oc")
    oc = OpenClipEmbedder(arch, ckpt)
    with torch.no_grad():
        img_f, txt_f, _ = oc.model(torch.stack([oc.preprocess(i) for i in ims]), oc.tok(texts))  # normalised
    assert np.allclose(oc.encode_text(texts), txt_f.numpy(), atol=1e-5)
    assert np.allclose(oc.encode_images(ims), img_f.numpy(), atol=1e-5)
