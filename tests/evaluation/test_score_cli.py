"""`navcot score` and `navcot data ...` driven from the command line."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass

import pytest

KEYS = ["tl", "ne", "osr", "sr", "spl", "cls", "ndtw", "sdtw", "episodes"]


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str


def navcot_shell(*args):
    """The real console entry point in a fresh interpreter (slow: used sparingly)."""
    return subprocess.run(
        [sys.executable, "-c", "from navcot_cli.cli import main; main()", *map(str, args)],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", "NAVCOT_DATA": "/nonexistent"},
    )


@pytest.fixture()
def navcot(navcot, monkeypatch):
    """The shared in-process `navcot` runner, with no data folder unless a test names one."""
    monkeypatch.setenv("NAVCOT_DATA", "/nonexistent")
    return lambda *args: Result(*navcot(*args))


def one_line_error(r, *needles):
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def oracle_file(data_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("oracle") / "oracle.json"
    r = navcot_shell("data", "oracle", "--split", "val_unseen", "--out", out, "--data-dir", data_dir)
    assert r.returncode == 0, r.stderr
    return out


def test_oracle_scores_perfectly(data_dir, oracle_file, tmp_path, navcot):
    per = tmp_path / "per.jsonl"
    r = navcot("score", oracle_file, "--split", "val_unseen", "--data-dir", data_dir, "--json", "--per-episode", per)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert list(out) == KEYS
    assert (out["sr"], out["spl"], out["ne"], out["osr"], out["episodes"]) == (100.0, 100.0, 0.0, 100.0, 2349)
    rows = [json.loads(line) for line in per.read_text().splitlines()]
    assert len(rows) == 2349 and list(rows[0]) == ["instr_id"] + KEYS[:-1]
    assert sum(r["ndtw"] for r in rows) / len(rows) == pytest.approx(out["ndtw"])


def test_simulator_log_with_turns_in_place_scores_perfectly(data_dir, navcot):
    log = data_dir / "R2R" / "agents" / "val_unseen_shortest_agent.json"
    traj = json.loads(log.read_text())
    assert any(a[0] == b[0] for t in traj for a, b in zip(t["trajectory"], t["trajectory"][1:]))  # repeats exist
    r = navcot_shell("score", log, "--split", "val_unseen", "--data-dir", data_dir, "--json")
    out = json.loads(r.stdout)
    assert (out["sr"], out["spl"], out["ne"], out["episodes"]) == (100.0, 100.0, 0.0, 2349)


@pytest.fixture(scope="module")
def synthetic_oracle(synthetic_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("oracle") / "oracle.json"
    r = navcot_shell("data", "oracle", "--split", "val_unseen", "--out", out, "--data-dir", synthetic_world)
    assert r.returncode == 0, r.stderr
    return out


def test_table_output_and_other_trajectory_forms(synthetic_world, synthetic_oracle, tmp_path, navcot):
    data_dir, oracle_file = synthetic_world, synthetic_oracle
    preds = json.loads(oracle_file.read_text())
    plain = tmp_path / "plain.jsonl"  # JSON lines, plain viewpoint lists
    plain.write_text(
        "".join(
            json.dumps({"instr_id": p["instr_id"], "trajectory": [s[0] for s in p["trajectory"]]}) + "\n" for p in preds
        )
    )
    steps = tmp_path / "steps.json"  # DUET: per-step viewpoint lists
    steps.write_text(
        json.dumps([{"instr_id": p["instr_id"], "trajectory": [[s[0]] for s in p["trajectory"]]} for p in preds])
    )
    ref = json.loads(navcot("score", oracle_file, "--split", "val_unseen", "--data-dir", data_dir, "--json").stdout)
    for f in (plain, steps):
        r = navcot("score", f, "--split", "val_unseen", "--data-dir", data_dir, "--json")
        assert json.loads(r.stdout) == ref, r.stderr
    r = navcot("score", oracle_file, "--split", "val_unseen", "--data-dir", data_dir)
    assert r.returncode == 0 and "SPL" in r.stdout and "nDTW" in r.stdout and "100.00" in r.stdout


def test_score_from_the_shell_loads_no_model_library_and_no_other_command(synthetic_world, synthetic_oracle):
    """`navcot score` imports what scoring needs: not torch/transformers/scipy, not another command's module."""
    code = (
        "import sys\n"
        "from navcot_cli.cli import COMMAND_MODULES, main\n"
        "try:\n"
        "    main(sys.argv[1:])\n"
        "except SystemExit as e:\n"
        "    assert e.code in (0, None), e.code\n"
        "heavy = {'torch', 'transformers', 'peft', 'scipy'} & {m.split('.')[0] for m in sys.modules}\n"
        "others = {f'navcot_cli.cli.{m}' for m in COMMAND_MODULES.values()} - {'navcot_cli.cli.score'}\n"
        "print(sorted(heavy), sorted(others & set(sys.modules)), file=sys.stderr)\n"
    )
    args = ["score", synthetic_oracle, "--split", "val_unseen", "--data-dir", synthetic_world, "--json"]
    r = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["sr"] == 100.0
    assert r.stderr.strip() == "[] []"


