"""`navcot finetune` on a vision-language model: each family of the table of docs/guide/visual-observations.md trains
with each method (bias, lora, full) on build-sft image records through its processor, the language model only
(the vision tower and the projector unchanged, unless --train-projector), and the saved run loads back through
rollout's backend as the model it trained; a killed run resumes to the same bytes, and a changed view or image
size is another run."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

sys.path.insert(0, str(Path(__file__).parents[1]))
from tiny_vlm import VLM_FAMILIES  # noqa: E402

from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.models.weights.peft_methods import MethodConfig  # noqa: E402
from navcot_cli.models.weights.plan import finetune_plan  # noqa: E402
from navcot_cli.models.weights.vision_methods import PROJECTORS, VISION_METHODS, VISION_TOWERS, is_vision_part  # noqa: E402
from navcot_cli.records import SFTSample, read_records  # noqa: E402
from navcot_cli.training.finetune import FinetuneConfig, finetune  # noqa: E402

SIZE = 32


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A world with views, its DAP records shown as images (SFT file and run card) and every tiny family."""
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    root = tmp_path_factory.mktemp("vlm_ft")
    make_synthetic_world(root / "world", train_paths=4, val_paths=2, seed=3, views=True)
    sft = root / "sft.jsonl"
    build_sft(root / "world", sft, BuildSFTConfig(tasks=("dap",), observations="images", image_size=SIZE, quiet=True))
    recs = [r for _, r in read_records(sft, SFTSample)]
    texts = [r.prompt + r.completion for r in recs]
    bases = {name: make(root / name, texts) for name, make in VLM_FAMILIES.items()}
    return root, sft, recs, bases


def _config(base, out, sft, method="bias", **kw) -> FinetuneConfig:
    kw = {"max_steps": 4, "global_batch": 4, "micro_batch": 2, "lr": 2e-2, "warmup_frac": 0.0, **kw}
    return FinetuneConfig(
        model=str(base),
        out=str(out),
        train=str(sft),
        method=MethodConfig(method=method),
        quiet=True,
        device="cpu",
        **kw,
    )


def _loss(model, processor, recs, views) -> float:
    from navcot_cli.models.weights.vision_inputs import collate_vision

    with torch.no_grad():
        return model(**collate_vision(processor, model.config.model_type, recs, views, SIZE)).loss.item()


def _state(model) -> dict:
    return {n: p.detach().clone() for n, p in model.named_parameters()}


@pytest.mark.parametrize("method", VISION_METHODS)
@pytest.mark.parametrize("family", list(VLM_FAMILIES))
def test_family_trains_with_method_on_the_language_model_and_loads_back(family, method, world, tmp_path):
    from navcot_cli.models import BackendSpec, build_backend

    root, sft, recs, bases = world
    views = root / "world" / "views"
    card = finetune(_config(bases[family], tmp_path / "run", sft, method))
    assert card["vision"]["observations"] == "images" and card["vision"]["image_size"] == SIZE
    plan = finetune_plan(str(bases[family]), MethodConfig(method=method), device="cpu")  # --dry-run's numbers
    assert (plan["trainable"], plan["parameters_total"]) == (
        card["parameters"]["trainable"],
        card["parameters"]["total"],
    )
    assert plan["frozen"] == card["vision"]["frozen"] == "the vision tower and the projector"
    assert card["prompt"]["observations"] == "images" and card["vision"]["views"] == str(views.resolve())
    args = (
        {"model": tmp_path / "run" / "model"}
        if method == "full"
        else {"model": bases[family], "adapter": tmp_path / "run"}
    )
    base = build_backend(BackendSpec("hf", model=bases[family], device="cpu", views=views, image_size=SIZE)).load()
    trained = build_backend(BackendSpec("hf", device="cpu", views=views, image_size=SIZE, **args)).load()
    before, after = _state(base.model), _state(trained.model)
    frozen = [n for n in before if is_vision_part(n)]
    assert frozen and all(torch.equal(before[n], after[n]) for n in frozen)  # tower and projector as they were
    assert any(not torch.equal(before[n], after[n]) for n in before if n in after and n not in frozen)
    # what the run saved is what it trained: its loss on the records it saw is below the base's
    batch = recs[:8]
    assert _loss(trained.model, trained.processor, batch, views) < _loss(base.model, base.processor, batch, views)


def test_train_projector_trains_the_projector_and_never_the_tower(world, tmp_path):
    from transformers import AutoModelForImageTextToText

    root, sft, _, bases = world
    finetune(_config(bases["LLaVA"], tmp_path / "run", sft, "full", train_projector=True))
    before = _state(AutoModelForImageTextToText.from_pretrained(bases["LLaVA"]))
    after = _state(AutoModelForImageTextToText.from_pretrained(tmp_path / "run" / "model"))
    in_part = lambda parts: [n for n in before if any(f".{p}." in f".{n}." for p in parts)]  # noqa: E731
    assert all(torch.equal(before[n], after[n]) for n in in_part(VISION_TOWERS))
    assert any(not torch.equal(before[n], after[n]) for n in in_part(PROJECTORS))
    card = json.loads((tmp_path / "run" / "run_card.json").read_text())
    assert card["vision"]["train_projector"] and card["vision"]["frozen"] == "the vision tower"
    plan = finetune_plan(str(bases["LLaVA"]), MethodConfig(method="full"), device="cpu", train_projector=True)
    assert plan["trainable"] == card["parameters"]["trainable"] and plan["frozen"] == "the vision tower"


