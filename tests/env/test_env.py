"""The environment against the simulator's own numbers (NavGPT's navigable files were dumped from it)."""

import json
import math

import pytest

from navcot_cli.env import AgentState, NavGraphs, candidates, move_to, start_state
from navcot_cli.env.geometry import VIEW_RAD, snap_heading
from navcot_cli.errors import NavcotError


def test_all_scans_candidates_match_simulator(data_dir, graphs):
    """Every viewpoint of all 90 scans: same neighbours, headings, elevations, distances, and the
    chosen view's angular distance equals the simulator's `ang_dis`."""
    nav_dir = data_dir / "navgpt" / "navigable"
    files = sorted(nav_dir.glob("*_navigable.json"))
    assert len(files) == 90
    n_vp = n_edge = 0
    for f in files:
        scan = f.name.split("_")[0]
        nav = json.loads(f.read_text())
        g = graphs[scan]
        for vp, nbrs in nav.items():
            n_vp += 1
            cs = {c.viewpoint: c for c in candidates(g, AgentState(scan, vp, 12))}
            assert set(cs) == set(nbrs), (scan, vp)
            for nb, ref in nbrs.items():
                n_edge += 1
                c = cs[nb]
                assert (
                    abs(math.remainder(c.heading - ref["heading"], 2 * math.pi)) < 1e-3
                )  # float32 in the simulator; one pair is 1.4 mm apart
                assert abs(c.elevation - ref["elevation"]) < 1e-3
                assert abs(c.distance - ref["distance"]) < 1e-4
                vh, ve = (c.view_index % 12) * VIEW_RAD, (c.view_index // 12 - 1) * VIEW_RAD
                ang = math.hypot(math.remainder(c.heading - vh, 2 * math.pi), c.elevation - ve)
                assert abs(ang - ref["ang_dis"]) < 1e-3
    assert n_vp == 10567


def test_start_heading_snaps_like_simulator(data_dir, graphs):
    """The simulator's shortest agent log starts at the R2R heading snapped to 30 degrees."""
    from navcot_cli.datasets import load_episodes

    agent = json.loads((data_dir / "R2R/agents/val_unseen_shortest_agent.json").read_text())
    eps = {e.instr_id: e for e in load_episodes(data_dir, "r2r", "val_unseen")}
    for rec in agent:
        e = eps[rec["instr_id"]]
        s = start_state(e.scan, e.path[0], e.heading)
        assert abs(rec["trajectory"][0][1] - s.heading) < 1e-9
        assert s.view_index == 12 + snap_heading(e.heading)


def test_shortest_paths_agree_with_r2r_distance(data_dir, graphs):
    """R2R's `distance` field is the shortest-path length of its (shortest) path."""
    from navcot_cli.files.reads import load_json

    for item in load_json(data_dir / "R2R" / "R2R_val_seen.json"):
        g = graphs[item["scan"]]
        d = g.distance(item["path"][0], item["path"][-1])
        assert abs(d - item["distance"]) < 0.01
        sp = g.shortest_path(item["path"][0], item["path"][-1])
        assert abs(g.path_length(sp) - d) < 1e-9


def test_move_keeps_candidate_view(synthetic_graphs):
    graphs = synthetic_graphs
    scan = graphs.scans()[0]
    g = graphs[scan]
    s = start_state(scan, g.ids[0], 0.0)
    c = candidates(g, s)[0]
    s2 = move_to(s, c)
    assert s2.viewpoint == c.viewpoint and s2.view_index == c.view_index
    assert abs(s2.heading - (c.view_index % 12) * VIEW_RAD) < 1e-12


def test_unknown_scan_and_viewpoint_are_clear_errors(synthetic_graphs, tmp_path):
    graphs = synthetic_graphs
    scan = graphs.scans()[0]
    with pytest.raises(NavcotError, match="unknown scan 'nope'"):
        graphs["nope"]
    with pytest.raises(NavcotError, match=f"unknown viewpoint 'xyz' in scan {scan}"):
        graphs[scan].distance("xyz", graphs[scan].ids[0])
    with pytest.raises(NavcotError, match="connectivity folder not found"):
        NavGraphs(tmp_path / "missing")


def test_snap_heading_rounds_half_up():
    assert snap_heading(0.0) == 0
    assert snap_heading(math.radians(14.9)) == 0
    assert snap_heading(math.radians(15.1)) == 1
    assert snap_heading(math.radians(359)) == 0
    assert snap_heading(-math.radians(30)) == 11


def test_shortest_paths_without_scipy_are_as_short(synthetic_world):
    # The GPU machine has no scipy: its fallback predecessors (from the numpy distances) give paths along
    # real edges, from a to b, exactly as long as scipy's (a tie may pick another path of that length).
    graphs = NavGraphs.from_data_dir(synthetic_world)  # our own copy: its cache is changed below
    for scan in graphs.scans()[:3]:
        g = graphs[scan]
        scipy_pred, fallback = g._predecessors, g._predecessors_from_distances()
        assert ((fallback < 0) == (scipy_pred < 0)).all()
        for a in g.ids[:: max(1, len(g.ids) // 8)]:
            for b in g.ids:
                paths = []
                for pred in (fallback, scipy_pred):
                    g.__dict__["_predecessors"] = pred  # the cached_property's slot
                    paths.append(g.shortest_path(a, b))
                mine, theirs = paths
                assert mine[0] == a and mine[-1] == b
                assert all(g.ix(y) in g.neighbors[g.ix(x)] for x, y in zip(mine, mine[1:]))
                assert g.path_length(mine) == pytest.approx(g.path_length(theirs))