# --- bad input: a tiny two-path split beside the synthetic world's graphs -----------------
@pytest.fixture()
def tiny(synthetic_world, tmp_path):
    data_dir = synthetic_world
    d = tmp_path / "data"
    (d / "R2R").mkdir(parents=True)
    (d / "connectivity").symlink_to(data_dir / "connectivity")
    entries = json.loads((data_dir / "R2R" / "R2R_val_unseen.json").read_text())[:2]
    for e in entries:
        e["instructions"] = e["instructions"][:1]
    (d / "R2R" / "R2R_tiny.json").write_text(json.dumps(entries))
    good = [{"instr_id": f"{e['path_id']}_0", "trajectory": [[v, 0.0, 0.0] for v in e["path"]]} for e in entries]
    return d, entries, good


def _score(navcot, d, preds, tmp_path, *extra, raw=None):
    f = tmp_path / "preds.json"
    f.write_text(raw if raw is not None else json.dumps(preds))
    return navcot("score", f, "--split", "tiny", "--data-dir", d, "--json", *extra), f


def test_tiny_good_predictions_pass(tiny, tmp_path, navcot):
    d, _, good = tiny
    r, _ = _score(navcot, d, good, tmp_path)
    assert r.returncode == 0 and json.loads(r.stdout)["episodes"] == 2


