"""`navcot rollout`: batched episodes, never-random actions, forced stop, resume, shards, backends."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from navcot_cli.datasets import load_episodes
from navcot_cli.datasets.synthetic import make_synthetic_world
from navcot_cli.env import NavGraphs
from navcot_cli.errors import NavcotError
from navcot_cli.models.backends.fake import FakeBackend
from navcot_cli.models.backends.hf_local import TransformersBackend
from navcot_cli.models.backends.openai_compat import OpenAIBackend
from navcot_cli.navigation.launch import merge_rollouts
from navcot_cli.navigation.loop import run_rollout, work_path
from navcot_cli.navigation.rollout import RolloutConfig

SMALL = dict(split="val_unseen", limit=8, max_moves=4, max_new_tokens=12, batch_size=3)


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("world")
    make_synthetic_world(out, seed=0)
    return out


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory, world) -> Path:
    from navcot_cli.models.weights.tiny import make_tiny_llama

    eps = load_episodes(world, "r2r", "train")
    texts = [e.instruction for e in eps] + [
        "Imagination: kitchen. Filtered observation: B matches the imagination. Action: B.",
        "Observation: [A. stop, B. turn left to <a kitchen with a sofa>]. History: None.",
    ] * 20
    return make_tiny_llama(tmp_path_factory.mktemp("models") / "tiny", texts, seed=0)


@pytest.fixture(scope="module")
def backend(tiny_model):
    return TransformersBackend(tiny_model, threads=1)


def _run(world, out: Path, backend, **kw):
    cfg = RolloutConfig(**{**SMALL, **kw})
    return run_rollout(world, out, cfg, backend, reasoning=out.with_suffix(".steps.jsonl"))


def _read(out: Path):
    return json.loads(out.read_text()), out.with_suffix(".steps.jsonl").read_text()


def test_actions_are_offered_options_and_moves_are_edges(world, backend, tmp_path):
    res = _run(world, tmp_path / "p.json", backend)
    preds, steps = _read(tmp_path / "p.json")
    assert [p["instr_id"] for p in preds] == [e.instr_id for e in load_episodes(world, "r2r", "val_unseen")[:8]]
    graphs = NavGraphs.from_data_dir(world)
    eps = {e.instr_id: e for e in load_episodes(world, "r2r", "val_unseen")}
    for line in steps.splitlines():
        s = json.loads(line)
        letters = [o["letter"] for o in s["options"]]
        assert letters[0] == "A" and s["options"][0]["viewpoint"] is None
        assert s["action"] in letters
        assert s["action_viewpoint"] == s["options"][letters.index(s["action"])]["viewpoint"]
        assert s["resolution"] in ("parsed", "constrained", "scored", "forced_stop")
    for p in preds:
        g = graphs[eps[p["instr_id"]].scan]
        vps = [t[0] for t in p["trajectory"]]
        assert vps[0] == eps[p["instr_id"]].path[0]
        assert all(b in g.adjacent(a) for a, b in zip(vps, vps[1:]))
    # the random tiny model never writes a CoT: every failure is counted and resolved by scoring
    assert res.decisions == sum(res.resolutions.get(k, 0) for k in ("parsed", "constrained", "scored"))
    assert sum(res.failures.values()) == res.parse_status.get("missing_action", 0) + res.parse_status.get("empty", 0)
    assert res.scores is not None and res.scores["episodes"] == 8


def test_forced_stop_at_the_step_limit(world, tmp_path):
    # always take the first candidate: never stops on its own
    be = FakeBackend(respond=lambda p: "Imagination: door. Filtered observation: B matches the imagination. Action: B.")
    res = _run(world, tmp_path / "p.json", be, max_moves=3)
    preds, steps = _read(tmp_path / "p.json")
    assert all(len(p["trajectory"]) == 4 for p in preds)  # start + 3 moves
    recs = [json.loads(x) for x in steps.splitlines()]
    last = [r for r in recs if r["step"] == 3]
    assert len(last) == 8 and all(r["resolution"] == "forced_stop" and r["action"] == "A" for r in last)
    assert all(r["prompt"] is None for r in last)  # no model call at the limit
    assert res.resolutions == {"parsed": 24, "forced_stop": 8}
    # the R2R default limit is 15 moves
    assert RolloutConfig().resolved().max_moves == 15 and RolloutConfig(dataset="r4r").resolved().max_moves == 30
    assert RolloutConfig(dataset="rxr").resolved().max_moves == 20


def test_parse_failures_resolved_by_scoring_never_random(world, tmp_path):
    prefixes = []

    def pick(prefix, letters):
        prefixes.append(prefix)
        return letters[-1]

    be = FakeBackend(respond=lambda p: "I am not sure where to go", pick=pick)
    res = _run(world, tmp_path / "p.json", be, max_moves=2)
    recs = [json.loads(x) for x in (tmp_path / "p.steps.jsonl").read_text().splitlines()]
    asked = [r for r in recs if r["resolution"] != "forced_stop"]
    assert asked and all(r["resolution"] == "scored" for r in asked)
    assert all(r["action"] == r["options"][-1]["letter"] for r in asked)  # the scorer's pick, not chance
    assert all(r["parsed"]["status"] == "missing_action" for r in asked)
    assert res.failures == {"missing_action -> scored": len(asked)}
    assert all(p.endswith("I am not sure where to go Action:") for p in prefixes)


def test_batching_fills_freed_slots(world, tmp_path):
    # stop at once on odd episodes, walk 2 steps on even ones: slots must be refilled
    calls = []

    class Counting(FakeBackend):
        def generate(self, prompts, max_new_tokens, stop=None, letters=None):
            calls.append(len(prompts))
            return super().generate(prompts, max_new_tokens, stop, letters)

    be = Counting(
        respond=lambda p: (
            "Imagination: x. Filtered observation: A matches the imagination. Action: A."
            if "History: None" not in p
            else "Imagination: x. Filtered observation: B matches the imagination. Action: B."
        )
    )
    _run(world, tmp_path / "p.json", be, batch_size=4, max_moves=10)
    assert max(calls) == 4 and sum(calls) == 16  # 8 episodes x (1 move + 1 stop), always 4 in flight
    assert calls[:4] == [4, 4, 4, 4]


def test_deterministic_greedy(world, backend, tmp_path):
    _run(world, tmp_path / "a.json", backend)
    _run(world, tmp_path / "b.json", backend)
    assert _read(tmp_path / "a.json") == _read(tmp_path / "b.json")


class _Kill(Exception):
    pass


def test_kill_halfway_then_rerun_equals_unbroken(world, backend, tmp_path):
    class Counting:
        name, settings = backend.name, backend.settings
        calls = 0

        def generate(self, *a, **kw):
            Counting.calls += 1
            return backend.generate(*a, **kw)

        def pick_letter(self, *a):
            return backend.pick_letter(*a)

    _run(world, tmp_path / "full.json", Counting())
    assert Counting.calls >= 2

    class Dying:
        name, settings = backend.name, backend.settings

        def __init__(self, after):
            self.left = after

        def generate(self, *a, **kw):
            self.left -= 1
            if self.left < 0:
                raise _Kill
            return backend.generate(*a, **kw)

        def pick_letter(self, *a):
            return backend.pick_letter(*a)

    out = tmp_path / "broken.json"
    with pytest.raises(_Kill):
        _run(world, out, Dying(after=Counting.calls // 2))
    done = work_path(out).read_text().splitlines()
    assert 0 < len(done) < 8  # killed halfway, some episodes saved
    with open(work_path(out), "a") as f:  # and a torn line, as a kill during a write leaves
        f.write('{"instr_id": "torn')
    assert not out.exists()  # predictions only appear complete
    res = _run(world, out, backend)
    assert res.ran == 8 - len(done)
    assert _read(out) == _read(tmp_path / "full.json")
    # a third run has nothing to do and changes nothing
    assert _run(world, out, backend).ran == 0
    assert _read(out) == _read(tmp_path / "full.json")


def test_shards_merge_to_the_unsharded_run(world, backend, tmp_path, navcot):
    _run(world, tmp_path / "full.json", backend)
    parts = []
    for i in range(3):
        p = tmp_path / f"s{i}.json"
        _run(world, p, backend, shard=(i, 3))
        parts.append(p)
    merged = tmp_path / "merged.json"
    stats = merge_rollouts(parts, merged, merged.with_suffix(".steps.jsonl"))
    assert stats["episodes"] == 8
    assert _read(merged) == _read(tmp_path / "full.json")
    with pytest.raises(NavcotError, match="twice"):
        merge_rollouts(parts + parts[:1], tmp_path / "dup.json")
    assert "missing_shards" not in stats
    assert merge_rollouts(parts[:2], tmp_path / "two.json")["missing_shards"] == ["2/3"]
    assert merge_rollouts(parts[1:2], tmp_path / "one.json")["missing_shards"] == ["0/3", "2/3"]
    r = navcot("merge-rollouts", parts[0], parts[1], "--out", tmp_path / "cli.json")
    assert r.code == 0 and r.err.strip().splitlines()[0] == (
        "Warning: merged 2 parts, but shard 2/3 of this rollout is not among them: their episodes have no prediction"
    ), r.err


def test_other_settings_do_not_silently_resume(world, tmp_path):
    be = FakeBackend(respond=lambda p: "Action: A.")
    _run(world, tmp_path / "p.json", be)
    with pytest.raises(NavcotError, match="fingerprint"):
        _run(world, tmp_path / "p.json", be, mode="dap")


def test_letter_constraint_after_action(backend):
    # a random model continues "Action:" with arbitrary tokens; the processor allows only offered letters
    prompts = ["Imagination: kitchen. Filtered observation: B matches the imagination. Action:"] * 2 + ["Action:"]
    letters = [["A", "B"], ["A", "C", "D"], ["A"]]
    gens = backend.generate(prompts, 3, letters=letters)
    for g, ls in zip(gens, letters):
        m = re.match(r"\s*([A-Z])", g.text)
        assert m and m.group(1) in ls, g.text
    # scoring picks among the offered letters only
    picks = backend.pick_letter(prompts, letters)
    assert all(p in ls for p, ls in zip(picks, letters))
    free = backend.generate(prompts, 3)  # no letters: no constraint
    assert any(not re.match(r"\s*[A-D](?![A-Za-z])", g.text) for g in free)  # the constraint did something


def test_early_stop_per_sequence(backend):
    """A sequence that has written `Action: X` stops; the generation budget is not spent."""
    gens = backend.generate(["Action:", "Imagination:"], 30, letters=[["A", "B"], ["A", "B"]])
    assert re.fullmatch(r"\s*[AB]\.?", gens[0].text), gens[0].text


# --------------------------------------------------------------------------- OpenAI-compatible server
class _Server:
    """A stdlib completions server on 127.0.0.1: answers a CoT, or top logprobs for 1-token requests."""

    def __init__(self, text: str):
        self.inflight = self.max_inflight = self.requests = 0
        self.lock = threading.Lock()
        outer = self

        class H(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_GET(self):  # /v1/models; "openai": a server that cannot constrain the letter
                data = json.dumps({"data": [{"id": "default", "owned_by": "openai"}]}).encode()
                self.send_response(200)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                with outer.lock:
                    outer.inflight += 1
                    outer.requests += 1
                    outer.max_inflight = max(outer.max_inflight, outer.inflight)
                time.sleep(0.05)
                if body.get("max_tokens") == 1:
                    choice = {
                        "text": " Z",
                        "logprobs": {"top_logprobs": [{" Z": -0.1, " C": -1.0, " B": -2.0, "stop": -3.0}]},
                    }
                else:
                    choice = {"text": text}
                data = json.dumps({"choices": [choice]}).encode()
                with outer.lock:
                    outer.inflight -= 1
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


def test_openai_backend_concurrent_and_scored(world, tmp_path):
    srv = _Server("Imagination: a door. Filtered observation: B matches the imagination. Action: B. Input: more")
    try:
        be = OpenAIBackend(srv.url, concurrency=4)
        res = _run(world, tmp_path / "p.json", be, batch_size=8, max_moves=2)
        assert srv.max_inflight > 1  # requests went out in parallel
        assert res.resolutions == {"parsed": 16, "forced_stop": 8}
        steps = [json.loads(x) for x in (tmp_path / "p.steps.jsonl").read_text().splitlines()]
        assert steps[0]["raw_output"].endswith("Action: B.")  # cut at the end of the CoT
        # unparsable text: the letter comes from the top logprobs, the best *offered* one (Z is not)
        srv.close()
        srv = _Server("no idea")
        picks = OpenAIBackend(srv.url, concurrency=2).pick_letter(["x Action:"] * 2, [["A", "B", "C"], ["A", "B"]])
        assert picks == ["C", "B"]
    finally:
        srv.close()


def test_openai_backend_unreachable_is_a_clear_error():
    with pytest.raises(NavcotError, match="cannot reach"):
        OpenAIBackend("http://127.0.0.1:9/v1", timeout=2, deadline=1).generate(["x"], 4, letters=[["A"]])


# --------------------------------------------------------------------------- the command line
def test_cli_rollout_and_bad_input(world, tiny_model, tmp_path):
    navcot = Path(sys.executable).parent / "navcot"
    out = tmp_path / "cli.json"
    cmd = [
        str(navcot),
        "rollout",
        "--split",
        "val_unseen",
        "--data-dir",
        str(world),
        "--model",
        str(tiny_model),
        "--out",
        str(out),
        "--limit",
        "4",
        "--max-moves",
        "2",
        "--max-new-tokens",
        "8",
        "--threads",
        "1",
        "--quiet",
    ]
    r = subprocess.run(cmd + ["--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["episodes"] == 4 and set(d["scores"]) >= {"sr", "spl", "ndtw"}
    assert len(json.loads(out.read_text())) == 4
    bad = subprocess.run(cmd[:-1] + ["--shard", "3/2"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and bad.stderr.startswith("Error: --shard") and "Traceback" not in bad.stderr
    # neither the prefix cache nor the draft tokens change what the agent does
    plain = tmp_path / "plain.json"
    subprocess.run(
        [str(plain) if c == str(out) else c for c in cmd] + ["--lookahead", "0", "--prefix-cache-mb", "0"],
        check=True,
        capture_output=True,
        timeout=300,
    )
    assert json.loads(plain.read_text()) == json.loads(out.read_text())
    bad = subprocess.run(cmd + ["--lookahead", "-1"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "'--lookahead'" in bad.stderr and "Traceback" not in bad.stderr  # parse time


def test_sigkill_halfway_then_rerun_equals_unbroken(world, tiny_model, tmp_path):
    """A real kill of the `navcot rollout` process (SIGKILL, no clean-up), then the same command again."""
    import os
    import signal

    navcot = Path(sys.executable).parent / "navcot"

    def cmd(out):
        return [
            str(navcot),
            "rollout",
            "--split",
            "val_unseen",
            "--data-dir",
            str(world),
            "--model",
            str(tiny_model),
            "--out",
            str(out),
            "--reasoning",
            str(out.with_suffix(".steps.jsonl")),
            "--limit",
            "30",
            "--max-moves",
            "4",
            "--max-new-tokens",
            "12",
            "--batch-size",
            "1",
            "--threads",
            "1",
            "--quiet",
        ]

    subprocess.run(cmd(tmp_path / "full.json"), check=True, capture_output=True, timeout=300)
    out = tmp_path / "killed.json"
    proc = subprocess.Popen(cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline:
        w = work_path(out)
        if w.exists() and w.read_text().count("\n") >= 3:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_done = work_path(out).read_text().count("\n")
    # 30 episodes (the whole split), killed after 3: on an idle machine the tiny model finishes 8 in the
    # moment between the poll and the kill, so a shorter run could end before it is killed.
    assert 3 <= n_done < 30 and not out.exists()
    subprocess.run(cmd(out), check=True, capture_output=True, timeout=300)
    assert _read(out) == _read(tmp_path / "full.json")


def _last_option_caption(prompt: str) -> tuple[str, str]:
    """(letter, caption) of the query's last option."""
    query = prompt.rsplit("Input: Instruction:", 1)[1]
    opts = re.findall(r"([A-Z])\. [a-z ]+? to <([^>]*)>", query)
    return opts[-1] if opts else ("A", "stop")


