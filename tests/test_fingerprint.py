"""Every appending stage refuses to resume under other settings, naming the first that differs.

One test per stage (caption, extract-landmarks, the model-answer cache, label-imagination,
rollout; finetune --resume is in test_finetune.py): a first run writes some records and the run
card `<out>.run.json`; then each setting that decides the output is changed in turn and the rerun
must refuse, name that setting, load no model and leave the output and its card byte-identical.
Models, adapters and inputs count by content: edited in place they are refused, copied to
another path they resume. `--overwrite` starts again.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from navcot_cli.datasets.synthetic import make_synthetic_world
from navcot_cli.errors import NavcotError
from navcot_cli.files.fingerprint import card_path, content_hash, file_sha256, first_difference
from navcot_cli.models.backends.fake import FakeBackend
from navcot_cli.models.spec import BackendSpec, LazyBackend, build_backend


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("world")
    make_synthetic_world(out, scans=4, unseen_scans=2, train_paths=4, val_paths=3, seed=0)
    return out


def _fake_model(d: Path, seed: int = 0) -> Path:
    """A folder with a model's files (never loaded here: a refusal comes before any load)."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text('{"model_type": "llama"}')
    (d / "model.safetensors").write_bytes(np.random.default_rng(seed).bytes(2048))
    return d


def _edit_in_place(d: Path) -> None:
    """New weights in the same folder, as a new training run into the same --out leaves them."""
    w = d / "model.safetensors"
    w.write_bytes(w.read_bytes()[::-1])


def _no_load(*a, **k):
    raise AssertionError("a model was loaded")


def _refused(run, out: Path, changes):
    """Each (change, name): run(change) refuses naming `name`; out and its card stay as they were."""
    before, card = out.read_bytes(), card_path(out).read_bytes()
    assert before
    for change, name in changes:
        with pytest.raises(
            NavcotError,
            match=rf"made with other settings \(fingerprint in {card_path(out).name}\): "
            rf"{name} (is .* now, was |is .* now and was not recorded)",
        ):
            run(change)
        assert out.read_bytes() == before and card_path(out).read_bytes() == card, name


# --------------------------------------------------------------------------- helpers
def test_content_hashes_follow_bytes_not_paths(tmp_path):
    a = _fake_model(tmp_path / "a")
    b = tmp_path / "b"
    shutil.copytree(a, b)
    (b / "run_card.json").write_text("{}")  # a run's log does not decide its answers
    assert content_hash(a) == content_hash(b)
    _edit_in_place(b)
    assert content_hash(a) != content_hash(b)
    f = tmp_path / "f.bin"
    f.write_bytes(b"x" * (2 << 20))
    h = file_sha256(f)
    f.write_bytes(b"y" * (2 << 20))  # same size: the mtime/ctime in the cache key sees the change
    assert file_sha256(f) != h
    assert first_difference({"a": 1, "b": 2}, {"a": 1, "b": 3}) == "b is 3 now, was 2"
    assert first_difference({"a": 1}, {"a": 1}) is None


