"""The visual pipeline end to end on the synthetic world, for two VLM families (`tiny_vlm.END_TO_END`):
`navcot data synthetic --views` -> `build-sft --observations images` -> `navcot finetune` of a tiny random VLM
on those records (its loss falls) -> `rollout --observations images` -> `score` -> `report`; every letter
decoded under the constraint, a killed rollout rerun to the same bytes, and the bad inputs one line each with
nothing created."""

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
    """A world with views, and its DAP records shown as images (build-sft's Python call: the CLI's is below)."""
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    root = tmp_path_factory.mktemp("visual")
    world = root / "world"
    make_synthetic_world(world, train_paths=12, val_paths=3, seed=0, views=True)
    build_sft(
        world, root / "sft.jsonl", BuildSFTConfig(tasks=("dap",), observations="images", image_size=32, quiet=True)
    )
    return root, world


@pytest.fixture(scope="module")
def trained(run):
    """A Qwen2-VL finetuned briefly on the image records (the bad-input cases need a VLM run's card)."""
    from dataclasses import replace

    from navcot_cli.models.weights.peft_methods import MethodConfig
    from navcot_cli.training.finetune import FinetuneConfig, finetune

    root, _ = run
    sft = root / "sft.jsonl"
    base = VLM_FAMILIES["Qwen2-VL"](
        root / "qwen_base", [r.prompt + r.completion for _, r in read_records(sft, SFTSample)]
    )
    out = root / "qwen_run"
    cfg = FinetuneConfig(
        model=str(base), out=str(out), train=str(sft), method=MethodConfig("full"), max_steps=2, global_batch=4
    )
    finetune(replace(cfg, quiet=True, device="cpu"))
    return out / "model"


def _finetune(navcot, base, sft, out):
    r = navcot(
        "finetune", "--model", base, "--train", sft, "--method", "full", "--max-steps", "16", "--global-batch", "4",
        "--lr", "1e-2", "--warmup-frac", "0", "--device", "cpu", "--out", out, "--quiet", "--json",
    )  # fmt: skip
    assert r.code == 0, r.err
    return json.loads((out / "run_card.json").read_text())


def _rollout(navcot, world, model, out, *flags):
    return navcot(
        "rollout", "--split", "val_unseen", "--data-dir", world, "--model", model, "--device", "cpu",
        "--mode", "dap", "--observations", "images", "--image-size", SIZE, "--batch-size", "4",
        "--out", out, "--reasoning", Path(str(out) + ".steps.jsonl"), "--limit", "6", "--quiet", *flags,
    )  # fmt: skip


@pytest.mark.parametrize("family", END_TO_END)
def test_visual_pipeline_trains_then_scores_every_letter_constrained_and_a_kill_reruns_to_the_same_bytes(
    navcot, run, family, tmp_path, monkeypatch
):
    from navcot_cli.models.backends import hf_vision

    root, world = run
    sft = tmp_path / "sft.jsonl"
    r = navcot("build-sft", "--data-dir", world, "--tasks", "dap", "--observations", "images", "--image-size", SIZE,
               "--out", sft, "--quiet")  # fmt: skip
    assert r.code == 0, r.err
    recs = [rec for _, rec in read_records(sft, SFTSample)]
    assert recs and all(rec.images for rec in recs)
    base = VLM_FAMILIES[family](tmp_path / "base", [rec.prompt + rec.completion for rec in recs])
    card = _finetune(navcot, base, sft, tmp_path / "ft")
    losses = [h["loss"] for h in card["history"]]
    assert sum(losses[-3:]) < 0.5 * sum(losses[:3]), losses  # it learnt the records through its processor
    print(f"\n{family} finetune loss: {' '.join(f'{x:.2f}' for x in losses)}", file=sys.__stderr__)
    assert card["vision"]["observations"] == "images" and card["prompt"]["image_size"] == int(SIZE)
    trained = tmp_path / "ft" / "model"

    real, calls, die_after = hf_vision.VisionBackend.generate, [], [None]

    def counted(self, *a, **kw):  # a decoding call; the kill comes at the one after `die_after`
        calls.append(1)
        if die_after[0] is not None and len(calls) > die_after[0]:
            raise _Kill
        return real(self, *a, **kw)

    monkeypatch.setattr(hf_vision.VisionBackend, "generate", counted)
    full = root / f"preds_{family}.json"
    r = _rollout(navcot, world, trained, full, "--json")
    assert r.code == 0, r.err
    summary = json.loads(r.out or r.err.strip().splitlines()[-1])
    steps = [s for _, s in read_records(Path(str(full) + ".steps.jsonl"), RolloutStep)]
    asked = [s for s in steps if s.resolution != "forced_stop"]
    # every letter was decoded after "Action:", where only the offered letters may come
    assert asked and all(s.resolution in ("parsed", "constrained") for s in asked), summary["resolutions"]
    assert all(s.action in {o.letter for o in s.options} for s in steps)
    assert all("<|view:" in s.prompt for s in asked)  # the model was shown images, not captions
    settings = json.loads(Path(str(full) + ".episodes.jsonl.run.json").read_text())["settings"]
    assert settings["observations"] == "images" and settings["image_size"] == int(SIZE)
    assert "captions_content" not in settings
    s = navcot("score", full, "--split", "val_unseen", "--data-dir", world, "--partial", "--json")
    assert s.code == 0, s.err
    assert json.loads(s.out)["episodes"] == 6
    report = tmp_path / "report"
    rep = navcot("report", full, "--reasoning", Path(str(full) + ".steps.jsonl"), "--split", "val_unseen",
                 "--data-dir", world, "--out", report, "--quiet")  # fmt: skip
    assert rep.code == 0, rep.err
    page = (report / "report.html").read_text()
    assert asked[0].instr_id in page
    _assert_one_image_per_option(page, steps)

    out = root / f"killed_{family}.json"
    assert len(calls) >= 2  # the kill below comes after a call that finished some episodes
    die_after[0], calls[:] = max(1, len(calls) - 2), []  # near the end: some episodes are finished, some not
    with pytest.raises(_Kill):
        _rollout(navcot, world, trained, out)
    die_after[0] = None
    assert not out.exists() and Path(str(out) + ".episodes.jsonl").read_text()  # some episodes kept, no predictions
    r = _rollout(navcot, world, trained, out)
    assert r.code == 0, r.err
    assert out.read_bytes() == full.read_bytes()
    assert Path(str(out) + ".steps.jsonl").read_bytes() == Path(str(full) + ".steps.jsonl").read_bytes()


