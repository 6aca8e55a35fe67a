"""navcot caption: the skybox renderer on synthetic cube maps, and BLIP captioning end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image
from tiny_vision import make_tiny_blip

from navcot_cli.env.skybox import cube_directions, render_view, sample_cube
from navcot_cli.errors import NavcotError
from navcot_cli.labelling import caption as cap
from navcot_cli.labelling.caption import CaptionConfig, PanoramaImages, caption_views

# A Matterport-like pose: the skybox camera frame has y pointing down (world -z) and z
# horizontal, as the connectivity poses do (e.g. 17DRP5sb8fy/51857544..., rounded).
POSE = np.array([[-1.0, 0, 0], [0, 0, -1.0], [0, -1.0, 0]])
COLOURS = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (0, 255, 255), (255, 0, 255)]


def solid_faces(size=16):
    return [np.tile(np.array(c, np.uint8), (size, size, 1)) for c in COLOURS]


def face_at(img, r, c):
    return COLOURS.index(tuple(int(x) for x in img[r, c]))


def test_level_views_see_the_four_side_faces_in_turn_and_up_down_faces_at_the_edges():
    faces = solid_faces()
    # headings 0, 90, 180, 270 deg at elevation 0: the centre pixel is one side face each,
    # all four different, never the top (0) or bottom (5) face
    centre = [face_at(render_view(faces, POSE, 12 + 3 * k, 64, 48), 24, 32) for k in range(4)]
    assert sorted(centre) == [1, 2, 3, 4]
    # going clockwise (heading +90) steps through the side skyboxes 1 -> 2 -> 3 -> 4 -> 1
    assert all(centre[(k + 1) % 4] == centre[k] % 4 + 1 for k in range(4))
    # looking up (elevation +30) the top image row is the ceiling face 0; looking down the
    # bottom row is the floor face 5 (Matterport: skybox0 = up, skybox5 = down)
    up, down = render_view(faces, POSE, 24, 64, 48), render_view(faces, POSE, 0, 64, 48)
    assert face_at(up, 0, 32) == 0 and face_at(up, 47, 32) != 0
    assert face_at(down, 47, 32) == 5 and face_at(down, 0, 32) != 5
    lvl = render_view(faces, POSE, 12, 64, 48)
    assert {face_at(lvl, r, c) for r in range(48) for c in range(64)} <= {1, 2, 3, 4}  # 60 deg: no top/bottom


def test_side_faces_appear_upright_and_unmirrored():
    size = 64
    faces = []
    for i in range(6):
        f = np.zeros((size, size, 3), np.uint8)
        f[..., 0] = np.arange(size)[None, :] * 4  # red grows left -> right in the file
        f[..., 1] = np.arange(size)[:, None] * 4  # green grows top -> bottom in the file
        f[..., 2] = i * 40
        faces.append(f)
    img = render_view(faces, POSE, 12 + 3 * 1, 64, 48)  # a face centred: heading 90 deg
    assert np.all(np.diff(img[24, 4:60, 0].astype(int)) >= 0) and img[24, 59, 0] > img[24, 4, 0] + 100
    assert np.all(np.diff(img[4:44, 32, 1].astype(int)) >= 0) and img[43, 32, 1] > img[4, 32, 1] + 60


def test_turning_right_by_30_degrees_moves_the_scene_left():
    # the centre ray of heading h + 30 is the ray of heading h at 30 deg right of centre
    w, h = 640, 480
    base = cube_directions(POSE, 0.4, 0.0, w, h)
    nxt = cube_directions(POSE, 0.4 + math.radians(30), 0.0, w, h)
    x = math.tan(math.radians(30)) / (math.tan(math.radians(30)) * w / h)  # NDC x of +30 deg
    col = (x + 1) / 2 * w - 0.5
    c0 = int(math.floor(col))
    ray = base[h // 2, c0] * (1 - (col - c0)) + base[h // 2, c0 + 1] * (col - c0)
    a = ray / np.linalg.norm(ray)
    b = nxt[h // 2, w // 2] / np.linalg.norm(nxt[h // 2, w // 2])
    assert np.dot(a, b) > 0.99999
    # and the image is the simulator's size by default
    assert render_view(solid_faces(), POSE, 5).shape == (480, 640, 3)


def test_sampling_is_continuous_across_face_seams():
    rng = np.random.default_rng(0)
    # a smooth colour field painted on the cube: colour = direction, so any seam error shows
    size = 32
    faces = [None] * 6
    for key, fid in {"+x": 2, "-x": 4, "+y": 0, "-y": 5, "+z": 1, "-z": 3}.items():
        s = (np.arange(size) + 0.5) / size * 2 - 1
        sc, tc = np.meshgrid(s, s)  # (t rows, s cols)
        one = np.ones_like(sc)
        d = {
            "+x": (one, -tc, -sc),
            "-x": (-one, -tc, sc),
            "+y": (sc, one, tc),
            "-y": (sc, -one, -tc),
            "+z": (sc, -tc, one),
            "-z": (-sc, -tc, -one),
        }[key]
        v = np.stack(d, -1)
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
        faces[fid] = ((v + 1) * 127.5).astype(np.float32)
    dirs = rng.normal(size=(2000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    got = sample_cube(faces, dirs) / 127.5 - 1
    assert np.abs(got - dirs).max() < 0.1  # the GL face table and the face file order agree


# ------------------------------------------------------------------ captioning


@pytest.fixture(scope="module")
def blip(tmp_path_factory):
    return make_tiny_blip(tmp_path_factory.mktemp("blip"))


def _views_tree(root, scan="scanA", vps=("vp1", "vp2")):
    for i, vp in enumerate(vps):
        d = root / scan / vp
        d.mkdir(parents=True)
        for v in range(36):
            arr = np.random.default_rng(100 * i + v).integers(0, 255, (48, 64, 3), dtype=np.uint8)
            Image.fromarray(arr).save(d / f"{v}.jpg")


def _lines(p):
    return [json.loads(line) for line in p.read_text().splitlines()]


def test_caption_views_end_to_end_resume_and_no_model_on_rerun(tmp_path, blip, monkeypatch):
    _views_tree(tmp_path / "img")
    cfg = CaptionConfig(batch_size=8, max_new_tokens=6, quiet=True)
    full = tmp_path / "full.jsonl"
    s = caption_views(tmp_path / "img", blip, full, cfg)
    recs = _lines(full)
    assert s["written"] == 72 and len(recs) == 72
    assert {(r["viewpoint"], r["view"]) for r in recs} == {(vp, v) for vp in ("vp1", "vp2") for v in range(36)}
    assert len({r["caption"] for r in recs}) > 3  # captions depend on the image
    assert all(set(r) == {"scan", "viewpoint", "view", "caption"} for r in recs)

    # interrupted after 3 batches, then resumed: same file as the uninterrupted run
    real_call, calls = cap.BlipCaptioner.__call__, []

    def dying(self, images, prompt, n, views):
        calls.append(1)
        if len(calls) > 3:
            raise KeyboardInterrupt
        return real_call(self, images, prompt, n, views)

    part = tmp_path / "part.jsonl"
    monkeypatch.setattr(cap.BlipCaptioner, "__call__", dying)
    with pytest.raises(KeyboardInterrupt):
        caption_views(tmp_path / "img", blip, part, cfg)
    assert len(_lines(part)) == 24
    monkeypatch.setattr(cap.BlipCaptioner, "__call__", real_call)
    caption_views(tmp_path / "img", blip, part, cfg)
    assert part.read_text() == full.read_text()

    # everything done: a rerun never builds the captioner
    monkeypatch.setattr(cap, "BlipCaptioner", lambda *a, **k: (_ for _ in ()).throw(AssertionError("loaded")))
    s = caption_views(tmp_path / "img", blip, part, cfg)
    assert s["written"] == 0 and not s["model_loaded"]
    # and the store reads it back
    from navcot_cli.text.captions import CaptionStore

    store = CaptionStore.open(part)
    assert store.caption("scanA", "vp2", 35) == recs[-1]["caption"]


def test_skybox_layout_renders_and_captions(tmp_path, blip, synthetic_world):
    data_dir = synthetic_world  # its connectivity has the 16-number poses a skybox render needs
    scan = sorted(
        p.name[: -len("_connectivity.json")] for p in (data_dir / "connectivity").glob("*_connectivity.json")
    )[0]
    vp = json.loads((data_dir / "connectivity" / f"{scan}_connectivity.json").read_text())[0]["image_id"]
    sky = tmp_path / "scans" / scan / "matterport_skybox_images"
    sky.mkdir(parents=True)
    for i, f in enumerate(solid_faces(32)):
        Image.fromarray(f).save(sky / f"{vp}_skybox{i}_sami.jpg")
    imgs = PanoramaImages(tmp_path / "scans", "skybox", data_dir, size=(64, 48))
    assert imgs.viewpoints(scan) == [vp]
    assert imgs.load(scan, vp, 30).size == (64, 48)
    cfg = CaptionConfig(layout="skybox", batch_size=12, max_new_tokens=4, size=(64, 48), quiet=True)
    s = caption_views(tmp_path / "scans", blip, tmp_path / "c.jsonl", cfg, data_dir=data_dir)
    assert s["written"] == 36
    (sky / f"{vp}_skybox3_sami.jpg").unlink()
    with pytest.raises(NavcotError, match="skybox3_sami.jpg: skybox face missing"):
        PanoramaImages(tmp_path / "scans", "skybox", data_dir, size=(64, 48)).load(scan, vp, 0)


def test_only_candidate_views_and_missing_image_error(tmp_path, blip, synthetic_world):
    from navcot_cli.datasets import load_episodes

    data_dir = synthetic_world
    scan = load_episodes(data_dir, "r2r", "val_unseen")[0].scan
    wanted = cap.candidate_views(data_dir, [scan])
    from navcot_cli.datasets import load_episodes
    from navcot_cli.env import NavGraphs
    from navcot_cli.labelling.label import expert_steps

    g = NavGraphs.from_data_dir(data_dir)[scan]
    # every view an expert step looks through is a candidate view, and far fewer than 36 per viewpoint
    for e in (e for e in load_episodes(data_dir, "r2r", "val_unseen") if e.scan == scan):
        assert {(scan, vp, v) for vp, v in expert_steps(g, e) if v is not None} <= wanted
    assert {k[1] for k in wanted} == set(g.ids) and len(wanted) < 8 * len(g.ids)
    root = tmp_path / "img"
    for s, vp, v in wanted:
        (root / s / vp).mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.full((48, 64, 3), v * 7, np.uint8)).save(root / s / vp / f"{v}.jpg")
    cfg = CaptionConfig(only_candidate_views=True, splits=("val_unseen",), max_new_tokens=4, quiet=True)
    s = caption_views(root, blip, tmp_path / "c.jsonl", cfg, data_dir=data_dir)
    assert s["written"] == len(wanted)
    assert {(r["scan"], r["viewpoint"], r["view"]) for r in _lines(tmp_path / "c.jsonl")} == wanted
    # the full 36-view mode on the same folder names the first missing file
    with pytest.raises(NavcotError, match=rf"\.jpg: view image missing \(scan {scan}"):
        caption_views(root, blip, tmp_path / "d.jsonl", CaptionConfig(scans=(scan,), quiet=True))


def test_cli_caption_errors(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    navcot = str(Path(sys.executable).parent / "navcot")
    model = tmp_path / "m"  # beside the output, not holding it: an output inside the model folder is refused
    model.mkdir()
    (model / "config.json").write_text("{}")  # passes the model-folder check; never loaded
    r = subprocess.run(
        [
            navcot,
            "caption",
            "--images",
            str(tmp_path / "nope"),
            "--model",
            str(model),
            "--out",
            str(tmp_path / "c.jsonl"),
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1 and r.stderr.strip() == f"Error: {tmp_path / 'nope'}: image folder not found"
    (tmp_path / "img").mkdir()
    r = subprocess.run(
        [
            navcot,
            "caption",
            "--images",
            str(tmp_path / "img"),
            "--layout",
            "cubes",
            "--model",
            str(model),
            "--out",
            str(tmp_path / "c.jsonl"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "'cubes' is not one of 'views', 'skybox'" in r.stderr and "Traceback" not in r.stderr
