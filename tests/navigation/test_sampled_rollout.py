"""Generate, then select, in a real rollout: K sampled chains per decision on a tiny model over the synthetic
world; seeds make it repeatable (and batching does not change it), vote and verify records are consistent with
the selection rules, a killed run resumes to the same file, and the flags are checked before anything runs.
A separate verifier backend (rollout --verifier-model): the agent's own model as verifier changes nothing,
another model changes the verifier's answers, and a work file resumes only under the verifier it was made with."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("torch")

from navcot_cli.datasets import load_episodes  # noqa: E402
from navcot_cli.datasets.synthetic import make_synthetic_world  # noqa: E402
from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.models.backends.hf_local import TransformersBackend  # noqa: E402
from navcot_cli.navigation.loop import run_rollout  # noqa: E402
from navcot_cli.navigation.rollout import RolloutConfig  # noqa: E402
from navcot_cli.navigation.selection import Check, verify, vote  # noqa: E402

SMALL = dict(split="val_unseen", limit=4, max_moves=3, max_new_tokens=12, batch_size=4)
SAMPLED = dict(samples=3, temperature=1.2, top_p=0.95, seed=5)


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("world")
    make_synthetic_world(out, seed=0)
    return out


def _tiny(folder: Path, world: Path, seed: int) -> Path:
    from navcot_cli.models.weights.tiny import make_tiny_llama

    eps = load_episodes(world, "r2r", "train")
    texts = [e.instruction for e in eps] + [
        "Imagination: kitchen. Filtered observation: B matches the imagination. Action: B.",
    ] * 20
    return make_tiny_llama(folder / "tiny", texts, seed=seed)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, world) -> Path:
    return _tiny(tmp_path_factory.mktemp("m"), world, seed=0)


@pytest.fixture(scope="module")
def backend(tiny):
    return TransformersBackend(tiny, threads=1)


@pytest.fixture(scope="module")
def other_tiny(tmp_path_factory, world) -> Path:
    """Another seed's tiny model: same shape and vocabulary source, other weights."""
    return _tiny(tmp_path_factory.mktemp("m1"), world, seed=1)


@pytest.fixture(scope="module")
def landmarks(tmp_path_factory, world) -> Path:
    """Two words of each instruction as its landmarks (what extract-landmarks would name)."""
    p = tmp_path_factory.mktemp("lm") / "landmarks.jsonl"
    rows = []
    for e in load_episodes(world, "r2r", "val_unseen"):
        words = [w.strip(".,").lower() for w in e.instruction.split() if len(w.strip(".,")) > 4]
        rows.append(json.dumps({"instr_id": e.instr_id, "landmarks": words[:2]}))
    p.write_text("\n".join(rows) + "\n")
    return p


def _run(world, out: Path, backend, verifier=None, **kw):
    cfg = RolloutConfig(**{**SMALL, **kw})
    run_rollout(world, out, cfg, backend, reasoning=out.with_suffix(".steps.jsonl"), verifier=verifier)
    return out.read_text(), [json.loads(x) for x in out.with_suffix(".steps.jsonl").read_text().splitlines()]


def test_same_seed_same_rollout_whatever_the_batch_and_another_seed_differs(world, backend, tmp_path):
    a = _run(world, tmp_path / "a.json", backend, **SAMPLED)
    assert a == _run(world, tmp_path / "b.json", backend, **{**SAMPLED, "batch_size": 1})
    c = _run(world, tmp_path / "c.json", backend, **{**SAMPLED, "seed": 6})
    assert [s.get("samples") for s in c[1]] != [s.get("samples") for s in a[1]]