class _Kill(BaseException):
    """What a SIGKILL leaves: no handler runs."""


def test_a_killed_vlm_run_resumes_to_the_same_bytes_and_other_views_are_another_run(world, tmp_path, monkeypatch):
    from navcot_cli.training import finetune as ft

    root, sft, _, bases = world
    base = bases["Qwen2-VL"]
    whole = finetune(_config(base, tmp_path / "whole", sft, "lora", max_steps=6, save_every=2))
    real, calls = ft._optimizer_step, []

    def dies_at_step_5(cfg, acc, data, model, optimizer, step):
        calls.append(step)
        if step == 4:
            raise _Kill
        return real(cfg, acc, data, model, optimizer, step)

    monkeypatch.setattr(ft, "_optimizer_step", dies_at_step_5)
    with pytest.raises(_Kill):
        finetune(_config(base, tmp_path / "cut", sft, "lora", max_steps=6, save_every=2))
    monkeypatch.setattr(ft, "_optimizer_step", real)
    resumed = finetune(_config(base, tmp_path / "cut", sft, "lora", max_steps=6, save_every=2, resume=True))
    assert resumed["training"]["resumed_from"] == 4 and resumed["history"] == whole["history"]
    saved = "adapter/adapter_model.safetensors"
    assert (tmp_path / "cut" / saved).read_bytes() == (tmp_path / "whole" / saved).read_bytes()

    # the same records at another size, or with one view redrawn, are another run: --resume refuses them
    with pytest.raises(NavcotError, match="other settings .*image_size"):
        finetune(_config(base, tmp_path / "whole", sft, "lora", max_steps=6, save_every=2, resume=True, image_size=28))
    views = tmp_path / "views"
    shutil.copytree(root / "world" / "views", views)
    shown = next(iter(json.loads(sft.read_text().splitlines()[0])["images"]))
    png = views / shown["scan"] / shown["viewpoint"] / f"{shown['view']}.png"
    png.write_bytes(next(p for p in views.rglob("*.png") if p != png).read_bytes())
    with pytest.raises(NavcotError, match="other settings .*views_sha256"):
        finetune(
            _config(base, tmp_path / "whole", sft, "lora", max_steps=6, save_every=2, resume=True, views=str(views))
        )


def test_captions_records_train_a_vlm_as_text_and_image_records_refuse_a_text_model(world, tmp_path):
    from navcot_cli.models.weights.tiny import make_tiny_llama
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    root, sft, recs, bases = world
    captions = tmp_path / "captions.jsonl"
    build_sft(root / "world", captions, BuildSFTConfig(tasks=("dap",), quiet=True))
    card = finetune(_config(bases["Idefics3"], tmp_path / "run", captions, max_steps=2))
    assert card["vision"]["observations"] == "captions" and card["vision"]["views"] is None
    assert "observations" not in card["prompt"]  # a captions run: rollout --observations images is refused
    llama = make_tiny_llama(tmp_path / "llama", [recs[0].prompt], vocab_size=300, hidden_size=16, num_layers=1)
    with pytest.raises(NavcotError, match=r"shows view images .* is text-only"):
        finetune(_config(llama, tmp_path / "text", sft))
    assert not (tmp_path / "text").exists()


@pytest.mark.parametrize("family", ["Qwen2-VL", "Idefics3"])
def test_eval_scores_a_vlm_run_as_rollout_answers_and_training_collates(family, world, tmp_path):
    """finetune --eval on a VLM: the loss is the trained model's on the eval records through the processor, and
    each raw answer is what the saved run writes at rollout for the same prompt and views."""
    from navcot_cli.models import BackendSpec, build_backend

    root, sft, recs, bases = world
    views = root / "world" / "views"
    held = tmp_path / "held.jsonl"
    held.write_text("".join(sft.read_text().splitlines(keepends=True)[:6]))
    card = finetune(_config(bases[family], tmp_path / "run", sft, "full", eval=str(held), gen_tokens=12))
    m = card["metrics"]
    assert m["eval_examples"] == 6 and 0 <= m["action_acc"] <= 1 and m["action_examples"] == 6
    trained = build_backend(
        BackendSpec("hf", model=tmp_path / "run" / "model", device="cpu", views=views, image_size=SIZE)
    )
    trained = trained.load()
    assert m["eval_loss"] == pytest.approx(_loss(trained.model, trained.processor, recs[:6], views), rel=1e-4)
    by_id = {r.id: r for r in recs[:6]}
    outputs = [s["output"] for s in m["samples"]]
    assert outputs == [g.text for g in trained.generate([by_id[s["id"]].prompt for s in m["samples"]], 12)]


def test_measuring_the_records_shows_a_progress_bar(world, tmp_path, capsys):
    """Issue 39: every image record goes through the processor before the first step; at --image-size 4096 that
    took minutes in silence. It has its own bar now (and --quiet still hides it)."""
    from dataclasses import replace

    from navcot_cli.training.finetune import finetune

    root, sft, _, bases = world
    base = bases["Qwen2-VL"]
    finetune(replace(_config(base, tmp_path / "loud", sft, max_steps=1), quiet=False))
    assert "measuring the records with their images" in capsys.readouterr().err
    finetune(_config(base, tmp_path / "quiet", sft, max_steps=1))
    assert "measuring the records" not in capsys.readouterr().err