def test_bad_predictions_give_one_line_errors(tiny, tmp_path, navcot):
    d, entries, good = tiny
    start, second = entries[0]["path"][0], entries[0]["path"][1]
    far = entries[0]["path"][-1]
    cases = {
        "missing": (good[:1], ["1 of 2 episodes of r2r tiny have no prediction", "--partial"]),
        "duplicate": (good + good[:1], ["preds.json:3", "duplicate instr_id", "first at line 1"]),
        "unknown id": (
            good + [{"instr_id": "999999_0", "trajectory": [start]}],
            ["preds.json:3", "unknown instr_id '999999_0'"],
        ),
        "unknown vp": (
            [{**good[0], "trajectory": [start, "nope"]}, good[1]],
            ["preds.json:1", "unknown viewpoint 'nope'"],
        ),
        "teleport": (
            [{**good[0], "trajectory": [start, far]}, good[1]],
            ["preds.json:1", "not adjacent", "--allow-teleport"],
        ),
        "empty": ([{**good[0], "trajectory": []}, good[1]], ["preds.json:1", "field 'trajectory' is empty"]),
        "not a list": ([{**good[0], "trajectory": "abc"}, good[1]], ["preds.json:1", "must be a list"]),
        "bad step": ([{**good[0], "trajectory": [[start, "x", 1.0, 2]]}, good[1]], ["field 'trajectory[0]'"]),
        "wrong start": ([{**good[0], "trajectory": [second]}, good[1]], ["episode starts at"]),
        "no field": ([{"instr_id": good[0]["instr_id"]}, good[1]], ["preds.json:1", "field 'trajectory' is missing"]),
        "not object": ([5, good[1]], ["preds.json:1", "expected a JSON object"]),
    }
    for preds, needles in cases.values():
        r, _ = _score(navcot, d, preds, tmp_path)
        one_line_error(r, *needles)
    text = json.dumps(good)
    one_line_error(_score(navcot, d, None, tmp_path, raw=text[: len(text) // 2])[0], "preds.json", "not valid JSON")
    one_line_error(
        _score(navcot, d, None, tmp_path, raw='{"instr_id": 1}\nnot json\n')[0], "preds.json:2", "not valid JSON"
    )


def test_allow_teleport_accepts_jumps(tiny, tmp_path, navcot):
    d, entries, good = tiny
    jump = [{**good[0], "trajectory": [entries[0]["path"][0], entries[0]["path"][-1]]}, good[1]]
    r, _ = _score(navcot, d, jump, tmp_path, "--allow-teleport")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["sr"] == 100.0


def test_missing_files_and_no_partial_output(tiny, tmp_path, navcot):
    d, _, good = tiny
    one_line_error(
        navcot("score", tmp_path / "absent.json", "--split", "tiny", "--data-dir", d), "absent.json", "not found"
    )
    f = tmp_path / "p.json"
    f.write_text(json.dumps(good))
    one_line_error(navcot("score", f, "--split", "tiny", "--data-dir", tmp_path / "nodata"), "nodata", "not found")
    one_line_error(navcot("score", f, "--split", "tiny"), "/nonexistent")  # $NAVCOT_DATA points nowhere
    one_line_error(navcot("score", f, "--split", "nosuch", "--data-dir", d), "R2R_nosuch.json")
    per = tmp_path / "per.jsonl"
    r = navcot("score", f, "--split", "tiny", "--data-dir", d, "--spl-convention", "odd", "--per-episode", per)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1  # a usage error, caught at parse time
    assert "--spl-convention" in r.stderr and "'odd'" in r.stderr
    r = navcot("score", f, "--split", "tiny", "--data-dir", d, "--version", "v3")
    assert r.returncode == 2 and "--version" in r.stderr and "'v3'" in r.stderr
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(good[:1]))
    one_line_error(navcot("score", bad, "--split", "tiny", "--data-dir", d, "--per-episode", per))
    assert not per.exists()


def test_data_check_and_make_r4r(data_dir, tmp_path, navcot):
    r = navcot("data", "check", "--data-dir", data_dir, "--split", "val_unseen", "--json")
    assert r.returncode == 0, r.stderr
    rows = {x["what"]: x for x in json.loads(r.stdout)["rows"]}
    assert rows["connectivity"]["detail"] == "90 scans, 10567 included viewpoints"
    assert rows["r2r val_unseen"]["detail"].startswith("783 paths, 2349 episodes, 11 scans")
    assert rows["captions langnav"]["detail"].startswith("90/90 scans")
    # A split whose scan is missing from connectivity/ fails even when not named.
    d = tmp_path / "d"
    (d / "connectivity").mkdir(parents=True)
    for p in (data_dir / "connectivity").glob("*.json"):
        if not p.name.startswith("2azQ1b91cZZ"):
            (d / "connectivity" / p.name).symlink_to(p)
    (d / "R2R").mkdir()
    (d / "R2R" / "R2R_val_unseen.json").symlink_to(data_dir / "R2R" / "R2R_val_unseen.json")
    one_line_error(navcot("data", "check", "--data-dir", d), "scans missing from connectivity/")
    (d / "R2R" / "R2R_val_unseen.json").unlink()
    assert navcot("data", "check", "--data-dir", d).returncode == 0
    one_line_error(navcot("data", "check", "--data-dir", d, "--split", "val_train"), "r2r val_train", "not found")
    out = tmp_path / "R4R_val_seen.json"
    r = navcot("data", "make-r4r", "--split", "val_seen", "--out", out, "--data-dir", data_dir)
    assert r.returncode == 0 and "115 paths, 1035 instructions" in r.stdout
    assert len(json.loads(out.read_text())) == 115


def test_help_says_what_it_reads_and_writes(navcot):
    for args in (["score"], ["data", "check"], ["data", "make-r4r"], ["data", "oracle"]):
        r = navcot(*args, "--help")
        assert r.returncode == 0 and "Example:" in r.stdout and "Reads" in r.stdout, r.stdout


def test_reverie_success_is_by_goal_viewpoints(data_dir, tmp_path, navcot):
    out = tmp_path / "rev.json"
    assert (
        navcot(
            "data",
            "oracle",
            "--dataset",
            "reverie",
            "--split",
            "val_seen",
            "--version",
            "v1",
            "--out",
            out,
            "--data-dir",
            data_dir,
        ).returncode
        == 0
    )
    r = navcot(
        "score", out, "--dataset", "reverie", "--split", "val_seen", "--version", "v1", "--data-dir", data_dir, "--json"
    )
    full = json.loads(r.stdout)
    assert (full["sr"], full["osr"], full["spl"], full["episodes"]) == (100.0, 100.0, 100.0, 1423)
    # Stop one step early wherever that viewpoint cannot see the object: those episodes fail,
    # even when the stop is within 3 m of the annotated end.
    from navcot_cli.datasets import load_episodes

    eps = {e.instr_id: e for e in load_episodes(data_dir, "reverie", "val_seen", version="v1")}
    preds = json.loads(out.read_text())
    short = 0
    for p in preds:
        t = p["trajectory"]
        if len(t) > 1 and t[-2][0] not in eps[p["instr_id"]].goals:
            p["trajectory"] = t[:-1]
            short += 1
    out.write_text(json.dumps(preds))
    r = navcot(
        "score", out, "--dataset", "reverie", "--split", "val_seen", "--version", "v1", "--data-dir", data_dir, "--json"
    )
    assert short > 0
    assert json.loads(r.stdout)["sr"] == pytest.approx(100.0 * (1423 - short) / 1423)


def test_partial_scores_only_the_predicted_episodes(synthetic_world, tmp_path):
    """A rollout's --limit/--shard subset: the summary is the mean over those episodes' rows."""
    data_dir = synthetic_world
    from navcot_cli.evaluation.scorer import ScoreConfig, score_predictions
    from navcot_cli.navigation.baselines import oracle_predictions

    preds = oracle_predictions(data_dir)
    sub = tmp_path / "sub.json"
    sub.write_text(json.dumps([p.to_json() for p in preds[::7]]))
    with pytest.raises(Exception, match="have no prediction"):
        score_predictions(sub, data_dir, ScoreConfig(split="val_unseen"))
    summary, rows = score_predictions(sub, data_dir, ScoreConfig(split="val_unseen", partial=True))
    assert summary["episodes"] == len(rows) == len(preds[::7])
    for k in ("tl", "ne"):
        assert abs(summary[k] - sum(r[k] for r in rows) / len(rows)) < 1e-9


# --- turn conventions, --partial, --subset ------------------------------------------------
def test_turns_count_unless_collapsed(data_dir, tmp_path, navcot):
    """The oracle with a turn before every move: the turns at viewpoints off the (not quite
    shortest) reference cost DTW, as in HAMT; --collapse-turns gives the collapsed numbers."""
    turns = tmp_path / "turns.json"
    assert (
        navcot("data", "oracle", "--split", "val_unseen", "--turns", "--out", turns, "--data-dir", data_dir).returncode
        == 0
    )
    args = ("--split", "val_unseen", "--data-dir", data_dir, "--json")
    logged = json.loads(navcot("score", turns, *args).stdout)
    collapsed = json.loads(navcot("score", turns, *args, "--collapse-turns").stdout)
    assert logged["ndtw"] < collapsed["ndtw"] < 100.0
    for k in ("tl", "ne", "osr", "sr", "spl", "cls"):
        assert logged[k] == pytest.approx(collapsed[k], abs=1e-9)
    r = navcot("score", turns, "--split", "val_unseen", "--data-dir", data_dir, "--collapse-turns")
    assert "turns collapsed" in r.stdout


def test_partial_says_how_much_of_the_split(data_dir, oracle_file, tmp_path, navcot):
    preds = json.loads(oracle_file.read_text())[:20]  # what `rollout --limit 20` writes
    f = tmp_path / "first20.json"
    f.write_text(json.dumps(preds))
    one_line_error(navcot("score", f, "--split", "val_unseen", "--data-dir", data_dir), "2329 of 2349", "--partial")
    out = json.loads(navcot("score", f, "--split", "val_unseen", "--data-dir", data_dir, "--partial", "--json").stdout)
    assert (out["episodes"], out["of"], out["scored"], out["sr"]) == (20, 2349, "r2r val_unseen", 100.0)
    r = navcot("score", f, "--split", "val_unseen", "--data-dir", data_dir, "--partial")
    assert r.returncode == 0 and "20 of 2349 episodes" in r.stdout


def _reference_walks(episodes):
    return [{"instr_id": e.instr_id, "trajectory": [[v, 0.0, 0.0] for v in e.path]} for e in episodes]


def test_mapgpt72_subset_by_name(data_dir, tmp_path, navcot):
    from navcot_cli.datasets import load_episodes

    spec = json.loads((data_dir / "notes" / "mapgpt_72_scenes_path_ids.json").read_text())
    ids = [i for p in spec["paths"] for i in p["instr_ids"]]
    assert len(ids) == 216 and len({p["scan"] for p in spec["paths"]}) == 72
    eps = {e.instr_id: e for split in ("train", "val_unseen") for e in load_episodes(data_dir, "r2r", split)}
    f = tmp_path / "mapgpt.json"
    f.write_text(json.dumps(_reference_walks([eps[i] for i in ids])))
    out = json.loads(navcot("score", f, "--subset", "mapgpt72", "--data-dir", data_dir, "--json").stdout)
    assert (out["episodes"], out["sr"], out["ndtw"], out["ne"]) == (216, 100.0, 100.0, 0.0)
    # The subset is exactly those 216: one missing is an error, one more is unknown.
    f.write_text(json.dumps(_reference_walks([eps[i] for i in ids[1:]])))
    one_line_error(navcot("score", f, "--subset", "mapgpt72", "--data-dir", data_dir), "1 of 216", "mapgpt72", ids[0])
    out = json.loads(navcot("score", f, "--subset", "mapgpt72", "--data-dir", data_dir, "--partial", "--json").stdout)
    assert (out["episodes"], out["of"]) == (215, 216)
    other = next(i for i in eps if i not in set(ids))
    f.write_text(json.dumps(_reference_walks([eps[i] for i in ids] + [eps[other]])))
    one_line_error(navcot("score", f, "--subset", "mapgpt72", "--data-dir", data_dir), f"unknown instr_id '{other}'")
    # --split narrows it to the 11 val_unseen scenes.
    unseen = [i for p in spec["paths"] if p["r2r_split"] == "val_unseen" for i in p["instr_ids"]]
    f.write_text(json.dumps(_reference_walks([eps[i] for i in unseen])))
    out = json.loads(
        navcot("score", f, "--subset", "mapgpt72", "--split", "val_unseen", "--data-dir", data_dir, "--json").stdout
    )
    assert out["episodes"] == len(unseen) == 33
    one_line_error(
        navcot("score", f, "--subset", "nosuch", "--data-dir", data_dir), "unknown subset 'nosuch'", "mapgpt72"
    )
    one_line_error(navcot("score", f, "--subset", "mapgpt72", "--dataset", "rxr", "--data-dir", data_dir), "r2r subset")
    one_line_error(navcot("score", f, "--data-dir", data_dir), "--split", "--subset")
    # A plain id list file works too (here: the val_unseen part).
    ids_file = tmp_path / "mine.json"
    ids_file.write_text(json.dumps(unseen))
    out = json.loads(
        navcot("score", f, "--subset", ids_file, "--split", "val_unseen", "--data-dir", data_dir, "--json").stdout
    )
    assert out["episodes"] == 33


# --- REVERIE, R4R, RxR end to end ---------------------------------------------------------
def test_reverie_ne_to_the_annotated_end(data_dir, tmp_path, navcot):
    """DUET: success and OSR by goal viewpoints; NE (R2R's definition) to the annotated end, so the
    shortest-path oracle, which stops at the nearest goal, has NE > 0 where that is elsewhere."""
    from navcot_cli.datasets import load_episodes

    args = ("--dataset", "reverie", "--split", "val_seen", "--version", "v1", "--data-dir", data_dir)
    sp, ref = tmp_path / "sp.json", tmp_path / "ref.json"
    assert navcot("data", "oracle", *args, "--out", sp).returncode == 0
    assert navcot("data", "oracle", *args, "--follow-reference", "--out", ref).returncode == 0
    per = tmp_path / "per.jsonl"
    out = json.loads(navcot("score", sp, *args, "--json", "--per-episode", per).stdout)
    rows = [json.loads(x) for x in per.read_text().splitlines()]
    eps = {e.instr_id: e for e in load_episodes(data_dir, "reverie", "val_seen", version="v1")}
    elsewhere = [r for r in rows if r["ne"] > 0]
    preds = {p["instr_id"]: p["trajectory"][-1][0] for p in json.loads(sp.read_text())}
    assert {r["instr_id"] for r in elsewhere} == {i for i, vp in preds.items() if vp != eps[i].path[-1]}
    assert 0 < len(elsewhere) < len(rows) and (out["sr"], out["osr"], out["spl"]) == (100.0, 100.0, 100.0)
    out = json.loads(navcot("score", ref, *args, "--json").stdout)
    assert (out["ne"], out["sr"], out["ndtw"], out["episodes"]) == (0.0, 100.0, 100.0, 1423)
    # v2 is the default and a visible option; the old split spelling says what to use instead.
    assert "--version" in navcot("score", "--help").stdout
    one_line_error(
        navcot("score", ref, "--dataset", "reverie", "--split", "v1/val_seen", "--data-dir", data_dir), "--version v1"
    )


def test_r4r_follow_reference_and_r4r_file(data_dir, tmp_path, navcot):
    r4r = tmp_path / "R4R_val_seen.json"
    assert navcot("data", "make-r4r", "--split", "val_seen", "--out", r4r, "--data-dir", data_dir).returncode == 0
    sp, ref = tmp_path / "sp.json", tmp_path / "ref.json"
    args = ("--dataset", "r4r", "--split", "val_seen", "--r4r", r4r, "--data-dir", data_dir)
    assert navcot("data", "oracle", *args, "--out", sp).returncode == 0
    assert navcot("data", "oracle", *args, "--follow-reference", "--out", ref).returncode == 0
    short = json.loads(navcot("score", sp, *args, "--json").stdout)
    full = json.loads(navcot("score", ref, *args, "--json").stdout)
    assert (full["ndtw"], full["cls"], full["sr"], full["episodes"]) == (100.0, 100.0, 100.0, 1035)
    assert short["sr"] == 100.0 and 60 < short["ndtw"] < 66  # R4R paths are not shortest paths by design
    # Without --r4r the split is generated in memory: the same episodes.
    assert (
        json.loads(
            navcot("score", ref, "--dataset", "r4r", "--split", "val_seen", "--data-dir", data_dir, "--json").stdout
        )
        == full
    )
    # A file under the data folder, R4R/R4R_{split}.json, is read instead of generating.
    d = tmp_path / "data"
    (d / "R4R").mkdir(parents=True)
    (d / "connectivity").symlink_to(data_dir / "connectivity")
    entries = json.loads(r4r.read_text())
    (d / "R4R" / "R4R_val_seen.json").write_text(json.dumps(entries[:10]))
    n = sum(len(e["instructions"]) for e in entries[:10])
    assert (
        navcot(
            "data",
            "oracle",
            "--dataset",
            "r4r",
            "--split",
            "val_seen",
            "--follow-reference",
            "--out",
            tmp_path / "ten.json",
            "--data-dir",
            d,
        ).returncode
        == 0
    )
    assert len(json.loads((tmp_path / "ten.json").read_text())) == n
    one_line_error(
        navcot("score", ref, *args[:4], "--r4r", tmp_path / "absent.json", "--data-dir", data_dir),
        "R4R file not found",
        "absent.json",
    )
    one_line_error(navcot("score", ref, "--split", "val_seen", "--r4r", r4r, "--data-dir", data_dir), "--dataset r4r")


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from navcot_cli.datasets.synthetic import make_synthetic_world

    out = tmp_path_factory.mktemp("synth")
    make_synthetic_world(out, seed=0)
    return out


def test_rxr_end_to_end_on_the_synthetic_world(synth, tmp_path, navcot):
    """`data synthetic` writes RxR guide files; English lines only are episodes; a rollout of them scores."""
    from navcot_cli.datasets import load_episodes
    from navcot_cli.files.reads import read_jsonl
    from navcot_cli.models.backends.fake import FakeBackend
    from navcot_cli.navigation.loop import run_rollout
    from navcot_cli.navigation.rollout import RolloutConfig

    raw = [r for _, r in read_jsonl(synth / "RxR" / "rxr_val_unseen_guide.jsonl.gz")]
    eps = load_episodes(synth, "rxr", "val_unseen")
    assert {r["language"] for r in raw} >= {"en-US", "en-IN"} and {r["language"] for r in raw} & {"hi-IN", "te-IN"}
    assert len(eps) == sum(r["language"] in ("en-US", "en-IN") for r in raw) < len(raw)
    out = tmp_path / "rxr.json"
    res = run_rollout(
        synth,
        out,
        RolloutConfig(dataset="rxr", split="val_unseen", max_moves=3, max_new_tokens=8, batch_size=4, quiet=True),
        FakeBackend(),
    )
    scored = json.loads(
        navcot("score", out, "--dataset", "rxr", "--split", "val_unseen", "--data-dir", synth, "--json").stdout
    )
    assert scored["episodes"] == len(eps) == res.episodes
    assert {k: scored[k] for k in res.scores} == pytest.approx(res.scores)
    ref, sp = tmp_path / "ref.json", tmp_path / "sp.json"
    args = ("--dataset", "rxr", "--split", "val_unseen", "--data-dir", synth)
    assert navcot("data", "oracle", *args, "--follow-reference", "--turns", "--out", ref).returncode == 0
    assert navcot("data", "oracle", *args, "--out", sp).returncode == 0
    full = json.loads(navcot("score", ref, *args, "--json").stdout)
    assert (full["ndtw"], full["sr"], full["spl"], full["cls"]) == (100.0, 100.0, 100.0, 100.0)
    assert json.loads(navcot("score", sp, *args, "--json").stdout)["ndtw"] < 100.0  # RxR walks are not shortest
    # A non-English instruction is not an RxR episode here.
    hindi = next(r for r in raw if not r["language"].startswith("en"))
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            json.loads(ref.read_text()) + [{"instr_id": str(hindi["instruction_id"]), "trajectory": [hindi["path"][0]]}]
        )
    )
    one_line_error(navcot("score", bad, *args), f"unknown instr_id '{hindi['instruction_id']}'")