# --------------------------------------------------------------------------- extract-landmarks + cache
def test_extract_landmarks_and_its_answer_cache(world, tmp_path, monkeypatch):
    import navcot_cli.labelling.landmarks as lmk
    import navcot_cli.models as models
    from navcot_cli.labelling.landmarks import LandmarkConfig, extract_landmarks

    # offline extractor: split, episodes (by content) and vocabulary decide the output
    w2 = tmp_path / "world2"
    shutil.copytree(world, w2)
    cfg = LandmarkConfig(split="val_unseen", limit=2, quiet=True)
    out = tmp_path / "off.jsonl"
    assert extract_landmarks(w2, out, cfg)["written"] == 2
    assert json.loads(card_path(out).read_text())["settings"]["backend"] == "offline"
    assert extract_landmarks(w2, out, replace(cfg, limit=3))["resumed"] == 2  # --limit only extends the run
    split = w2 / "R2R" / "R2R_val_unseen.json"
    eps = json.loads(split.read_text())
    eps[0]["instructions"][0] = "Walk into the red kitchen and stop."
    split.write_text(json.dumps(eps))
    _refused(
        lambda c: extract_landmarks(w2, out, replace(cfg, **c)),
        out,
        [(dict(split="val_seen"), "split"), ({}, "episodes")],
    )
    shutil.copy(world / "R2R" / "R2R_val_unseen.json", split)
    (w2 / "REVERIE" / "BBox.tar.gz").write_bytes(b"")
    _refused(lambda c: extract_landmarks(w2, out, replace(cfg, **c)), out, [({}, "vocabulary")])

    # an LLM: model by content, device, decoding, prompt; the answer cache has its own card
    model = _fake_model(tmp_path / "lm")
    fake = FakeBackend(responses={"Instruction": "kitchen, door"})
    monkeypatch.setattr(models, "get_backend", lambda *a, **k: fake)
    hf = LandmarkConfig(split="val_unseen", limit=2, backend=BackendSpec("hf", model=str(model)), quiet=True)
    out = tmp_path / "hf.jsonl"
    cache = tmp_path / "answers.jsonl"
    assert extract_landmarks(world, out, hf, cache_path=cache)["model_calls"] == 2
    monkeypatch.setattr(models, "get_backend", _no_load)
    copy = tmp_path / "lm_copy"
    shutil.copytree(model, copy)  # the same model at another path resumes
    copied = BackendSpec("hf", model=str(copy))
    assert extract_landmarks(world, out, replace(hf, backend=copied), cache_path=cache)["resumed"] == 2

    def run(c):
        return extract_landmarks(world, out, replace(hf, **c), cache_path=cache)

    _refused(
        run,
        out,
        [
            (dict(backend="offline"), "backend"),
            (dict(backend=BackendSpec("hf", model=str(model), device="cuda")), "device"),
            (dict(max_new_tokens=8), "max_new_tokens"),
        ],
    )
    monkeypatch.setattr(lmk, "PROMPT", lmk.PROMPT.replace("List the landmarks", "Name the landmarks"))
    _refused(run, out, [({}, "prompt")])
    monkeypatch.undo()
    monkeypatch.setattr(models, "get_backend", _no_load)
    _edit_in_place(model)
    _refused(run, out, [({}, "model_path")])
    # a new output on the old cache: the cache refuses the edited model, and the new output is not left behind
    with pytest.raises(NavcotError, match=rf"{cache.name}: made with other settings .*: model_path is "):
        extract_landmarks(world, tmp_path / "new.jsonl", hf, cache_path=cache)
    assert not (tmp_path / "new.jsonl").exists() and not card_path(tmp_path / "new.jsonl").exists()
    # --overwrite starts the output and the cache again
    monkeypatch.setattr(models, "get_backend", lambda *a, **k: fake)
    s = extract_landmarks(world, out, replace(hf, overwrite=True), cache_path=cache)
    assert s["resumed"] == 0 and s["written"] == 2 and s["model_calls"] == 2


# --------------------------------------------------------------------------- label-imagination
def test_label_imagination(world, tmp_path, monkeypatch):
    from navcot_cli.datasets import load_episodes
    from navcot_cli.labelling import label as lab
    from navcot_cli.labelling.label import LabelConfig, label_imagination
    from navcot_cli.models.weights.embedders import default_sentence_model

    w2 = tmp_path / "world2"
    shutil.copytree(world, w2)
    eps = load_episodes(w2, "r2r", "val_unseen")[:2]
    lm = tmp_path / "lm.jsonl"
    lm.write_text(
        "".join(
            json.dumps({"instr_id": e.instr_id, "instruction": e.instruction, "landmarks": ["kitchen", "door"]}) + "\n"
            for e in eps
        )
    )
    cfg = LabelConfig(split="val_unseen", limit=1, quiet=True)
    out = tmp_path / "labels.jsonl"
    label_imagination(w2, lm, out, cfg)
    monkeypatch.setattr(lab._Scorer, "_load", _no_load)
    copy = tmp_path / "minilm"
    shutil.copytree(default_sentence_model(), copy)  # the same embedder at another path: same settings
    assert label_imagination(w2, lm, out, replace(cfg, model_path=str(copy)))["steps_written"] == 0
    lm2 = tmp_path / "lm2.jsonl"
    lm2.write_text(lm.read_text().replace('"door"', '"stairs"'))
    capfile = next((w2 / "captions" / "langnav").glob("*.json"))

    def run(c):
        return label_imagination(w2, c.pop("landmarks", lm), out, replace(cfg, **c))

    _refused(
        run,
        out,
        [
            (dict(landmarks=lm2), "landmarks"),
            (dict(mode="image", images=str(w2), model_path=str(copy)), "mode"),
            (dict(device="cuda"), "device"),
        ],
    )
    (copy / "config.json").write_text((copy / "config.json").read_text().replace("}", ', "x": 1}', 1))
    _refused(run, out, [(dict(model_path=str(copy)), "model")])
    capfile.write_text(capfile.read_text() + "\n")  # any byte of the captions
    _refused(run, out, [({}, "captions_content")])


