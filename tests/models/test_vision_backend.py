"""Local vision-language models behind `--backend hf`: every family of the table of docs/guide/visual-observations.md
is built here as a tiny random checkpoint offline (`tests/tiny_vlm.py`) and must load by its config, see the
pixels, decode batched exactly as one prompt at a time, keep the letter after "Action:" among the offered
letters with each row ending at its `Action: X`, and train through its processor (loss falls)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

sys.path.insert(0, str(Path(__file__).parents[1]))
from tiny_vlm import END_TO_END, EXPORTED, LLAMA_CPP_SERVED, VLM_FAMILIES  # noqa: E402

from navcot_cli.datasets.synthetic import make_synthetic_world  # noqa: E402
from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.models import BackendSpec, build_backend  # noqa: E402
from navcot_cli.models.backends.hf_vision import VisionBackend  # noqa: E402
from navcot_cli.records import SFTSample  # noqa: E402
from navcot_cli.training.build_sft import BuildSFTConfig, build_sft  # noqa: E402


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A world with views and its DAP records shown as images (32-pixel views)."""
    root = tmp_path_factory.mktemp("vision")
    make_synthetic_world(root / "world", train_paths=6, val_paths=2, seed=2, views=True)
    out = root / "sft.jsonl"
    cfg = BuildSFTConfig(tasks=("dap",), observations="images", image_size=32, quiet=True)
    build_sft(root / "world", out, cfg)
    from navcot_cli.records import read_records

    return root / "world", [r for _, r in read_records(out, SFTSample)]


@pytest.fixture(scope="module")
def families(world, tmp_path_factory):
    _, recs = world
    root = tmp_path_factory.mktemp("vlms")
    return {name: make(root / name, [r.prompt + r.completion for r in recs]) for name, make in VLM_FAMILIES.items()}


def _backend(folder, world_dir, **kw) -> VisionBackend:
    spec = BackendSpec("hf", model=str(folder), device="cpu", views=world_dir / "views", image_size=32, **kw)
    lm = build_backend(spec)
    assert isinstance(lm.load(), VisionBackend)
    return lm


@pytest.mark.parametrize("family", list(VLM_FAMILIES))
def test_family_decodes_batched_as_alone_with_the_letter_constrained(family, families, world):
    world_dir, recs = world
    lm = _backend(families[family], world_dir, batch_size=3)
    settings = lm.settings  # known before the model loaded: what the rollout's run card records
    prompts = [r.prompt + "Action:" for r in recs[:5]]
    letters = [list(r.letters) for r in recs[:5]]
    batched = lm.generate(prompts, 4, letters=letters)
    assert lm.settings == settings == lm.load().settings
    alone = [lm.generate([p], 4, letters=[ls])[0] for p, ls in zip(prompts, letters)]
    assert batched == alone  # left padding and the image tensors of other rows change no answer
    for g, ls in zip(batched, letters):
        assert g.text.strip(" .") in ls  # the constrained letter, and the row ended there
    assert any(g.constrained for g in batched)  # the mask did the choosing (a random model rarely picks a letter)
    assert lm.pick_letter(prompts, letters) == [g.text.strip(" .") for g in batched]
    free = lm.generate([r.prompt for r in recs[:3]], 6)
    assert all(isinstance(g.text, str) and not g.constrained for g in free)


@pytest.mark.parametrize("family", list(VLM_FAMILIES))
def test_the_model_sees_the_pixels(family, families, world):
    """The same prompt with another view in a marker's place gives other logits: the image reached the model."""
    world_dir, recs = world
    lm = _backend(families[family], world_dir).load()
    rec = next(r for r in recs if len(r.images) >= 2)
    a, b = rec.images[0], rec.images[1]
    mark = lambda v: f"<|view:{v.scan}/{v.viewpoint}/{v.view}|>"  # noqa: E731
    swapped = rec.prompt.replace(mark(a), "\0").replace(mark(b), mark(a)).replace("\0", mark(b))
    logits = lm._decode([rec.prompt + "Action:", swapped + "Action:", rec.prompt + "Action:"], 0, None).last_logits
    assert torch.allclose(logits[0], logits[2], atol=1e-4)  # the same prompt in another row: the same
    assert (logits[0] - logits[1]).abs().max() > 100 * (logits[0] - logits[2]).abs().max() + 1e-3