def test_bad_subset_files(tiny, tmp_path, navcot):
    d, entries, good = tiny
    preds = tmp_path / "p.json"
    preds.write_text(json.dumps(good))
    cases = {
        "dir": (None, ["subset file not found"]),
        "bad.json": ("{not json", ["bad.json:1", "not valid JSON"]),
        "num.json": ("[1.5]", ["num.json:1", "expected an instr_id"]),
        "obj.json": ('{"paths": [{"r2r_split": "tiny", "instr_ids": 7}]}', ["obj.json:1", "instr_ids"]),
        "nosplit.json": ('{"paths": [{"instr_ids": []}]}', ["field 'r2r_split' is missing"]),
        "twice.json": (json.dumps([good[0]["instr_id"]] * 2), ["listed twice"]),
        "other.json": (json.dumps(["1_0"]), ["'1_0'", "is not in r2r tiny"]),
    }
    for name, (text, needles) in cases.items():
        f = tmp_path / name
        if text is None:
            f.mkdir()
        else:
            f.write_text(text)
        one_line_error(navcot("score", preds, "--subset", f, "--split", "tiny", "--data-dir", d), *needles)
    f = tmp_path / "ok.json"
    f.write_text(json.dumps([good[1]["instr_id"]]))
    one = tmp_path / "one.json"
    one.write_text(json.dumps(good[1:]))
    out = json.loads(navcot("score", one, "--subset", f, "--split", "tiny", "--data-dir", d, "--json").stdout)
    assert out["episodes"] == 1
    # the full file holds an episode outside the subset: unknown there
    one_line_error(
        navcot("score", preds, "--subset", f, "--split", "tiny", "--data-dir", d), "unknown instr_id", "r2r ok"
    )