def test_llm_clip_picks_the_option_nearest_the_imagination(world, tmp_path):
    # the model's action letter is always B; its imagination describes the last option
    def respond(p):
        _, cap = _last_option_caption(p)
        return f"Imagination: {cap}. Filtered observation: B matches the imagination. Action: B."

    _run(world, tmp_path / "p.json", FakeBackend(respond=respond), mode="llm-clip", max_moves=2)
    recs = [json.loads(x) for x in (tmp_path / "p.steps.jsonl").read_text().splitlines()]
    asked = [r for r in recs if r["resolution"] != "forced_stop"]
    assert asked and all(r["resolution"] == "similarity" for r in asked)
    for r in asked:
        want_letter, _ = _last_option_caption(r["prompt"])
        caps = [o["text"] for o in r["options"]]
        # the nearest option is the described one unless another option has the very same caption
        same = [o["letter"] for o in r["options"] if o["text"].split("<")[-1] == caps[-1].split("<")[-1]]
        assert r["action"] in same and want_letter in same


def test_dap_mode_reads_the_bare_action(world, tmp_path):
    res = _run(world, tmp_path / "p.json", FakeBackend(respond=lambda p: "Action: B."), mode="dap", max_moves=2)
    assert res.resolutions == {"parsed": 16, "forced_stop": 8}
    recs = [json.loads(x) for x in (tmp_path / "p.steps.jsonl").read_text().splitlines()]
    assert "Output: Action: " in recs[0]["prompt"]  # the DAP in-context example