def test_vote_records_every_sample_and_takes_the_majority(world, backend, tmp_path):
    _, steps = _run(world, tmp_path / "v.json", backend, **SAMPLED)
    asked = [s for s in steps if s["resolution"] != "forced_stop"]
    assert asked
    for s in asked:
        letters = [o["letter"] for o in s["options"]]
        actions = [x["action"] for x in s["samples"]]
        assert len(actions) == 3 and all(a in letters for a in actions)  # every sample's letter is offered
        assert s["selection"]["method"] == "vote" and sum(s["selection"]["votes"].values()) == 3
        assert s["action"] == vote(actions).action == s["selection"]["majority"]
        # the step's raw output is the first sample that chose the action
        assert s["raw_output"] == next(x["raw_output"] for x in s["samples"] if x["action"] == s["action"])
    forced = [s for s in steps if s["resolution"] == "forced_stop"]
    assert all("samples" not in s for s in forced)


def test_verify_records_the_checks_and_follows_them(world, backend, tmp_path, landmarks):
    _, steps = _run(world, tmp_path / "w.json", backend, **SAMPLED, select="verify", landmarks=landmarks)
    asked = [s for s in steps if s["resolution"] != "forced_stop"]
    assert asked
    for s in asked:
        sel, actions = s["selection"], [x["action"] for x in s["samples"]]
        assert sel["method"] == "verify" and set(sel["checks"]) == set(actions)
        checks = {a: Check(c["tfv_p_true"], c["mev_answer"], c["mev"]) for a, c in sel["checks"].items()}
        again = verify(actions, checks)
        assert s["action"] == again.action and sel["scores"] == again.scores
        assert all(0 <= c["tfv_p_true"] <= 1 and c["tfv"] == (c["tfv_p_true"] > 0.5) for c in sel["checks"].values())
    assert any(c["mev"] is not None for s in asked for c in s["selection"]["checks"].values())  # MEV was asked


def test_a_killed_sampled_run_resumes_to_the_same_file(world, backend, tmp_path):
    whole = _run(world, tmp_path / "whole.json", backend, **SAMPLED)
    out = tmp_path / "part.json"
    _run(world, out, backend, **SAMPLED)
    work = Path(str(out) + ".episodes.jsonl")
    lines = work.read_text().splitlines(keepends=True)
    work.write_text("".join(lines[:2]) + lines[2][:40])  # two episodes kept, the third torn mid-line
    out.unlink()
    assert _run(world, out, backend, **SAMPLED) == whole
    # other sampling settings do not resume that work file
    work.write_text("".join(lines[:2]))
    with pytest.raises(NavcotError):
        _run(world, out, backend, **{**SAMPLED, "seed": 9})


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(samples=4), "--temperature 0 draws the same greedy chain"),
        (dict(temperature=-1), "--temperature must be >= 0"),
        (dict(temperature=1, top_p=0), "--top-p must be in (0, 1]"),
        (dict(temperature=1, samples=0), "--samples must be >= 1"),
        (dict(temperature=1, select="greedy"), "--select greedy decodes greedily"),
        (dict(select="vote"), "chooses among sampled chains"),
        (dict(temperature=1, select="best"), "unknown --select"),
        (dict(temperature=1, mode="llm-clip"), "llm-clip picks by similarity"),
        (dict(temperature=1, landmarks=Path("x.jsonl")), "--landmarks (the entities MEV masks) needs --select verify"),
    ],
)
def test_bad_sampling_flags_are_refused(kw, needle):
    with pytest.raises(NavcotError, match=None) as e:
        RolloutConfig(**{**SMALL, **kw}).resolved()
    assert needle in str(e.value)


def test_greedy_fingerprint_has_no_sampling_keys(world, backend):
    eps = load_episodes(world, "r2r", "val_unseen")[:2]
    greedy = RolloutConfig(**SMALL).resolved().settings(backend, eps, world)
    assert not {"samples", "temperature", "top_p", "select", "seed"} & set(greedy)
    sampled = RolloutConfig(**SMALL, **SAMPLED).resolved().settings(backend, eps, world)
    assert {"samples": 3, "temperature": 1.2, "top_p": 0.95, "select": "vote", "seed": 5}.items() <= sampled.items()


VERIFY = dict(**SAMPLED, select="verify")