def _assert_one_image_per_option(page: str, steps: list) -> None:
    """Each step card shows, in its options, the view image of every option that leads somewhere (stop has
    none): the views the step's prompt showed, in order, each a PNG at the rollout's --image-size."""
    import base64
    import io
    import re

    from PIL import Image

    from navcot_cli.records.view_markers import prompt_views

    by_step = {(s.instr_id, s.step): s for s in steps}
    cards = 0
    for section in page.split('<section class="episode"')[1:]:
        instr_id = re.search(r"<h3>([^ <]+) ", section).group(1)
        for k, card in enumerate(section.split('<li class="step')[1:]):
            options = re.search(r'<ul class="options">(.*?)</ul>', card, re.S).group(1)
            shown = re.findall(
                r'<img class="view" alt="view ([^"]+)"[^>]* src="data:image/png;base64,([^"]+)"', options
            )
            step = by_step[(instr_id, k)]
            want = [f"{sc}/{vp}/{v}" for sc, vp, v in prompt_views(step.prompt or "")]
            assert [name for name, _ in shown] == want
            moves = sum(o.viewpoint is not None for o in step.options) if step.prompt is not None else 0
            assert len(want) == moves  # one per option but stop (none for a stop forced at the step limit)
            assert options.count("<li") == len(step.options)
            assert all(max(Image.open(io.BytesIO(base64.b64decode(png))).size) == int(SIZE) for _, png in shown)
            cards += 1
    assert cards == len(steps)


def test_bad_visual_inputs_are_one_line_and_create_nothing(navcot, run, trained, tmp_path):
    from navcot_cli.models.weights.tiny import make_tiny_llama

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
        "needs --mode navcot, dap or zero-shot (not llm-clip)": (trained, ["--mode", "llm-clip"]),
        "a separate vision verifier is not offered yet": (
            trained,
            ["--temperature", "0.5", "--select", "verify", "--verifier-model", trained],
        ),
    }
    for i, (what, (model, flags)) in enumerate(cases.items()):
        out = tmp_path / f"bad{i}.json"
        r = _rollout(navcot, world, model, out, *flags)
        assert r.code == 1 and what in r.err and r.err.strip().count("\n") == 0, (what, r.err)
        assert r.err.startswith("Error: ")
        assert list(tmp_path.glob(f"bad{i}*")) == [], what


def test_a_visual_rollout_is_not_resumed_after_its_view_images_changed(navcot, run, trained, tmp_path):
    """Issue 39: the fingerprint held the views folder's path, not its images: a rollout whose views were all
    replaced resumed and mixed two sets of pictures in one predictions file (changed captions were refused)."""
    import shutil

    from PIL import Image

    _, world = run
    copy = tmp_path / "world"
    shutil.copytree(world, copy)
    out = tmp_path / "p.json"
    assert _rollout(navcot, copy, trained, out, "--limit", "2").code == 0
    assert _rollout(navcot, copy, trained, out, "--limit", "2").code == 0  # the same images: resumed
    settings = json.loads(Path(str(out) + ".episodes.jsonl.run.json").read_text())["settings"]
    assert settings["views_content"].startswith("sha256:")
    from navcot_cli.env.views import view_path
    from navcot_cli.records.view_markers import prompt_views

    first = next(s for _, s in read_records(Path(str(out) + ".steps.jsonl"), RolloutStep) if s.prompt)
    view = view_path(copy / "views", *prompt_views(first.prompt)[0])  # a picture the agent was shown
    Image.new("RGB", Image.open(view).size, (1, 2, 3)).save(view)  # changed: same name, same size in pixels
    r = _rollout(navcot, copy, trained, out, "--limit", "2")
    assert r.code != 0 and "views_content" in r.err and "made with other settings" in r.err, r.err
