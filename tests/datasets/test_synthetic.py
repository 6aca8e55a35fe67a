"""The synthetic world: official layout, readable by every loader, deterministic, informative captions."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from navcot_cli.datasets import load_episodes
from navcot_cli.datasets.synthetic import OBJECTS, make_synthetic_world
from navcot_cli.env import NavGraphs, candidates, start_state
from navcot_cli.text.captions import CaptionStore


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    make_synthetic_world(out, seed=3)
    return out


def _digest(folder: Path) -> str:
    h = hashlib.sha1()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_layout_and_counts(world):
    stats = json.loads(json.dumps(make_synthetic_world(world.parent / "again", seed=3)))
    assert stats["scans"] == 6 and stats["train_paths"] == 40 and stats["val_unseen_paths"] == 10
    scans = (world / "connectivity" / "scans.txt").read_text().split()
    assert len(scans) == 6
    for split in ("train", "val_seen", "val_unseen", "test"):
        assert (world / "R2R" / f"R2R_{split}.json").exists()
    # one official connectivity entry: 16-float pose, N-long visibility lists
    entry = json.loads((world / "connectivity" / f"{scans[0]}_connectivity.json").read_text())[0]
    assert set(entry) >= {"image_id", "pose", "included", "visible", "unobstructed", "height"}
    assert len(entry["pose"]) == 16 and len(entry["unobstructed"]) == 16


def test_deterministic(world, tmp_path):
    make_synthetic_world(tmp_path / "a", seed=3)
    assert _digest(tmp_path / "a") == _digest(world)
    make_synthetic_world(tmp_path / "b", seed=4)
    assert _digest(tmp_path / "b") != _digest(world)


def test_paths_are_shortest_and_splits_disjoint(world):
    graphs = NavGraphs.from_data_dir(world)
    train = load_episodes(world, "r2r", "train")
    unseen = load_episodes(world, "r2r", "val_unseen")
    assert len(train) == 120 and len(unseen) == 30  # 3 instructions per path
    assert {e.scan for e in train}.isdisjoint({e.scan for e in unseen})
    for ep in train + unseen:
        g = graphs[ep.scan]
        assert 4 <= len(ep.path) <= 7
        for a, b in zip(ep.path, ep.path[1:]):
            assert b in g.adjacent(a)
        assert g.path_length(ep.path) == pytest.approx(g.distance(ep.path[0], ep.path[-1]))
    test = load_episodes(world, "r2r", "test")
    assert all(len(e.path) == 1 for e in test)


def test_every_graph_connected(world):
    graphs = NavGraphs.from_data_dir(world)
    for scan in graphs.scans():
        g = graphs[scan]
        assert (g.distances < float("inf")).all(), scan


def test_candidate_views_name_the_neighbour(world):
    """The caption of the view that looks at a neighbour names that neighbour's room and object,
    and the instruction's last landmark is what the goal's captions show."""
    graphs = NavGraphs.from_data_dir(world)
    store = CaptionStore.open("langnav", data_dir=world)
    ep = load_episodes(world, "r2r", "val_unseen")[0]
    g = graphs[ep.scan]
    state = start_state(ep.scan, ep.path[0], ep.heading)
    cands = candidates(g, state)
    assert cands
    seen_from = {}
    for vp in g.ids:
        for c in candidates(g, start_state(ep.scan, vp, 0.0)):
            seen_from.setdefault(c.viewpoint, set()).add(store.caption(ep.scan, vp, c.view_index))
    # every viewpoint looks the same from all its neighbours (its own room and object)
    assert all(len(caps) == 1 for caps in seen_from.values())
    goal_caption = next(iter(seen_from[ep.path[-1]]))
    obj = goal_caption.split(" with a ")[1]
    assert obj in ep.instruction
    # views that look at no neighbour describe the room itself
    assert store.caption(ep.scan, ep.path[0], 0).startswith("the floor of")


def test_data_check_has_a_row_for_the_views(tmp_path, navcot):
    """`data check` counts the option views a folder of views holds and names the first one missing (it had
    no row for views/)."""
    w = tmp_path / "w"
    assert navcot("data", "synthetic", "--out", w, "--scans", "3", "--train-paths", "1", "--views").code == 0

    def views_row():
        r = navcot("data", "check", "--data-dir", w, "--json")
        return next(row for row in json.loads(r.out)["rows"] if row["what"] == "views")

    n = sum(1 for _ in (w / "views").rglob("*.png"))
    assert views_row() == {"what": "views", "status": "ok", "detail": f"{n}/{n} option views of 3 scans"}
    gone = sorted((w / "views").rglob("*.png"))[0]
    gone.unlink()
    row = views_row()
    assert row["status"] == "missing" and f"{n - 1}/{n}" in row["detail"] and str(gone) in row["detail"], row


def test_views_draw_each_neighbour_and_leave_the_other_files_alone(world, tmp_path, navcot):
    """`--views` adds views/{scan}/{vp}/{view}.png (the room's colour, the object's shape) of every
    candidate view, and every file the world had stays byte-identical."""
    import numpy as np
    from PIL import Image

    from navcot_cli.datasets.synthetic_views import ROOM_COLOURS, object_look
    from navcot_cli.env.views import view_path

    r = navcot("data", "synthetic", "--out", tmp_path / "w", "--seed", "3", "--views")
    assert r.code == 0, r.err
    views = tmp_path / "w" / "views"
    assert _digest(world) == _digest_without(tmp_path / "w", ("views", ".navcot"))  # .navcot: the CLI's manifest
    graphs = NavGraphs.from_data_dir(world)
    store = CaptionStore.open("langnav", data_dir=world)
    looks = {}
    n = 0
    for scan in graphs.scans():
        g = graphs[scan]
        for vp in g.ids:
            for c in candidates(g, start_state(scan, vp, 0.0)):
                px = np.asarray(Image.open(view_path(views, scan, vp, c.view_index)))
                assert px.shape == (48, 64, 3)
                looks.setdefault(store.caption(scan, vp, c.view_index), set()).add(px.tobytes())
                n += 1
    assert json.loads(r.out)["view_images"] == n == sum(1 for _ in views.rglob("*.png"))
    # one image per caption, and different captions never the same image
    assert all(len(v) == 1 for v in looks.values())
    assert len({next(iter(v)) for v in looks.values()}) == len(looks)
    assert len(set(map(tuple, ROOM_COLOURS))) == 12 and len({object_look(o) for o in OBJECTS}) == 16


def _digest_without(folder: Path, skip: tuple[str, ...]) -> str:
    h = hashlib.sha1()
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.relative_to(folder).parts[0] not in skip:
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()