class _OneByOne:
    """A backend asked one prompt per call: what an unbatched verifier would answer."""

    def __init__(self, inner):
        self.inner, self.name, self.calls = inner, "one-by-one", 0

    def answer_logprobs(self, prefixes, answers):
        self.calls += len(prefixes)
        return [self.inner.answer_logprobs([p], answers)[0] for p in prefixes]

    def generate(self, prompts, max_new_tokens, stop=None, letters=None, **sampled):
        self.calls += len(prompts)
        return [self.inner.generate([p], max_new_tokens, stop, letters, **sampled)[0] for p in prompts]


def _split_p_true(steps: list[dict]) -> tuple[list[float], list[dict]]:
    """Every TFV P(True) of the step records, and the records without them."""
    rest = json.loads(json.dumps(steps))
    checks = [c for s in rest if s.get("selection") for c in s["selection"]["checks"].values()]
    return [c.pop("tfv_p_true") for c in checks], rest


def test_the_agents_own_model_as_verifier_changes_nothing(world, backend, tiny, tmp_path, landmarks):
    own = _run(world, tmp_path / "own.json", backend, **VERIFY, landmarks=landmarks)
    # a second backend built from the same folder (its own tokenizer and weights, loaded again)
    again = _run(
        world, tmp_path / "again.json", backend, TransformersBackend(tiny, threads=1), **VERIFY, landmarks=landmarks
    )
    assert again == own
    # each decision's TFV and MEV prompts go in one call each; asked one by one, the same moves, chains and MEV
    # answers, and P(True) up to float32 rounding (a padded row of a batched forward sums in another order)
    single = _OneByOne(backend)
    one_by_one = _run(world, tmp_path / "single.json", backend, single, **VERIFY, landmarks=landmarks)
    assert one_by_one[0] == own[0]
    (p_one, rest_one), (p_own, rest_own) = _split_p_true(one_by_one[1]), _split_p_true(own[1])
    assert rest_one == rest_own and p_one == pytest.approx(p_own, abs=1e-5)
    assert single.calls > 0


def test_the_agents_own_model_named_as_verifier_is_the_run_without_one(world, tiny, tmp_path, landmarks):
    """rollout --verifier-model MODEL (the agent's own) makes the file, steps and work file's settings of the run
    without the flag, so either resumes the other."""
    from typer.testing import CliRunner

    from navcot_cli.cli import app
    from navcot_cli.files import fingerprint as fp

    def run(name, *extra):
        out = tmp_path / f"{name}.json"
        args = ["rollout", "--data-dir", world, "--split", "val_unseen", "--model", tiny, "--limit", 4]
        args += ["--max-moves", 3, "--max-new-tokens", 12, "--threads", 1, "--quiet", "--out", out]
        args += ["--reasoning", out.with_suffix(".steps.jsonl"), "--landmarks", landmarks, "--seed", 5]
        args += ["--samples", 3, "--temperature", 1.2, "--top-p", 0.95, "--select", "verify", *extra]
        r = CliRunner().invoke(app, [str(a) for a in args])
        assert r.exit_code == 0, r.output
        card = json.loads(fp.card_path(Path(str(out) + ".episodes.jsonl")).read_text())
        return out.read_text(), out.with_suffix(".steps.jsonl").read_text(), card["settings"], card["fingerprint"]

    alone, named = run("alone"), run("named", "--verifier-model", tiny)
    assert named == alone and "verifier" not in named[2]


def test_another_verifier_answers_otherwise_and_is_recorded(world, backend, other_tiny, tmp_path, landmarks):
    from navcot_cli.files import fingerprint as fp

    _, own = _run(world, tmp_path / "own.json", backend, **VERIFY, landmarks=landmarks)
    out = tmp_path / "other.json"
    other = TransformersBackend(other_tiny, threads=1)
    cfg = RolloutConfig(**{**SMALL, **VERIFY, "landmarks": landmarks})
    result = run_rollout(world, out, cfg, backend, reasoning=out.with_suffix(".steps.jsonl"), verifier=other)
    theirs = [json.loads(x) for x in out.with_suffix(".steps.jsonl").read_text().splitlines()]
    first = {s["instr_id"]: s for s in own if s["step"] == 0}
    their_first = {s["instr_id"]: s for s in theirs if s["step"] == 0}
    # the first decision of each episode: the agent drew the same chains, the verifier judged them otherwise
    assert all(their_first[i]["samples"] == first[i]["samples"] for i in first)
    p_true = lambda steps: [c["tfv_p_true"] for i in sorted(steps) for c in steps[i]["selection"]["checks"].values()]  # noqa: E731
    assert p_true(their_first) != p_true(first)
    card = json.loads(fp.card_path(Path(str(out) + ".episodes.jsonl")).read_text())
    assert card["settings"]["verifier"]["model_path"] == fp.content_hash(other_tiny)
    assert result.verifier["settings"] == card["settings"]["verifier"] and "verifier" in result.as_dict()