# --------------------------------------------------------------------------- caption
def test_caption(tmp_path, monkeypatch):
    from navcot_cli.labelling import caption as cap
    from navcot_cli.labelling.caption import CaptionConfig, caption_views

    img = tmp_path / "img" / "scanA" / "vp1"
    img.mkdir(parents=True)
    for v in range(36):
        Image.fromarray(np.full((8, 8, 3), v, dtype=np.uint8)).save(img / f"{v}.jpg")

    class Captioner:  # stands in for BLIP: the refusals come before any captioner is built
        def __init__(self, path, device):
            pass

        def __call__(self, images, prompt, n, views):
            return [f"{prompt} view {int(np.asarray(i)[0, 0, 0])}" for i in images]

    monkeypatch.setattr(cap, "BlipCaptioner", Captioner)
    model = _fake_model(tmp_path / "blip")
    (model / "config.json").write_text('{"model_type": "blip"}')  # BLIP, not a VLM: its own fingerprint keys
    cfg = CaptionConfig(batch_size=8, quiet=True)
    out = tmp_path / "caps.jsonl"
    caption_views(tmp_path / "img", model, out, cfg)
    monkeypatch.setattr(cap, "BlipCaptioner", _no_load)

    def run(c):
        return caption_views(tmp_path / "img", c.pop("model", model), out, replace(cfg, **c))

    assert run(dict(batch_size=4))["written"] == 0  # batching decides nothing
    _refused(
        run,
        out,
        [
            (dict(prompt="a photo of"), "prompt"),
            (dict(max_new_tokens=5), "max_new_tokens"),
            (dict(device="cuda"), "device"),
            (dict(scans=("scanA",)), "scans"),
            (dict(size=(320, 240)), "size"),
        ],
    )
    _edit_in_place(model)
    _refused(run, out, [({}, "model")])
    monkeypatch.setattr(cap, "BlipCaptioner", Captioner)
    assert run(dict(overwrite=True, prompt="a photo of"))["written"] == 36


def test_caption_by_a_vlm(tmp_path, monkeypatch):
    from navcot_cli.labelling import caption as cap
    from navcot_cli.labelling.caption import CaptionConfig, caption_views

    img = tmp_path / "img" / "scanA" / "vp1"
    img.mkdir(parents=True)
    for v in range(36):
        Image.fromarray(np.full((8, 8, 3), v, dtype=np.uint8)).save(img / f"{v}.png")
    asked = []

    class Captioner:  # stands in for the VLM: records the instruction and the size each view comes at
        def __init__(self, path, device):
            pass

        def __call__(self, images, prompt, n, views):
            asked.extend((prompt, i.size) for i in images)
            return [f"view {v}" for _, _, v in views]

    monkeypatch.setattr(cap, "VisionCaptioner", Captioner)
    model = _fake_model(tmp_path / "vlm")
    (model / "config.json").write_text('{"model_type": "qwen2_vl", "vision_config": {}}')
    cfg = CaptionConfig(batch_size=8, image_size=16, quiet=True)
    out = tmp_path / "caps.jsonl"
    assert caption_views(tmp_path / "img", model, out, cfg)["written"] == 36
    assert set(asked) == {("Describe this view in one short phrase.", (16, 16))}  # '' is the default instruction
    monkeypatch.setattr(cap, "VisionCaptioner", _no_load)

    def run(c):
        return caption_views(tmp_path / "img", model, out, replace(cfg, **c))

    assert run(dict(batch_size=3))["written"] == 0
    assert run(dict(prompt="Describe this view in one short phrase."))["written"] == 0  # the same instruction
    _refused(run, out, [(dict(prompt="Name the room."), "prompt"), (dict(image_size=32), "image_size")])
    _edit_in_place(model)
    _refused(run, out, [({}, "model")])


# --------------------------------------------------------------------------- rollout
def _models_server() -> str:
    """A server that answers only GET /v1/models (a server's fingerprint names what it serves: it is asked)."""
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    class H(BaseHTTPRequestHandler):
        def log_message(self, *a):
            pass

        def do_GET(self):
            data = json.dumps({"object": "list", "data": [{"id": "m", "owned_by": "vllm"}]}).encode()
            self.send_response(200)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return f"http://127.0.0.1:{httpd.server_address[1]}/v1"


