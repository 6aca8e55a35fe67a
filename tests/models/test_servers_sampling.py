"""Sampling and TFV through OpenAI-compatible servers: the request bodies against each server's documented
fields, and a stand-in-server rollout (`--samples 4 --select vote|verify`) that repeats and resumes.

The fields (models/flavours.py holds them):
- vLLM: `n`, `temperature`, `top_p`, `seed` (vllm.SamplingParams); completions `logprobs: int`, chat
  `logprobs: true` + `top_logprobs` (at most --max-logprobs, 20 by default).
- SGLang: `n`, `temperature`, `top_p`, `seed` (its `sampling_seed`); the same logprob fields as vLLM.
- llama.cpp: llama.cpp's server refuses `n` != 1 ("Only one completion choice is allowed", HTTP 500) and
  llama-cpp-python ignores it (CreateCompletionRequest: "ignored or currently unsupported"), so one request per
  sample, each with its `seed`; top tokens: `n_probs` (llama.cpp), `logprobs: int` (llama-cpp-python).
- TGI: `n` documented UNUSED, `top_p` must be in (0, 1), `seed`; chat `top_logprobs` at most 5, none on
  /v1/completions.
- OpenAI: `n`, `seed`; completions `logprobs` at most 5, chat `top_logprobs` at most 20.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from stand_ins import SamplingStandIn

from navcot_cli.errors import NavcotError
from navcot_cli.models.backends.flavours import FLAVOURS
from navcot_cli.models.backends.openai_compat import OpenAIBackend
from navcot_cli.models.backends.server_sampling import server_seed
from navcot_cli.models.decoding.sampling import Sampling, row_seed
from navcot_cli.models.spec import BackendSpec, build_backend

PROMPT, LETTERS = "Instruction: go to the kitchen.\nOutput:", ["A", "B", "C"]
SEEDS = [row_seed(7, "ep_0", 2, k) for k in range(4)]


@pytest.fixture()
def server():
    made = []

    def make(owner, **kw):
        made.append(SamplingStandIn(owner, **kw))
        return made[-1]

    yield make
    for s in made:
        s.close()


def _sample(be, top_p=0.9, draws=4, letters=True):
    return be.generate(
        [PROMPT] * draws,
        32,
        letters=[LETTERS] * draws if letters else None,
        sampling=Sampling(0.8, top_p, draws=draws),
        seeds=SEEDS[:draws],
    )


@pytest.mark.parametrize("owner", ["vllm", "sglang", "openai"])
def test_servers_that_take_n_draw_a_decision_in_one_request(server, owner):
    srv = server(owner)
    be = OpenAIBackend(srv.url, "m", server=owner)
    gens = _sample(be, letters=owner != "openai")  # OpenAI without tiktoken's ids: the letter is not constrained
    (cot,) = srv.posts(n=None)
    greedy = FLAVOURS[owner].greedy
    assert cot["n"] == 4 and cot["seed"] == server_seed(SEEDS[0]) and cot["temperature"] == 0.8
    assert cot["top_p"] == 0.9 and cot["max_tokens"] == 32
    assert {k: cot[k] for k in greedy if k not in ("temperature", "top_p", "seed")} == {
        k: v for k, v in greedy.items() if k not in ("temperature", "top_p", "seed")
    }  # every other knob off, as greedy
    letters = [b for b in srv.posts(temperature=0.8) if "n" not in b]
    if owner == "openai":
        assert letters == [] and [g.constrained for g in gens] == [False] * 4
        return
    assert cot["stop"] == ["Action:"]
    # one constrained letter per sample, drawn with the sample's own seed
    assert sorted(b["seed"] for b in letters) == sorted(server_seed(s) for s in SEEDS)
    assert all(b["max_tokens"] == 2 and b["temperature"] == 0.8 and b["top_p"] == 0.9 for b in letters)
    assert all(g.constrained and g.text.startswith("Imagination:") for g in gens)


def test_llamacpp_gets_one_seeded_request_per_sample(server):
    srv = server("llamacpp")  # the stand-in refuses n != 1 as llama.cpp's server does
    gens = _sample(OpenAIBackend(srv.url, server="llamacpp"))
    cots = srv.posts(stop=["Action:"])
    assert len(cots) == 4 and not srv.posts(n=None)
    assert sorted(b["seed"] for b in cots) == sorted(server_seed(s) for s in SEEDS)
    for b in cots:  # sampled, and llama.cpp's own defaults (repeat_penalty 1.1, min_p 0.05, top_k 40) off
        assert (b["temperature"], b["top_p"], b["repeat_penalty"], b["min_p"], b["top_k"]) == (0.8, 0.9, 1.0, 0, 0)
        assert b["mirostat_mode"] == 0 and b["typical_p"] == 1
    assert len(srv.posts(grammar=None)) == 4 and all(g.constrained for g in gens)
    assert len({g.text for g in gens}) > 1  # the seeds differ, so do the samples


def test_tgi_sends_no_n_and_no_top_p_at_one(server):
    srv = server("tgi")
    be = OpenAIBackend(srv.url, "m", server="tgi", api="chat")
    _sample(be, top_p=1.0, draws=2)
    cots = srv.posts(stop=["Action:"])
    assert len(cots) == 2 and all("n" not in b and "top_p" not in b for b in cots)
    assert all(b["temperature"] == 0.8 and "seed" in b for b in cots)
    srv.bodies.clear()
    _sample(be, top_p=0.5, draws=2)
    assert all(b["top_p"] == 0.5 for _, b in srv.bodies)


def test_the_same_seeds_repeat_the_samples_and_others_differ(server):
    srv = server("vllm")
    be = OpenAIBackend(srv.url)
    first = [g.text for g in _sample(be)]
    assert first == [g.text for g in _sample(be)]
    other = be.generate([PROMPT] * 4, 32, letters=[LETTERS] * 4, sampling=Sampling(0.8, 0.9, draws=4), seeds=[1] * 4)
    assert [g.text for g in other] != first


def test_a_greedy_request_has_no_sampling_fields(server):
    srv = server("vllm")
    OpenAIBackend(srv.url).generate([PROMPT], 16, letters=[LETTERS])
    for _, b in srv.bodies:
        assert "n" not in b and "logprobs" not in b and b["seed"] == 0 and b["temperature"] == 0


@pytest.mark.parametrize(
    "owner, api, fields",
    [
        ("vllm", "completions", {"logprobs": 20}),
        ("vllm", "chat", {"logprobs": True, "top_logprobs": 20}),
        ("sglang", "completions", {"logprobs": 20}),
        ("llamacpp", "completions", {"logprobs": 20, "n_probs": 20}),
        ("llamacpp", "chat", {"logprobs": True, "top_logprobs": 20, "n_probs": 20}),
        ("openai", "completions", {"logprobs": 5}),
        ("openai", "chat", {"logprobs": True, "top_logprobs": 20}),
        ("tgi", "chat", {"logprobs": True, "top_logprobs": 5}),
    ],
)
def test_tfv_asks_one_greedy_token_with_the_flavours_logprob_fields(server, owner, api, fields):
    srv = server(owner, true_share=lambda prompt: 0.8)
    be = OpenAIBackend(srv.url, "m", server=owner, api=api)
    ((t, f),) = be.answer_logprobs(["Question: True or False?\nOutput: "], ["True.", "False."])
    ((_, body),) = srv.bodies
    assert {k: body[k] for k in fields} == fields and body["max_tokens"] == 1
    assert body["temperature"] == 0 and "n" not in body and body.get("seed", 0) == 0
    # " True" and "True" both spell True: their probabilities add up (0.8 * 0.3 + 0.8 * 0.2)
    assert math.isclose(math.exp(t), 0.4, rel_tol=1e-6) and math.isclose(math.exp(f), 0.1, rel_tol=1e-6)


def test_answers_outside_the_top_tokens_score_minus_infinity(server):
    from navcot_cli.navigation.sampled import _true_share

    srv = server("vllm", true_share=lambda prompt: None)
    ((t, f),) = OpenAIBackend(srv.url).answer_logprobs(["p"], ["True.", "False."])
    assert t == f == float("-inf") and _true_share(t, f) == 0.5  # no evidence either way: not accepted
    assert _true_share(-1.0, float("-inf")) == 1.0 and _true_share(float("-inf"), -1.0) == 0.0


def test_a_server_that_answers_without_logprobs_is_refused_not_voted(server):
    """Issue 39: a server that sent no logprobs made every P(True) 0.5, and verify turned into vote silently."""
    srv = server("vllm", logprobs=False)
    with pytest.raises(
        NavcotError, match=r"answered /completions without the token logprobs --select verify asked for"
    ):
        OpenAIBackend(srv.url).answer_logprobs(["p"], ["True.", "False."])


def test_verify_is_refused_where_the_route_has_no_logprobs(server):
    srv = server("tgi")
    be = OpenAIBackend(srv.url, "m", server="tgi", api="completions")
    with pytest.raises(NavcotError, match=r"--server tgi gives no token logprobs on --api completions.*--api chat"):
        be.answer_logprobs(["p"], ["True.", "False."])
    assert srv.bodies == []


# ---------------------------------------------------------------- rollouts through the stand-in
SAMPLED = dict(split="val_unseen", limit=4, max_moves=3, max_new_tokens=24, samples=4, temperature=0.8, seed=3)


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    from navcot_cli.datasets.synthetic import make_synthetic_world

    out = tmp_path_factory.mktemp("world")
    make_synthetic_world(out, scans=3, train_paths=3, val_paths=3)
    return out


def _rollout(world, out: Path, url: str, **kw):
    from navcot_cli.navigation.loop import run_rollout
    from navcot_cli.navigation.rollout import RolloutConfig

    cfg = RolloutConfig(**{**SAMPLED, **kw})
    run_rollout(
        world,
        out,
        cfg,
        build_backend(BackendSpec("openai", base_url=url, concurrency=3)),
        reasoning=out.with_suffix(".steps.jsonl"),
    )
    return out.read_text(), out.with_suffix(".steps.jsonl").read_text()


@pytest.mark.parametrize("select", ["vote", "verify"])
def test_a_server_rollout_repeats_and_resumes_after_a_kill(server, world, tmp_path, select):
    srv = server("llamacpp" if select == "verify" else "vllm")
    whole = _rollout(world, tmp_path / "a.json", srv.url, select=select)
    assert _rollout(world, tmp_path / "b.json", srv.url, select=select) == whole  # the same file twice
    steps = [json.loads(x) for x in whole[1].splitlines()]
    asked = [s for s in steps if s["resolution"] != "forced_stop"]
    assert asked and all(len(s["samples"]) == 4 and s["selection"]["method"] == select for s in asked)
    assert any(len(s["selection"]["votes"]) > 1 for s in asked)  # the samples differ
    if select == "verify":
        assert all(0 <= c["tfv_p_true"] <= 1 for s in asked for c in s["selection"]["checks"].values())
        assert srv.posts(n_probs=20)  # TFV asked llama.cpp for its top tokens
    out = tmp_path / "part.json"
    _rollout(world, out, srv.url, select=select)
    work = Path(str(out) + ".episodes.jsonl")
    lines = work.read_text().splitlines(keepends=True)
    work.write_text("".join(lines[:2]) + lines[2][:40])  # two episodes kept, the third torn mid-line
    out.unlink()
    assert _rollout(world, out, srv.url, select=select) == whole
    work.write_text("".join(lines[:2]))  # another seed does not resume it
    with pytest.raises(NavcotError, match="made with other settings"):
        _rollout(world, out, srv.url, select=select, seed=4)


def test_the_run_card_has_the_sampling_settings_and_greedy_has_none(server, world, tmp_path):
    from navcot_cli.files.fingerprint import card_path

    srv = server("vllm")
    _rollout(world, tmp_path / "s.json", srv.url)
    card = json.loads(card_path(tmp_path / "s.json.episodes.jsonl").read_text())["settings"]
    assert {"samples": 4, "temperature": 0.8, "top_p": 1.0, "select": "vote", "seed": 3}.items() <= card.items()
    _rollout(world, tmp_path / "g.json", srv.url, samples=1, temperature=0.0, seed=0)
    greedy = json.loads(card_path(tmp_path / "g.json.episodes.jsonl").read_text())["settings"]
    assert not {"samples", "temperature", "top_p", "select", "seed"} & set(greedy)
    assert greedy["server"] == "vllm"


def test_the_cli_refuses_verify_without_logprobs_before_any_request(navcot, server, world, tmp_path):
    srv = server("tgi")
    args = ["rollout", "--data-dir", world, "--split", "val_unseen", "--backend", "openai", "--base-url", srv.url]
    args += ["--temperature", "1", "--samples", "2", "--select", "verify", "--out", tmp_path / "p.json", "--quiet"]
    r = navcot(*args, "--server", "tgi")
    assert r.code != 0 and "--server tgi gives no token logprobs on --api completions" in r.err
    assert "Traceback" not in r.err and srv.bodies == [] and not (tmp_path / "p.json").exists()
    r = navcot(*args, "--server", "tgi", "--api", "chat", "--limit", "1", "--max-moves", "2")
    assert r.code == 0, r.err


def test_a_servers_verifier_is_another_model_it_serves(navcot, server, world, tmp_path):
    from navcot_cli.files.fingerprint import card_path

    srv = server("vllm", models=("m", "judge"))
    out = tmp_path / "p.json"
    args = ["rollout", "--data-dir", world, "--split", "val_unseen", "--backend", "openai", "--base-url", srv.url]
    args += ["--served-model", "m", "--temperature", "1", "--samples", "2", "--select", "verify", "--limit", "1"]
    r = navcot(*args, "--max-moves", "2", "--verifier-model", "judge", "--out", out, "--quiet", "--json")
    assert r.code == 0, r.err
    tfv = srv.posts(logprobs=None)
    assert tfv and {b["model"] for b in tfv} == {"judge"}  # TFV went to the verifier
    assert {b["model"] for _, b in srv.bodies if "logprobs" not in b} == {"m"}  # the chains to the agent
    assert json.loads(r.out)["verifier"]["served_model"] == "judge"
    assert (
        json.loads(card_path(Path(str(out) + ".episodes.jsonl")).read_text())["settings"]["verifier"]["model"]
        == "judge"
    )


def test_n_refused_by_llamacpp_fails_at_once_quoting_it(server):
    """`--server vllm` against llama.cpp sends `n`: its HTTP 500 says the request is wrong, so no retries."""
    import time

    srv = server("llamacpp")
    be = OpenAIBackend(srv.url, server="vllm", deadline=60.0)
    t0 = time.monotonic()
    with pytest.raises(NavcotError, match="HTTP 500: Only one completion choice is allowed"):
        _sample(be)
    assert time.monotonic() - t0 < 5 and len(srv.bodies) == 1