def test_a_work_file_resumes_only_under_its_verifier(world, backend, other_tiny, tmp_path, landmarks):
    other = TransformersBackend(other_tiny, threads=1)
    kw = dict(**VERIFY, landmarks=landmarks)
    whole = _run(world, tmp_path / "whole.json", backend, other, **kw)
    out = tmp_path / "part.json"
    _run(world, out, backend, other, **kw)
    work = Path(str(out) + ".episodes.jsonl")
    lines = work.read_text().splitlines(keepends=True)
    work.write_text("".join(lines[:2]))
    out.unlink()
    with pytest.raises(NavcotError, match="verifier"):  # the agent's own model verifying: another verifier
        _run(world, out, backend, **kw)
    with pytest.raises(NavcotError, match="verifier.model_path"):
        _run(world, out, backend, TransformersBackend(_tiny(tmp_path, world, seed=2), threads=1), **kw)
    assert _run(world, out, backend, other, **kw) == whole  # the same verifier resumes
    with pytest.raises(NavcotError, match="needs --select verify"):
        _run(world, tmp_path / "vote.json", backend, other, **SAMPLED)


class _AskedVerifier:
    """The agent's backend, keeping the TFV and MEV prompts it is asked (what the verifier reads)."""

    def __init__(self, inner):
        self.inner, self.asked = inner, []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def answer_logprobs(self, prompts, answers):
        self.asked += prompts
        return self.inner.answer_logprobs(prompts, answers)

    def generate(self, prompts, *a, **kw):
        self.asked += prompts
        return self.inner.generate(prompts, *a, **kw)


@pytest.mark.parametrize("template, history_first", [("navcot", False), ("navcot-observation-last", True)])
def test_the_verifier_reads_the_query_in_the_agents_field_order(
    world, backend, tmp_path, landmarks, template, history_first
):
    # build-sft writes tfv/mev records in the order of its --template; the rollout's verifier prompts must match
    judge = _AskedVerifier(backend)
    _run(
        world,
        tmp_path / "o.json",
        backend,
        verifier=judge,
        **SAMPLED,
        select="verify",
        landmarks=landmarks,
        template=template,
    )
    assert judge.asked and any("what is [MASK]?" in p for p in judge.asked)  # TFV and MEV both asked
    for p in judge.asked:
        assert (p.index(" History: ") < p.index(" Observation: [")) == history_first, p


def test_a_verifier_trained_in_the_other_field_order_is_refused(tmp_path):
    from navcot_cli.navigation.rollout import check_verifier_training

    def card(template):
        run = tmp_path / template
        run.mkdir()
        prompt = {"template": template, "style": "navcot", "history": "last", "released_start_bug": False}
        (run / "run_card.json").write_text(json.dumps({"prompt": {**prompt, "tasks": ["tfv", "mev"]}}))
        return run

    cfg = RolloutConfig(**{**SMALL, **SAMPLED}, select="verify", template="navcot-observation-last")
    check_verifier_training(cfg, adapter=card("navcot-observation-last"))  # the same order: accepted
    check_verifier_training(cfg, adapter=card("dap-observation-last"))  # another example, the same order
    with pytest.raises(NavcotError, match="field 'prompt.template'.*orders its fields otherwise"):
        check_verifier_training(cfg, adapter=card("navcot-no-example"))