def test_subset_rolls_out_only_its_episodes_and_scores_against_it(world, tmp_path):
    from navcot_cli.evaluation.scorer import ScoreConfig, score_predictions

    be = FakeBackend(respond=lambda p: "Imagination: door. Filtered observation: B matches. Action: B.")
    ids = [e.instr_id for e in load_episodes(world, "r2r", "val_unseen")]
    chosen = [ids[5], ids[1], ids[9], ids[2]]
    subset = tmp_path / "subset.json"
    subset.write_text(json.dumps(chosen))
    full = _run(world, tmp_path / "full.json", be, limit=None, max_moves=3)
    part = _run(world, tmp_path / "part.json", be, limit=None, max_moves=3, subset=str(subset))
    got = {e["instr_id"]: e["trajectory"] for e in json.loads((tmp_path / "part.json").read_text())}
    every = {e["instr_id"]: e["trajectory"] for e in json.loads((tmp_path / "full.json").read_text())}
    assert sorted(got) == sorted(chosen) and all(got[i] == every[i] for i in chosen)
    # Scored against the subset (all of it, so not partial), as `navcot score --subset` scores the file.
    want, _ = score_predictions(tmp_path / "part.json", world, ScoreConfig(split="val_unseen", subset=str(subset)))
    assert part.scores == want and part.scores["episodes"] == 4 != full.scores["episodes"]

    # An id the split lacks: one error naming the subset file, before any output exists.
    subset.write_text(json.dumps(chosen + ["no_such_0"]))
    with pytest.raises(NavcotError, match=r"subset\.json: instr_id 'no_such_0'"):
        _run(world, tmp_path / "bad.json", be, limit=None, subset=str(subset))
    assert not (tmp_path / "bad.json").exists() and not work_path(tmp_path / "bad.json").exists()


