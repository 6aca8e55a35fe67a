"""Generate, then select, with images: sampled chains of thought and --select vote|verify for a local VLM
(`hf_vision`), for the two end-to-end families (`tiny_vlm.END_TO_END`) on the synthetic world with views.
A seed makes a rollout repeatable and another seed changes it, batching does not change it, every sampled
letter is offered (constrained), verify records TFV and MEV per candidate, a tiny nucleus is the greedy
rollout, a torn work file resumes to the same bytes, and TFV's scores equal a plain one-prompt forward's."""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

sys.path.insert(0, str(Path(__file__).parents[1]))
from tiny_vlm import END_TO_END, VLM_FAMILIES  # noqa: E402

from navcot_cli.records import SFTSample, read_records  # noqa: E402

SIZE = "32"
SAMPLED = ("--samples", "4", "--temperature", "0.8", "--top-p", "0.95", "--seed", "5")


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A world with views, its DAP records shown as images, and two words of each instruction as landmarks."""
    from navcot_cli.datasets import load_episodes
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    root = tmp_path_factory.mktemp("visual_sampling")
    world = root / "world"
    make_synthetic_world(world, train_paths=12, val_paths=3, seed=0, views=True)
    sft = BuildSFTConfig(tasks=("dap",), observations="images", image_size=32, quiet=True)
    build_sft(world, root / "sft.jsonl", sft)
    rows = []
    for e in load_episodes(world, "r2r", "val_unseen"):
        words = [w.strip(".,").lower() for w in e.instruction.split() if len(w.strip(".,")) > 4]
        rows.append(json.dumps({"instr_id": e.instr_id, "landmarks": words[:2]}))
    (root / "landmarks.jsonl").write_text("\n".join(rows) + "\n")
    return root, world


@pytest.fixture(scope="module", params=END_TO_END)
def trained(request, world):
    """A tiny VLM of the family finetuned on the image records until it writes `Action: X.` (the letter then
    comes under the constraint)."""
    from navcot_cli.models.weights.peft_methods import MethodConfig
    from navcot_cli.training.finetune import FinetuneConfig, finetune

    root, _ = world
    sft, family = root / "sft.jsonl", request.param
    texts = [r.prompt + r.completion for _, r in read_records(sft, SFTSample)]
    base = VLM_FAMILIES[family](root / f"{family}_base", texts)
    out = root / f"{family}_run"
    cfg = FinetuneConfig(
        model=str(base), out=str(out), train=str(sft), method=MethodConfig("full"), max_steps=16, global_batch=4,
        lr=1e-2, warmup_frac=0.0, device="cpu", quiet=True,
    )  # fmt: skip
    finetune(cfg)
    return out / "model"


def _rollout(navcot, world, model, out: Path, *flags) -> tuple[bytes, bytes, list[dict]]:
    """`navcot rollout` with images on 3 episodes of up to 3 moves: (predictions, steps file, step records)."""
    steps = Path(str(out) + ".steps.jsonl")
    r = navcot(
        "rollout", "--split", "val_unseen", "--data-dir", world, "--model", model, "--device", "cpu",
        "--mode", "dap", "--observations", "images", "--image-size", SIZE, "--limit", "3", "--max-moves", "3",
        "--out", out, "--reasoning", steps, "--quiet", *flags,
    )  # fmt: skip
    assert r.code == 0, r.err
    return out.read_bytes(), steps.read_bytes(), [json.loads(x) for x in steps.read_text().splitlines()]


def test_sampled_vote_is_seeded_batch_free_and_constrained(navcot, world, trained, tmp_path):
    _, w = world
    a = _rollout(navcot, w, trained, tmp_path / "a.json", *SAMPLED, "--select", "vote")
    assert a[:2] == _rollout(navcot, w, trained, tmp_path / "b.json", *SAMPLED, "--select", "vote")[:2]
    one = _rollout(navcot, w, trained, tmp_path / "one.json", *SAMPLED, "--select", "vote", "--batch-size", "1")
    assert one[:2] == a[:2]  # one row per generate call: the same draws
    asked = [s for s in a[2] if s["resolution"] != "forced_stop"]
    assert asked
    for s in asked:
        letters = {o["letter"] for o in s["options"]}
        assert len(s["samples"]) == 4 and s["selection"]["method"] == "vote"
        for x in s["samples"]:  # each chain's letter is offered: the one written after "Action:" is constrained
            assert x["action"] in letters
            wrote = re.search(r"Action:\s*([A-Z])", x["raw_output"])
            assert (x["resolution"] in ("parsed", "constrained")) == bool(wrote), x
            assert wrote is None or wrote.group(1) == x["action"]
        assert s["action"] == s["selection"]["majority"]
    other = _rollout(navcot, w, trained, tmp_path / "c.json", *SAMPLED[:-1], "6", "--select", "vote")
    assert [s.get("samples") for s in other[2]] != [s.get("samples") for s in a[2]]
    chains = [x["raw_output"] for s in asked for x in s["samples"]]
    assert sum("Action:" in c for c in chains) > len(chains) / 2  # the letter was mostly decoded under the constraint
    assert len(set(chains)) > 1  # at temperature 0.8 the chains are not all the greedy one


def test_a_tiny_nucleus_is_the_greedy_rollout(navcot, world, trained, tmp_path):
    _, w = world
    greedy = _rollout(navcot, w, trained, tmp_path / "g.json")
    explicit = _rollout(navcot, w, trained, tmp_path / "g0.json", "--samples", "1", "--temperature", "0")
    assert explicit[:2] == greedy[:2]
    tiny = _rollout(navcot, w, trained, tmp_path / "t.json", "--temperature", "1", "--top-p", "1e-6")
    assert tiny[0] == greedy[0]  # the same moves
    for s, g in zip(tiny[2], greedy[2], strict=True):
        assert (s["raw_output"], s["action"], s["resolution"]) == (g["raw_output"], g["action"], g["resolution"])


def test_verify_records_tfv_and_mev_per_candidate_and_a_torn_run_resumes(navcot, world, trained, tmp_path):
    from navcot_cli.navigation.selection import Check, verify

    root, w = world
    flags = (*SAMPLED, "--select", "verify", "--landmarks", root / "landmarks.jsonl")
    whole = _rollout(navcot, w, trained, tmp_path / "v.json", *flags)
    asked = [s for s in whole[2] if s["resolution"] != "forced_stop"]
    assert asked
    for s in asked:
        sel, actions = s["selection"], [x["action"] for x in s["samples"]]
        assert sel["method"] == "verify" and set(sel["checks"]) == set(actions)
        checks = {a: Check(c["tfv_p_true"], c["mev_answer"], c["mev"]) for a, c in sel["checks"].items()}
        assert s["action"] == verify(actions, checks).action and sel["scores"] == verify(actions, checks).scores
        assert all(0 < c["tfv_p_true"] < 1 and c["tfv"] == (c["tfv_p_true"] > 0.5) for c in sel["checks"].values())
    assert any(c["mev"] is not None for s in asked for c in s["selection"]["checks"].values())  # MEV was asked
    assert len({c["tfv_p_true"] for s in asked for c in s["selection"]["checks"].values()}) > 1

    out = tmp_path / "part.json"
    work = Path(str(out) + ".episodes.jsonl")
    _rollout(navcot, w, trained, out, *flags)
    lines = work.read_text().splitlines(keepends=True)
    work.write_text(lines[0] + lines[1][:40])  # one episode kept, the next torn mid-line (a kill)
    out.unlink()
    assert _rollout(navcot, w, trained, out, *flags)[:2] == whole[:2]


def _backend(model, world, **kw):
    from navcot_cli.models.backends.hf_vision import VisionBackend

    return VisionBackend(model, device="cpu", threads=1, views=world / "views", image_size=int(SIZE), **kw)


def _tfv_prompts(world) -> list[str]:
    """Real TFV prompts of the first val episode: its step-0 options shown as images, each candidate in turn."""
    from navcot_cli.datasets import load_episodes
    from navcot_cli.env import NavGraphs
    from navcot_cli.env.geometry import start_state
    from navcot_cli.records.view_markers import prompt_views
    from navcot_cli.text.options import build_options
    from navcot_cli.text.verify_prompts import tfv_prompt

    ep = load_episodes(world, "r2r", "val_unseen")[0]
    graph = NavGraphs.from_data_dir(world)[ep.scan]
    opts = build_options(graph, start_state(ep.scan, ep.path[0], ep.heading), None, observations="images")
    prompts = [tfv_prompt(ep.instruction, opts, "", o) for o in opts]
    assert sum(bool(prompt_views(p)) for p in prompts) >= 2  # they show views (and the stop candidate one fewer)
    return prompts


def test_tfv_scores_equal_a_plain_forward_of_one_prompt(world, trained):
    from navcot_cli.env.views import load_view
    from navcot_cli.models.weights.vision_inputs import processor_text

    _, w = world
    be = _backend(trained, w)
    from navcot_cli.records.view_markers import MARKER

    prompts, answers = _tfv_prompts(w), ["True.", "False."]
    prompts.append(MARKER.sub("<a kitchen>", prompts[1]))  # a VLM given captions: a prompt of text alone
    got = be.answer_logprobs(prompts, answers)
    for p, row in zip(prompts, got, strict=True):
        text, refs = processor_text(p, be.image_text)
        pics = [load_view(w / "views", *ref, size=int(SIZE)) for ref in refs]
        for ans, lp in zip(answers, row):
            enc = be.processor(text=[text], images=pics or None, return_tensors="pt")
            a = be.tok(ans, add_special_tokens=False)["input_ids"]
            enc["input_ids"] = torch.cat([enc["input_ids"], torch.tensor([a])], 1)
            for k, v in list(enc.items()):  # the other per-token tensors grow by the answer's text tokens
                if k != "input_ids" and v.dim() == 2 and v.shape[1] == enc["input_ids"].shape[1] - len(a):
                    enc[k] = torch.cat([v, torch.full((1, len(a)), int(k == "attention_mask"), dtype=v.dtype)], 1)
            with torch.inference_mode():
                logp = torch.log_softmax(be.model(**enc).logits[0].float(), -1)
            n = enc["input_ids"].shape[1]
            want = sum(float(logp[t - 1, enc["input_ids"][0, t]]) for t in range(n - len(a), n))
            assert math.isclose(lp, want, abs_tol=1e-5), (lp, want)
        assert row[0] != row[1]


def test_sampled_rows_do_not_depend_on_their_batch_and_the_letter_is_constrained(world, trained):
    from navcot_cli.models.decoding.sampling import Sampling, row_seed

    _, w = world
    prompts = [p.replace("Answer True or False.\nOutput: ", "Output: Action:") for p in _tfv_prompts(w)]
    wide = [p for p in prompts for _ in range(2)]
    seeds = [row_seed(3, i) for i in range(len(wide))]
    letters = [["A", "B", "C"]] * len(wide)
    hot = Sampling(1.5, 1.0)

    def texts(be, rows):
        chosen = [wide[r] for r in rows]
        gens = be.generate(chosen, 6, letters=[letters[r] for r in rows], sampling=hot, seeds=[seeds[r] for r in rows])
        return [g.text for g in gens]

    be = _backend(trained, w)
    every = list(range(len(wide)))
    a = texts(be, every)
    assert a == texts(_backend(trained, w, batch_size=1), every)
    assert a[1::2] == texts(be, every[1::2])  # without the other rows
    assert all(t.strip()[:1] in "ABC" for t in a), a
    assert texts(be, every[::-1])[::-1] == a


def test_the_checkpoints_generation_config_does_not_change_greedy(world, trained):
    """transformers fills what our GenerationConfig leaves unset from the checkpoint's: a repetition penalty
    there must not reach greedy decoding (nor the sampler, which reads the same logits)."""
    _, w = world
    be = _backend(trained, w)
    prompts = _tfv_prompts(w)
    before = [g.text for g in be.generate(prompts, 12)]
    be.model.generation_config.repetition_penalty = 5.0
    be.model.generation_config.no_repeat_ngram_size = 1
    assert [g.text for g in be.generate(prompts, 12)] == before
