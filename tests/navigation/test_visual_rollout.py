"""The visual pipeline end to end on the synthetic world: `navcot data synthetic --views` -> `build-sft
--observations images` -> a tiny random Qwen2-VL trained on those records through its processor -> `rollout
--observations images` -> `score`; every letter decoded under the constraint, a killed rollout rerun to the
same bytes, and the bad inputs one line each with nothing created."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

sys.path.insert(0, str(Path(__file__).parents[1]))
from tiny_vlm import END_TO_END, VLM_FAMILIES  # noqa: E402

from navcot_cli.records import RolloutStep, SFTSample, read_records  # noqa: E402

SIZE = "32"


class _Kill(BaseException):
    """What a SIGKILL leaves: no handler runs, the work file keeps what was written."""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A world with views (its DAP records with images and the END_TO_END family trained on them: `trained`)."""
    from navcot_cli.datasets.synthetic import make_synthetic_world

    root = tmp_path_factory.mktemp("visual")
    world = root / "world"
    make_synthetic_world(world, train_paths=12, val_paths=3, seed=0, views=True)
    return root, world


@pytest.fixture(scope="module")
def trained(run):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft
    from navcot_cli.training.vision_sft import collate_vision, freeze_vision_tower

    root, world = run
    sft = root / "sft.jsonl"
    build_sft(world, sft, BuildSFTConfig(tasks=("dap",), observations="images", image_size=int(SIZE), quiet=True))
    recs = [r for _, r in read_records(sft, SFTSample)]
    base = VLM_FAMILIES[END_TO_END](root / "base", [r.prompt + r.completion for r in recs])
    model = AutoModelForImageTextToText.from_pretrained(base, dtype=torch.float32)
    processor = AutoProcessor.from_pretrained(base)
    freeze_vision_tower(model)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    losses = []
    for step in range(16):
        batch = collate_vision(
            processor, model.config.model_type, recs[4 * step : 4 * step + 4], world / "views", int(SIZE)
        )
        loss = model(**batch).loss
        loss.backward()
        opt.step()
        opt.zero_grad()
        losses.append(loss.item())
    assert sum(losses[-3:]) < 0.3 * sum(losses[:3]), losses
    out = root / "vlm"
    model.save_pretrained(out)
    processor.save_pretrained(out)
    card = json.loads(Path(str(sft) + ".run.json").read_text())
    (out / "run_card.json").write_text(json.dumps({"prompt": card["prompt"]}))  # what finetune carries on
    return out


def _rollout(navcot, world, model, out, *flags):
    return navcot(
        "rollout", "--split", "val_unseen", "--data-dir", world, "--model", model, "--device", "cpu",
        "--mode", "dap", "--observations", "images", "--image-size", SIZE, "--batch-size", "4",
        "--out", out, "--reasoning", Path(str(out) + ".steps.jsonl"), "--limit", "6", "--quiet", *flags,
    )  # fmt: skip


def test_visual_rollout_scores_every_letter_constrained_and_a_kill_reruns_to_the_same_bytes(
    navcot, run, trained, monkeypatch
):
    from navcot_cli.models import hf_vision

    root, world = run
    real, calls, die_after = hf_vision.VisionBackend.generate, [], [None]

    def counted(self, *a, **kw):  # a decoding call; the kill comes at the one after `die_after`
        calls.append(1)
        if die_after[0] is not None and len(calls) > die_after[0]:
            raise _Kill
        return real(self, *a, **kw)

    monkeypatch.setattr(hf_vision.VisionBackend, "generate", counted)
    full = root / "preds.json"
    r = _rollout(navcot, world, trained, full, "--json")
    assert r.code == 0, r.err
    summary = json.loads(r.out or r.err.strip().splitlines()[-1])
    steps = [s for _, s in read_records(Path(str(full) + ".steps.jsonl"), RolloutStep)]
    asked = [s for s in steps if s.resolution != "forced_stop"]
    # every letter was decoded after "Action:", where only the offered letters may come
    assert asked and all(s.resolution in ("parsed", "constrained") for s in asked), summary["resolutions"]
    assert all(s.action in {o.letter for o in s.options} for s in steps)
    assert all("<|view:" in s.prompt for s in asked)  # the model was shown images, not captions
    card = json.loads(Path(str(full) + ".episodes.jsonl.run.json").read_text())["settings"]
    assert card["observations"] == "images" and card["image_size"] == int(SIZE) and "captions_content" not in card
    s = navcot("score", full, "--split", "val_unseen", "--data-dir", world, "--partial", "--json")
    assert s.code == 0, s.err
    assert json.loads(s.out)["episodes"] == 6

    out = root / "killed.json"
    die_after[0], calls[:] = len(calls) - 2, []  # near the end: some episodes are finished, some not
    with pytest.raises(_Kill):
        _rollout(navcot, world, trained, out)
    die_after[0] = None
    assert not out.exists() and Path(str(out) + ".episodes.jsonl").read_text()  # some episodes kept, no predictions
    r = _rollout(navcot, world, trained, out)
    assert r.code == 0, r.err
    assert out.read_bytes() == full.read_bytes()
    assert Path(str(out) + ".steps.jsonl").read_bytes() == Path(str(full) + ".steps.jsonl").read_bytes()


def test_bad_visual_inputs_are_one_line_and_create_nothing(navcot, run, trained, tmp_path):
    from navcot_cli.models.tiny import make_tiny_llama

    root, world = run
    views = tmp_path / "views"
    shutil.copytree(world / "views", views)
    for scan in views.iterdir():  # one view gone in every scan, so in those of the episodes too
        sorted(scan.rglob("*.png"))[0].unlink()
    llama = make_tiny_llama(tmp_path / "llama", ["walk to the kitchen"], vocab_size=300, hidden_size=16, num_layers=1)
    cases = {
        "view image missing": (trained, ["--views", views]),
        "needs a vision-language model": (llama, []),
        "--observations images in training, captions here": (trained, ["--observations", "captions"]),
        "decodes greedily": (trained, ["--temperature", "0.5"]),
        "not offered for a vision-language model": (trained, ["--observations", "captions", "--temperature", "0.5"]),
    }
    for i, (what, (model, flags)) in enumerate(cases.items()):
        out = tmp_path / f"bad{i}.json"
        r = _rollout(navcot, world, model, out, *flags)
        assert r.code == 1 and what in r.err and r.err.strip().count("\n") == 0, (what, r.err)
        assert r.err.startswith("Error: ")
        assert list(tmp_path.glob(f"bad{i}*")) == [], what