def test_rollout(world, tmp_path, monkeypatch):
    from navcot_cli.navigation.loop import run_rollout, work_path
    from navcot_cli.navigation.rollout import RolloutConfig

    def make_rollout_backend(kind, **kw):
        return build_backend(BackendSpec(kind, **kw))

    base, adapter = _fake_model(tmp_path / "base"), _fake_model(tmp_path / "adapter", seed=1)
    fake = FakeBackend(respond=lambda p: "Imagination: kitchen. Filtered observation: B. Action: B.")
    monkeypatch.setattr(LazyBackend, "load", lambda self: fake)  # the records' producer; its settings are the hf ones
    hf = dict(model=base, adapter=adapter, dtype="float32", device="cpu", prefix_cache_mb=1024, lookahead=8)
    cfg = RolloutConfig(split="val_unseen", limit=3, max_moves=3, batch_size=2, quiet=True)
    out = tmp_path / "preds.json"
    run_rollout(world, out, cfg, make_rollout_backend("hf", **hf))
    wpath = work_path(out)
    settings = json.loads(card_path(wpath).read_text())["settings"]
    assert settings["adapter"] == content_hash(adapter) and settings["lookahead"] == 8
    monkeypatch.setattr(LazyBackend, "load", _no_load)
    # what only splits or paces the work resumes
    assert (
        run_rollout(
            world, out, replace(cfg, batch_size=1, shard=(0, 1)), make_rollout_backend("hf", **hf, threads=1)
        ).ran
        == 0
    )

    def run(change):
        c = dict(change)
        kw = {**hf, **{k: c.pop(k) for k in list(c) if k in hf}}
        if change.get("backend") == "openai":  # a server knows its model: no --model/--adapter
            kw = {k: v for k, v in kw.items() if k not in ("model", "adapter")} | {"base_url": _models_server()}
        be = make_rollout_backend(c.pop("backend", "hf"), **kw)
        return run_rollout(c.pop("world", world), out, replace(cfg, **c), be)

    capfile = tmp_path / "caps.jsonl"
    capfile.write_text("")
    _refused(
        run,
        wpath,
        [
            (dict(mode="dap"), "mode"),
            (dict(template="navcot-released"), "template"),
            (dict(captions=str(capfile)), "captions"),
            (dict(style="mapgpt"), "style"),
            (dict(history="full"), "history"),
            (dict(released_start_bug=True), "released_start_bug"),
            (dict(max_new_tokens=8), "max_new_tokens"),
            (dict(max_moves=2), "max_moves"),
            (dict(dtype="bfloat16"), "dtype"),
            (dict(device="cuda"), "device"),
            (dict(lookahead=0), "lookahead"),
            (dict(prefix_cache_mb=0), "prefix_cache_mb"),
            (dict(adapter=None), "adapter"),
            (dict(backend="openai"), "backend"),
        ],
    )
    w2 = tmp_path / "world2"
    shutil.copytree(world, w2)
    split = w2 / "R2R" / "R2R_val_unseen.json"
    eps = json.loads(split.read_text())
    eps[-1]["instructions"][-1] += " Then wait."
    split.write_text(json.dumps(eps))
    capdir = next((w2 / "captions" / "langnav").glob("*.json"))
    _refused(run, wpath, [(dict(world=w2), "episodes")])
    shutil.copy(world / "R2R" / "R2R_val_unseen.json", split)
    capdir.write_text(capdir.read_text() + "\n")
    _refused(run, wpath, [(dict(world=w2), "captions_content")])
    _edit_in_place(adapter)  # a new adapter trained into the same folder
    _refused(run, wpath, [({}, "adapter")])
    _edit_in_place(base)
    _refused(run, wpath, [({}, "model_path")])
    monkeypatch.setattr(LazyBackend, "load", lambda self: fake)
    assert run_rollout(world, out, replace(cfg, overwrite=True), make_rollout_backend("hf", **hf)).ran == 3


# --------------------------------------------------------------------------- another stage's or split's file
def test_a_file_of_another_stage_or_split_is_not_resumed(world, tmp_path):
    from navcot_cli.files.fingerprint import make_card
    from navcot_cli.labelling.landmarks import LandmarkConfig, extract_landmarks

    out = tmp_path / "lm.jsonl"
    extract_landmarks(world, out, LandmarkConfig(split="val_seen", limit=2, quiet=True))
    _refused(
        lambda c: extract_landmarks(world, out, LandmarkConfig(split="val_unseen", quiet=True)), out, [({}, "split")]
    )
    # labels (they have an instr_id too) carry label-imagination's card
    labels = tmp_path / "labels.jsonl"
    labels.write_text('{"instr_id": "1_0", "step": 0, "label": "door", "scores": {}, "view": 3}\n')
    card_path(labels).write_text(json.dumps(make_card({"stage": "label-imagination", "dataset": "r2r"})))
    _refused(lambda c: extract_landmarks(world, labels, LandmarkConfig(quiet=True)), labels, [({}, "stage")])
    # an SFT file or a split file has no run card: its settings are unknown
    sft = tmp_path / "sft.jsonl"
    sft.write_text('{"instr_id": "1_0", "prompt": "p", "completion": "c"}\n')
    with pytest.raises(NavcotError, match="holds records but no run card"):
        extract_landmarks(world, sft, LandmarkConfig(quiet=True))
    assert sft.read_text() == '{"instr_id": "1_0", "prompt": "p", "completion": "c"}\n'