@pytest.mark.parametrize("family", list(VLM_FAMILIES))
def test_trains_through_its_processor_with_the_vision_tower_frozen(family, families, world):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    from navcot_cli.models.weights.vision_inputs import collate_vision
    from navcot_cli.training.vision_sft import freeze_vision_tower

    world_dir, recs = world
    folder = families[family]
    model = AutoModelForImageTextToText.from_pretrained(folder, dtype=torch.float32)
    processor = AutoProcessor.from_pretrained(folder)
    assert freeze_vision_tower(model) > 0
    tower = {n: p.detach().clone() for n, p in model.named_parameters() if not p.requires_grad}
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    losses = []
    for step in range(8):
        batch = collate_vision(
            processor, model.config.model_type, recs[step * 3 : step * 3 + 3], world_dir / "views", 32
        )
        assert (
            (batch["labels"] != -100).sum()
            == sum(  # the completion and eos only
                len(processor.tokenizer(r.completion, add_special_tokens=False)["input_ids"]) + 1
                for r in recs[step * 3 : step * 3 + 3]
            )
        )
        loss = model(**batch).loss
        loss.backward()
        opt.step()
        opt.zero_grad()
        losses.append(loss.item())
    assert sum(losses[-2:]) < 0.6 * sum(losses[:2]), losses
    assert all(torch.equal(p, tower[n]) for n, p in model.named_parameters() if n in tower)


def test_a_text_only_model_given_images_is_refused_before_it_loads(tmp_path, world):
    from navcot_cli.models.weights.tiny import make_tiny_llama

    world_dir, recs = world
    llama = make_tiny_llama(tmp_path / "llama", [recs[0].prompt], vocab_size=300, hidden_size=16, num_layers=1)
    with pytest.raises(NavcotError, match="needs a vision-language model: .* is text-only"):
        BackendSpec("hf", model=str(llama), device="cpu", views=world_dir / "views")
    with pytest.raises(NavcotError, match="needs --api chat"):  # a server takes images as chat parts only
        BackendSpec("openai", base_url="http://127.0.0.1:9/v1", views=world_dir / "views")


def readme_vision_table() -> dict[str, list[str]]:
    import re

    text = (Path(__file__).resolve().parents[2] / "docs" / "guide" / "visual-observations.md").read_text()
    table = text.split("<!-- vision-family-table -->")[1].strip().split("\n\n")[0]  # up to the first blank line
    rows = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line.strip().strip("|"))]
        rows[cells[0]] = cells[1:]
    return rows


def test_readme_vision_table_says_what_these_tests_show(families):
    """Every family of the table is built above and passes each test of this file (a failing one fails the
    suite); its model_type and image text are the checkpoint's own; trains: the methods
    tests/training/test_finetune_vision.py runs on every family; end to end: the rollout test's families; sampled and
    verified: tests/navigation/test_visual_sampling.py's (the same); export: the cases
    tests/training/test_export_vision.py exports and rolls out to the run's bytes; llama.cpp server: the family
    tests/models/test_servers_vision.py serves."""
    import json

    from transformers import AutoProcessor

    from navcot_cli.models.weights.vision_inputs import image_text
    from navcot_cli.models.weights.vision_methods import VISION_METHODS

    want = {}
    for name, folder in families.items():
        kind = json.loads((folder / "config.json").read_text())["model_type"]
        shown = image_text(AutoProcessor.from_pretrained(folder), kind)
        trains = ", ".join(VISION_METHODS)  # each one a case of tests/training/test_finetune_vision.py
        exports = ", ".join(m + (" +projector" if p else "") for f, m, p in EXPORTED if f == name) or "-"
        e2e = "yes" if name in END_TO_END else "-"  # also tests/navigation/test_visual_sampling.py's families
        served = "yes" if name in LLAMA_CPP_SERVED else "-"
        want[name] = [kind, f"`{shown}`", "yes", "yes", "yes", trains, e2e, e2e, exports, served]
    assert readme_vision_table() == want
