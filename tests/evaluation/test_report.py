"""`navcot report` on the synthetic world's val_unseen episodes with a hand-made rollout.

The rollout: episode 0 follows the ground truth; episode 1 takes one deliberate
detour at step 1 (to a neighbour off the path) and comes back; episode 2 leaves
the path at step 1 and stops there. Its model output carries HTML that must be
shown, not run.
"""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import pytest

EVIL = '<script>alert("x")</script><img src=x onerror=alert(1)>'

# The report reads any R2R-layout folder: the synthetic world (no real data needed).
pytestmark = pytest.mark.synthetic_world


def _options(graph, vp):
    opts = [{"letter": "A", "viewpoint": None, "text": "stop"}]
    for k, nb in enumerate(graph.adjacent(vp)):
        opts.append({"letter": chr(ord("B") + k), "viewpoint": nb, "text": f"go to <the view toward {nb[:6]}>"})
    return opts


def agent_paths(episodes, graphs):
    """The three agents' viewpoint paths (see module docstring)."""
    e0, e1, e2 = episodes[:3]
    g1, g2 = graphs[e1.scan], graphs[e2.scan]
    off1 = next(v for v in g1.adjacent(e1.path[1]) if v not in e1.path)
    off2 = next(v for v in g2.adjacent(e2.path[1]) if v not in e2.path)
    return [list(e0.path), e1.path[:2] + [off1] + e1.path[1:], e2.path[:2] + [off2]]


def write_rollout(tmp: Path, episodes, graphs) -> tuple[Path, Path]:
    preds, lines = [], []
    for ep, path in zip(episodes, agent_paths(episodes, graphs)):
        g = graphs[ep.scan]
        # In-place turns repeat a viewpoint in the trajectory, as the simulator logs them.
        preds.append({"instr_id": ep.instr_id, "trajectory": [[path[0], 0.0, 0.0]] + [[v, 0.5, 0.0] for v in path]})
        for t, vp in enumerate(path):
            opts = _options(g, vp)
            nxt = path[t + 1] if t + 1 < len(path) else None
            act = next(o["letter"] for o in opts if o["viewpoint"] == nxt)
            fo = act
            if ep is episodes[1] and t == 2:  # reasoning that contradicts the action
                fo = next(o["letter"] for o in opts if o["letter"] not in (act, "A"))
            imag = "stop" if nxt is None else max(re.findall(r"[a-z]+", ep.instruction.lower()), key=len)
            raw = f"Imagination: {imag}. Filtered observation: {fo} matches the imagination. Action: {act}."
            status = "ok" if fo == act else "contradiction"
            if ep is episodes[2] and t == 0:
                imag, raw = EVIL, raw + EVIL
            lines.append(
                {
                    "instr_id": ep.instr_id,
                    "step": t,
                    "viewpoint": vp,
                    "options": opts,
                    "prompt": "p",
                    "raw_output": raw,
                    "parsed": {"imagination": imag, "filtered_observation": fo, "action": act, "status": status},
                    "action": act,
                    "action_viewpoint": nxt,
                    "resolution": "parsed",
                }
            )
    # One step of episode 0 failed to parse and was resolved by constrained decoding.
    lines[1]["parsed"] = {"imagination": None, "filtered_observation": None, "action": None, "status": "missing_action"}
    lines[1]["resolution"] = "constrained"
    p, r = tmp / "preds.json", tmp / "steps.jsonl"
    p.write_text(json.dumps(preds))
    r.write_text("".join(json.dumps(x) + "\n" for x in lines))
    return p, r


def detour_episodes(episodes, graphs):
    """Three different paths with at least 4 viewpoints whose step 1 has a neighbour off the path
    (so step 1 can leave and come back)."""
    out, seen = [], set()
    for e in episodes:
        off = [v for v in graphs[e.scan].adjacent(e.path[1]) if v not in e.path]
        if len(e.path) >= 4 and off and e.path_id not in seen:
            out.append(e)
            seen.add(e.path_id)
        if len(out) == 3:
            return out
    raise AssertionError("the world has fewer than three episodes that can take a detour at step 1")