def test_launched_subset_after_a_wider_launched_run(world, tmp_path, monkeypatch):
    # Two ranks (run in turn here: rank 1, then rank 0, which merges) roll out 6 episodes; a later
    # launch with --subset into the same --out resumes what it can and merges only the subset.
    from navcot_cli.navigation.launch import run_rollout_launched

    be = FakeBackend(respond=lambda p: "Imagination: door. Filtered observation: B matches. Action: B.")
    ids = [e.instr_id for e in load_episodes(world, "r2r", "val_unseen")]
    subset = tmp_path / "subset.json"
    subset.write_text(json.dumps([ids[4], ids[1], ids[7]]))  # ids[7] is new to the rank files

    def launch(**kw):
        cfg = RolloutConfig(**{**SMALL, "limit": None, "max_moves": 3, **kw})
        for rank in (1, 0):
            monkeypatch.setenv("RANK", str(rank))
            monkeypatch.setenv("WORLD_SIZE", "2")
            res = run_rollout_launched(world, tmp_path / "p.json", cfg, be, poll_s=0.01)
        return res

    launch(limit=6)
    res = launch(subset=str(subset))
    got = [e["instr_id"] for e in json.loads((tmp_path / "p.json").read_text())]
    assert got == [ids[1], ids[4], ids[7]]  # split order, nothing from the wider run, nothing twice
    assert res.scores["episodes"] == 3 and "of" not in res.scores  # the whole subset, scored against it