@pytest.fixture(scope="module")
def episodes(data_dir):
    from navcot_cli.datasets import load_episodes
    from navcot_cli.env import NavGraphs

    return detour_episodes(load_episodes(data_dir, "r2r", "val_unseen"), NavGraphs.from_data_dir(data_dir))


@pytest.fixture()
def rollout(tmp_path, episodes, graphs):
    return write_rollout(tmp_path, episodes, graphs)


def run(pred, reas, out, data_dir, **kw):
    from navcot_cli.evaluation.report import ReportConfig, build_report

    return build_report(pred, reas, out, data_dir, ReportConfig(**kw))


def test_report_structure_and_metrics(rollout, tmp_path, data_dir, episodes, graphs):
    out = tmp_path / "rep"
    s = run(*rollout, out, data_dir)
    page = (out / "report.html").read_text()
    ids = [e.instr_id for e in episodes]
    # One section and one table row per episode; every image is an inline PNG.
    assert page.count('<section class="episode"') == 3
    assert len(re.findall(r"<tbody>.*?</tbody>", page, re.S)[0].split("<tr")) - 1 == 3
    pngs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(pngs) == 3 + 4 and all(base64.b64decode(p)[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert 'class="view"' not in page  # a text rollout's options: no view image (report_views)
    assert not re.search(r'(src|href)="(https?:)?//', page), "the page must not reach the network"
    assert "<link" not in page and "@import" not in page and "url(" not in page
    # The standalone PNGs are the embedded bytes.
    for k, iid in enumerate(ids):
        assert (out / "plots" / "episodes" / f"{iid}.png").read_bytes() == base64.b64decode(pngs[4 + k])
    for name in ("by_gt_length", "by_moves", "imagination_by_step", "fo_disagree_by_step"):
        assert (out / "plots" / f"{name}.png").stat().st_size > 1000

    rows = {r["instr_id"]: r for r in json.loads((out / "summary.json").read_text())["episodes_table"]}
    g1 = graphs[episodes[1].scan]
    e0, e1, e2 = (rows[i] for i in ids)
    assert e0["sr"] == 1 and e0["ne"] == 0 and e0["ndtw"] == pytest.approx(1.0)
    # The detour adds twice the edge to the off-path neighbour and still succeeds, with nDTW < 1.
    paths = agent_paths(episodes, graphs)
    detour = 2 * g1.edge_length(episodes[1].path[1], paths[1][2])
    assert e1["tl"] == pytest.approx(g1.path_length(episodes[1].path) + detour)
    assert e1["sr"] == 1 and e1["ndtw"] < 1
    assert e2["sr"] == 0 and e2["ne"] == pytest.approx(
        graphs[episodes[2].scan].distance(paths[2][-1], episodes[2].path[-1])
    )
    assert (e0["left_gt_at"], e1["left_gt_at"], e2["left_gt_at"]) == (None, 1, 1)
    assert e0["moves"] == len(episodes[0].path) - 1 and e0["steps"] == len(episodes[0].path)
    assert (e0["parse_failures"], e1["fo_disagreements"]) == (1, 1)
    assert s["metrics"]["sr"] == pytest.approx(200 / 3)
    # The one disagreement (episode 1, step 2, standing off the path at X): the action went back to
    # path[1]; the filtered observation named the first other non-stop option. The expert's move
    # from X is the next viewpoint on the shortest path from X to the goal.
    x = paths[1][2]
    expert = g1.shortest_path(x, episodes[1].path[-1])[1]
    fo_vp = next(v for v in g1.adjacent(x) if v != episodes[1].path[1])
    assert s["fo_action_disagreements"] == 1
    assert (s["fo_disagree_action_right"], s["fo_disagree_fo_right"]) == (
        int(expert == episodes[1].path[1]),
        int(expert == fo_vp),
    )


def test_step_chain_verdicts(rollout, tmp_path, data_dir, episodes, graphs):
    from navcot_cli.evaluation.report import ReportConfig, build_report

    out = tmp_path / "rep"
    build_report(*rollout, out, data_dir, ReportConfig(episodes=(episodes[1].instr_id,)))
    page = (out / "report.html").read_text()
    verdicts = re.findall(r'<span class="verdict">([^<]+)</span>', page)
    n = len(episodes[1].path)
    assert verdicts == ["on path", "LEAVES path", "back on path"] + ["on path"] * (n - 2) + ["stops at goal"]
    assert page.count('<span class="warn">≠ action</span>') == 1
    assert page.count('class="tag chosen"') == n + 2  # one action per step

    # Episode 2 leaves the path at step 1 and stops off it (unless that happens to be within 3 m).
    build_report(*rollout, out, data_dir, ReportConfig(episodes=(episodes[2].instr_id,), overwrite=True))  # its own
    page = (out / "report.html").read_text()
    g2, e2 = graphs[episodes[2].scan], episodes[2]
    end = agent_paths(episodes, graphs)[2][-1]
    last = "stops near goal" if g2.distance(end, e2.path[-1]) < 3 else "stops off path"
    assert re.findall(r'<span class="verdict">([^<]+)</span>', page) == ["on path", "LEAVES path", last]


def test_model_output_is_escaped(rollout, tmp_path, data_dir):
    out = tmp_path / "rep"
    run(*rollout, out, data_dir)
    page = (out / "report.html").read_text()
    assert EVIL not in page and "<img src=x" not in page
    # the imagination, the raw output, and the summary of the most frequent imaginations
    assert page.count("&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;") == 3
    assert page.count("<script>") == 1  # only the sorting script


def test_sampling_is_deterministic(rollout, tmp_path, data_dir, episodes):
    from navcot_cli.evaluation.report import ReportConfig, select_episodes

    a, b = tmp_path / "a", tmp_path / "b"
    run(*rollout, a, data_dir, sample=2, seed=5)
    run(*rollout, b, data_dir, sample=2, seed=5)
    assert (a / "report.html").read_bytes() == (b / "report.html").read_bytes()
    assert (a / "summary.json").read_bytes() == (b / "summary.json").read_bytes()
    assert len(list((a / "plots" / "episodes").glob("*.png"))) == 2
    # The sample depends on the seed, not on the order of the predictions file.
    ids = [f"{i}_{j}" for i in range(100) for j in range(3)]
    pick = select_episodes(ids, ReportConfig(sample=10, seed=1), Path("p"))
    assert set(pick) == set(select_episodes(ids[::-1], ReportConfig(sample=10, seed=1), Path("p")))
    assert set(pick) != set(select_episodes(ids, ReportConfig(sample=10, seed=2), Path("p")))
    assert pick == [i for i in ids if i in set(pick)]  # shown in file order


def test_landmarks_file_drives_imagination_match(rollout, tmp_path, data_dir, episodes, graphs):
    from navcot_cli.evaluation.report_analysis import imagination_matches

    assert imagination_matches("the open door", ["open door", "stairs"])
    assert imagination_matches("door", ["the wooden door"]) and not imagination_matches("doorway", ["door"])
    assert not imagination_matches("", ["door"])
    lm = tmp_path / "lm.jsonl"
    lm.write_text(
        "".join(
            json.dumps({"instr_id": e.instr_id, "instruction": e.instruction, "landmarks": ["nothing like it"]}) + "\n"
            for e in episodes
        )
    )
    s = run(*rollout, tmp_path / "rep", data_dir, landmarks=lm)
    assert s["imagination_match_rate"] == 0.0 and "landmark" in s["imagination_match_source"]
    s2 = run(*rollout, tmp_path / "rep2", data_dir)  # imagination = a word of the instruction
    moves = sum(len(p) - 1 for p in agent_paths(episodes, graphs))
    counted = moves - 1  # the step that failed to parse has no imagination; stops are not counted
    assert s2["imagination_match_rate"] == pytest.approx((counted - 1) / counted)  # all but the HTML one


# --- the command line and bad input -------------------------------------------------------------


def test_cli_json(navcot, rollout, tmp_path, data_dir, episodes):
    code, out, err = navcot(
        "report",
        rollout[0],
        "--reasoning",
        rollout[1],
        "--out",
        tmp_path / "r",
        "--data-dir",
        data_dir,
        "--episodes",
        f"{episodes[0].instr_id},{episodes[2].instr_id}",
        "--json",
    )
    assert code == 0, err
    res = json.loads(out)
    assert res["episodes"] == 2 and res["metrics"]["sr"] == 50.0 and Path(res["report"]).exists()


def test_report_scores_as_navcot_score_does(navcot, rollout, tmp_path, data_dir):
    # Turns in place in mid-path (the simulator logs them as repeated viewpoints) are DTW rows for
    # `navcot score`; the report's numbers are the scorer's, not those of the collapsed path.
    pred, reas = rollout
    preds = json.loads(pred.read_text())
    for p in preds:
        t = p["trajectory"]
        p["trajectory"] = t[:4] + [[t[3][0], 1.5, 0.0], [t[3][0], 2.5, 0.0]] + t[4:]  # episodes 1, 2: off the path
    pred.write_text(json.dumps(preds))
    code, out, err = navcot(
        "report", pred, "--reasoning", reas, "--out", tmp_path / "r", "--data-dir", data_dir, "--json"
    )
    assert code == 0, err
    reported = json.loads(out)["metrics"]
    scores = {}
    for extra in ((), ("--collapse-turns",)):
        code, out, err = navcot(
            "score", pred, "--split", "val_unseen", "--data-dir", data_dir, "--partial", "--json", *extra
        )
        assert code == 0, err
        scores[extra] = json.loads(out)
    for k in ("tl", "ne", "osr", "sr", "spl", "cls", "ndtw", "sdtw"):
        assert reported[k] == pytest.approx(scores[()][k]), k
    assert scores[()]["ndtw"] != pytest.approx(scores[("--collapse-turns",)]["ndtw"])  # the turns count


def _bad(tmp, rollout, what):
    pred, reas = rollout
    preds = json.loads(pred.read_text())
    lines = [json.loads(x) for x in reas.read_text().splitlines()]
    if what == "unknown_vp":
        preds[1]["trajectory"][2][0] = "nope"
    elif what == "unknown_id":
        preds[2]["instr_id"] = "999999_9"
    elif what == "dup_step":
        lines.append(lines[3])
    elif what == "reasoning_vp":
        lines[2]["viewpoint"] = "nowhere"
    elif what == "missing_field":
        del lines[4]["options"]
    elif what == "bad_json":
        reas.write_text(reas.read_text() + "{not json\n")
        return pred, reas
    pred.write_text(json.dumps(preds))
    reas.write_text("".join(json.dumps(x) + "\n" for x in lines))
    return pred, reas


@pytest.mark.parametrize(
    "what,needles",
    [
        ("unknown_vp", ["preds.json:2: field 'trajectory'", "'nope'"]),
        ("unknown_id", ["preds.json:3: field 'instr_id'", "999999_9"]),
        ("dup_step", ["steps.jsonl:", "field 'step'", "repeats line 4"]),
        ("missing_field", ["steps.jsonl:5: field 'options' is missing"]),
        ("reasoning_vp", ["steps.jsonl:3: field 'viewpoint'", "'nowhere'", "is not in scan"]),
        ("bad_json", ["steps.jsonl:", "not valid JSON"]),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(navcot, rollout, tmp_path, data_dir, what, needles):
    pred, reas = _bad(tmp_path, rollout, what)
    out = tmp_path / "r"
    code, _, err = navcot("report", pred, "--reasoning", reas, "--out", out, "--data-dir", data_dir, "-q")
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], lines[0]
    assert not out.exists()


def test_bad_selection_options(navcot, rollout, tmp_path, data_dir):
    base = ("report", rollout[0], "--reasoning", rollout[1], "--out", tmp_path / "r", "--data-dir", data_dir)
    code, _, err = navcot(*base, "--episodes", "nope_0")
    assert code == 1 and err.startswith("Error: --episodes: 'nope_0' is not in")
    code, _, err = navcot(*base, "--episodes", ",")
    assert code == 1 and "no episodes selected" in err
    code, _, err = navcot(*base, "--sample", "0")
    assert code == 2 and "'--sample'" in err and len(err.splitlines()) == 1  # a range checked at parse time
    code, _, err = navcot(*base, "--sample", "1", "--episodes", "x")
    assert code == 1 and "not both" in err
    (tmp_path / "afile").write_text("x")
    code, _, err = navcot(*base[:-4], "--out", tmp_path / "afile", "--data-dir", base[-1])
    assert code == 1 and err.startswith("Error: --out") and "is a file" in err
    code, _, err = navcot(*base, "--split", "val_seen")
    assert code == 1 and "is not an episode of r2r val_seen" in err


def test_help_says_what_it_reads_and_writes(navcot):
    code, out, _ = navcot("report", "--help")
    assert code == 0
    for word in ("Reads", "Writes", "report.html", "Example", "--sample", "--landmarks"):
        assert word in out


def test_report_reads_a_real_rollout(tmp_path, data_dir):
    """End to end with `navcot rollout`'s own files (a scripted model): the report's metrics are the
    rollout's scores, its parse failures are the ones the rollout counted (contradictions included,
    forced stops excluded)."""
    from navcot_cli.models.backends.fake import FakeBackend
    from navcot_cli.navigation.loop import run_rollout
    from navcot_cli.navigation.rollout import RolloutConfig

    answers = iter(range(10**6))

    def respond(prompt):
        return (
            "Imagination: stairs. Filtered observation: C matches the imagination. Action: B."
            if next(answers) % 5
            else "no idea <b>bold</b>"
        )

    pred, reas = tmp_path / "preds.json", tmp_path / "steps.jsonl"
    res = run_rollout(
        data_dir,
        pred,
        RolloutConfig(limit=4, quiet=True, max_moves=6),
        FakeBackend(respond=respond, pick=lambda p, ls: ls[-1]),
        reasoning=reas,
    )
    s = run(pred, reas, tmp_path / "rep", data_dir)
    for k in ("tl", "ne", "sr", "spl", "ndtw", "cls"):
        assert s["metrics"][k] == pytest.approx(res.scores[k]), k
    steps = [json.loads(x) for x in reas.read_text().splitlines()]
    # The scripted answer names C and acts B: a contradiction, which the rollout counts as a failure;
    # the report must print the rollout's own count, not a count of its own.
    assert any(k.startswith("contradiction") for k in res.failures) and any(
        k.startswith("missing") for k in res.failures
    )
    assert s["parse_failures"] == sum(res.failures.values()) and s["failures"] == res.failures
    assert s["steps"] == len(steps)
    assert s["resolutions"] == res.resolutions
    page = (tmp_path / "rep" / "report.html").read_text()
    assert "no idea &lt;b&gt;bold&lt;/b&gt;" in page and "<b>bold</b>" not in page


# --- the maps and charts read true on every dataset ---------------------------------------------


def _two_floor_case(data_dir, graphs):
    """A real R2R scan with floors 3+ m apart: the goal of a val_unseen path, and the viewpoint on
    another floor that lies closest to it seen from above (a failed stop that a flat map puts on the goal)."""
    import numpy as np

    from navcot_cli.datasets import load_episodes
    from navcot_cli.evaluation.report_plots import ScanPlotter

    for ep in load_episodes(data_dir, "r2r", "val_unseen"):
        g = graphs[ep.scan]
        plotter = ScanPlotter(g, dpi=60)
        goal = g.ix(ep.path[-1])
        others = np.flatnonzero(plotter.floor != plotter.floor[goal])
        if len(others):
            xy = g.positions[:, :2]
            below = others[np.argmin(np.linalg.norm(xy[others] - xy[goal], axis=1))]
            if np.linalg.norm(xy[below] - xy[goal]) < 1.0:
                return ep, g, plotter, g.ids[below]
        plotter.close()
    pytest.skip("no such episode")


def test_multi_floor_scans_are_drawn_floor_by_floor(real_data_dir, real_graphs):
    """Real R2R: the synthetic world is flat."""
    import numpy as np

    from navcot_cli.evaluation.report_plots import floor_levels

    ep, g, plotter, under = _two_floor_case(real_data_dir, real_graphs)
    goal = ep.path[-1]
    # Straight above/below the goal (< 1 m apart on a flat map) but more than 3 m away: a failure.
    assert g.distance(under, goal) >= 3.0 and abs(g.position(under)[2] - g.position(goal)[2]) > 2.0
    # Its own panel: the agent that stops there is drawn on another floor than the goal ...
    agent = g.shortest_path(ep.path[0], under)
    floors = plotter.panels(list(ep.path), agent)
    assert len(floors) >= 2 and plotter.floor[g.ix(under)] != plotter.floor[g.ix(goal)]
    # ... and outside the viewpoints where stopping succeeds (the scorer's 3 m, along the graph).
    ok = set(plotter.success_viewpoints(goal).tolist())
    assert g.ix(goal) in ok and g.ix(under) not in ok
    assert all(g.distance(g.ids[i], goal) < 3.0 for i in ok)
    import io

    from PIL import Image

    one = Image.open(io.BytesIO(plotter.render(list(ep.path), list(ep.path))))
    two = Image.open(io.BytesIO(plotter.render(list(ep.path), agent)))
    panels = len(plotter.panels(list(ep.path), list(ep.path)))
    assert two.size[0] == one.size[0] * len(floors) // panels  # one panel per floor touched, side by side
    # Floors: every single-floor scan stays one floor, stairs go to the nearest floor.
    z = np.concatenate([np.full(30, 0.0), np.full(20, 3.1), [1.0, 1.6, 2.2]])
    levels, floor = floor_levels(z + np.random.default_rng(0).normal(0, 0.05, len(z)))
    assert len(levels) == 2 and levels[1] - levels[0] == pytest.approx(3.1, abs=0.2)
    assert list(floor[-3:]) == [0, 1, 1]
    assert len(floor_levels(np.random.default_rng(1).normal(0, 0.3, 80))[0]) == 1
    plotter.close()


def test_step_numbers_never_hide_the_goal(graphs, monkeypatch):
    """An agent that circles the goal and stops on it: every label lands near the star, none on it."""
    from navcot_cli.evaluation import report_plots

    monkeypatch.setattr(report_plots, "_png_quantized", lambda im: im)  # keep the raster to compare pixels
    g = max((graphs[s] for s in sorted(graphs.scans())), key=lambda sg: len(sg.ids))
    plotter = report_plots.ScanPlotter(g, dpi=60)
    goal = max(g.ids, key=lambda v: len(g.adjacent(v)))
    around = []
    for nb in g.adjacent(goal):
        around += [nb, goal]
    gt = [g.adjacent(goal)[0], goal]
    f = int(plotter.floor[g.ix(goal)])
    with_labels = plotter.render(gt, around)
    fl = plotter._figure(f)
    box = plotter._marker_box(fl, g.ix(goal), fl.fig.canvas.get_width_height()[1], 12)
    monkeypatch.setattr(report_plots.ScanPlotter, "_step_numbers", lambda *a, **k: None)
    without = plotter.render(gt, around)
    top = 0 if len(plotter.levels) == 1 else plotter.font.size + 8
    x0 = plotter.panels(gt, around).index(f) * fl.fig.canvas.get_width_height()[0]
    shift = (box[0] + x0, box[1] + top, box[2] + x0, box[3] + top)
    assert with_labels.crop(shift).tobytes() == without.crop(shift).tobytes()
    assert with_labels.tobytes() != without.tobytes()  # the labels were drawn, just not on the star
    plotter.close()


def test_chart_bins_follow_the_dataset():
    from navcot_cli.evaluation.report_analysis import length_bins, moves_bins

    def rows(lengths, moves=None):
        return [
            {"gt_length": x, "moves": m, "sr": 1.0, "ndtw": 1.0} for x, m in zip(lengths, moves or [5] * len(lengths))
        ]

    r2r = [6 + 0.01 * k for k in range(900)]  # 6-15 m
    r4r = [15 + 0.04 * k for k in range(900)]  # 15-51 m: one "20+ m" bin with fixed R2R edges
    for lengths in (r2r, r4r):
        bins = length_bins(rows(lengths))
        assert 4 <= len(bins) <= 7 and sum(b["n"] for b in bins) == len(lengths)
        assert max(b["n"] for b in bins) < 0.35 * len(lengths), bins  # no bin swallows the dataset
    assert length_bins(rows(r4r))[-1]["label"].startswith("≥") and "m" in length_bins(rows(r4r))[-1]["label"]
    # Moves: one bar per count where few, ranges for R4R's up to 30 moves.
    assert [b["label"] for b in moves_bins(rows(r2r[:4], [3, 4, 4, 6]))] == ["3", "4", "6"]
    many = moves_bins(rows(r4r, [k % 31 for k in range(900)]))
    assert 4 <= len(many) <= 7 and sum(b["n"] for b in many) == 900