def test_launched_summary_counts_the_merged_rollout(world, tmp_path, monkeypatch):
    # Issue 20: rank 0's summary said "8 episodes (4 rolled out now), 9 decisions" and then the merged
    # resolutions (18 parsed): every count is over the merged rollout now.
    import navcot_cli.navigation.launch as R

    be = FakeBackend(respond=lambda p: "Imagination: door. Filtered observation: B matches. Action: B.")
    cfg = RolloutConfig(**{**SMALL, "max_moves": 3})
    local = threading.local()
    monkeypatch.setattr(R, "launched_rank", lambda: (local.rank, 2))
    got = {}

    def rank(r):
        local.rank = r
        got[r] = R.run_rollout_launched(world, tmp_path / "p.json", cfg, be, poll_s=0.01)

    t = threading.Thread(target=rank, args=(0,))
    t.start()
    time.sleep(0.3)  # rank 0 has looked at the (empty) rank files and rolls out its shard
    rank(1)
    t.join(30)
    res = got[0]
    assert got[1] is None and res.episodes == 8 and res.ran == 8
    assert res.decisions == sum(n for k, n in res.resolutions.items() if k != "forced_stop"), res


def test_the_parse_warning_counts_every_sampled_chain(tmp_path):
    """Issue 20: with --samples K the warning counted the chosen chain of each step only, so a step whose
    chosen chain parsed hid the K-1 that did not; every chain is a model answer."""
    from navcot_cli.navigation.loop import parse_warning, write_outputs
    from navcot_cli.records import ParsedAnswer, RolloutEpisode, RolloutStep, SampledChain, Selection, StepOption

    ok = ParsedAnswer("kitchen", "B", "B", "ok")
    bad = ParsedAnswer(None, None, None, "missing_action")
    chains = (SampledChain("Action: B.", ok, "B", "parsed"),) + (SampledChain("?", bad, "B", "scored"),) * 2
    steps = tuple(
        RolloutStep(
            "1_0",
            k,
            f"v{k}",
            (StepOption("A", f"v{k}", "stop"), StepOption("B", f"v{k + 1}", "go")),
            "prompt",
            "Action: B.",
            ok,
            "B",
            f"v{k + 1}",
            "parsed",
            samples=chains,
            selection=Selection("vote", {"B": 3}, "B", False),
        )
        for k in range(4)
    )
    episode = RolloutEpisode("1_0", 0, tuple((f"v{k}", 0.0, 0.0) for k in range(5)), steps)
    stats = write_outputs([episode], tmp_path / "p.json", None)
    assert stats["parse_status"] == {"ok": 4}  # the chosen chains: all parsed
    assert stats["selection"]["chain_parse_status"] == {"ok": 4, "missing_action": 8}
    assert parse_warning(stats["parse_status"]) is None
    note = parse_warning(stats["selection"]["chain_parse_status"])
    assert note is not None and note.startswith("8 of 12 model answers (67%) did not parse (missing_action 8)")


def test_the_parse_warning_names_api_chat():
    """Issue 20: a base (or navcot-finetuned) model served through --api chat answers inside a chat template it
    never saw; the warning says so rather than asking for an --adapter."""
    from navcot_cli.navigation.loop import parse_warning

    note = parse_warning({"missing_action": 3, "ok": 1}, api="chat")
    assert note.startswith("3 of 4 model answers (75%) did not parse") and "serve it with --api completions" in note
    assert "with images, which need chat" in note  # the way out where completions cannot carry the views
    assert "navcot export" in parse_warning({"missing_action": 3, "ok": 1}, api="completions")
    assert "--adapter" in parse_warning({"missing_action": 3, "ok": 1})
