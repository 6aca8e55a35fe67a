"""`rollout --dry-run` for a vision-language model: the image tokens a view adds, from the config and the
processor files (models/vision_plan.py), equal to what the family's processor puts in a prompt; and the plan
of the real Qwen2.5-VL-7B (its config.json written from the released sizes, nothing downloaded)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")
from typer.testing import CliRunner  # noqa: E402

sys.path.insert(0, str(Path(__file__).parents[1]))
from tiny_vlm import VLM_FAMILIES  # noqa: E402

from navcot_cli.cli import app  # noqa: E402

# Qwen/Qwen2.5-VL-7B-Instruct's config.json: the fields that decide shapes
QWEN25_VL_7B = dict(
    text_config=dict(
        hidden_size=3584,
        intermediate_size=18944,
        num_attention_heads=28,
        num_key_value_heads=4,
        num_hidden_layers=28,
        vocab_size=152064,
        max_position_embeddings=128000,
        rms_norm_eps=1e-6,
        rope_theta=1000000.0,
        tie_word_embeddings=False,
        rope_scaling={"type": "mrope", "mrope_section": [16, 24, 24]},
    ),
    vision_config=dict(
        depth=32,
        hidden_size=1280,
        intermediate_size=3420,
        num_heads=16,
        out_hidden_size=3584,
        patch_size=14,
        spatial_merge_size=2,
        temporal_patch_size=2,
        window_size=112,
        fullatt_block_indexes=[7, 15, 23, 31],
        hidden_act="silu",
    ),
    image_token_id=151655,
    video_token_id=151656,
    vision_start_token_id=151652,
    vision_end_token_id=151653,
    tie_word_embeddings=False,
)


def processor_image_tokens(folder: Path, size: int) -> int:
    """What the family's processor really gives one view of the planned shape: image-token ids in its prompt."""
    from PIL import Image
    from transformers import AutoConfig, AutoProcessor

    from navcot_cli.models.weights.vision_inputs import image_text
    from navcot_cli.models.weights.vision_plan import view_pixels

    processor, config = AutoProcessor.from_pretrained(folder), AutoConfig.from_pretrained(folder)
    h, w = view_pixels(size)
    view = Image.new("RGB", (w, h), (120, 40, 200))
    ids = processor(text=[f"go {image_text(processor, config.model_type)} now"], images=[[view]], return_tensors="pt")
    token = getattr(processor, "image_token_id", None) or processor.tokenizer.convert_tokens_to_ids(
        processor.image_token
    )
    return int((ids["input_ids"][0] == token).sum())


@pytest.mark.parametrize("family", list(VLM_FAMILIES))
def test_image_tokens_per_view_are_what_the_processor_gives(tmp_path, family):
    from transformers import AutoConfig

    from navcot_cli.models.weights.vision_plan import image_tokens_per_view

    folder = VLM_FAMILIES[family](tmp_path / "m", ["go to the kitchen now"])
    config = AutoConfig.from_pretrained(folder)
    counts = []
    for size in (32, 64, 112):  # the tiny Qwens cap a view at 56x56 pixels (max_pixels): 112 is cut down
        planned = image_tokens_per_view(folder, config, size)
        assert planned == processor_image_tokens(folder, size), (family, size)
        counts.append(planned)
    if family.startswith("Qwen"):  # the count follows the view's size, within the folder's max_pixels
        assert counts[0] < counts[1] and counts[2] <= 3136 // 28**2 < (112 // 28) * (84 // 28)


def _plan(*args) -> dict:
    r = CliRunner().invoke(app, ["rollout", "--split", "val_unseen", *args, "--dry-run", "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_qwen25_vl_7b_plan_counts_a_four_view_step(tmp_path):
    from transformers import AutoConfig

    folder = tmp_path / "qwen25vl7b"
    AutoConfig.for_model("qwen2_5_vl", **QWEN25_VL_7B).save_pretrained(folder)  # config.json alone
    common = ("--model", str(folder), "--device", "cuda", "--memory-gb", "80")
    plan = _plan(*common, "--observations", "images", "--image-size", "224")
    print("\n" + json.dumps(plan, indent=1), file=sys.__stderr__)
    assert 8.2e9 < plan["parameters_total"] < 8.4e9  # Qwen2.5-VL-7B is 8.29 B with its vision tower
    assert plan["weights_dtype"] == "bfloat16" and plan["weights_bytes"] == 2 * plan["parameters_total"]
    assert plan["image_tokens_per_view"] == (224 // 28) * (168 // 28) == 48  # 224 x 168, 2x2-merged 14-px patches
    assert plan["views_per_step_assumed"] == 4 and plan["image_tokens_per_step"] == 4 * 48
    assert plan["kv_bytes_per_token"] == 2 * 28 * 4 * 128 * 2  # 56 KiB
    assert plan["tokens_per_row"] == plan["prompt_tokens_assumed"] + 192 + 64
    assert plan["kv_bytes_in_flight"] == plan["batch"] * plan["kv_bytes_per_token"] * plan["tokens_per_row"]
    big = _plan(*common, "--observations", "images", "--image-size", "448")
    assert big["image_tokens_per_view"] == 16 * 12  # 448 x 336
    text = _plan(*common)  # the VLM given captions: no image tokens
    assert text["image_tokens_per_step"] == 0 and text["tokens_per_row"] == text["prompt_tokens_assumed"] + 64
    assert sorted(p.name for p in folder.iterdir()) == ["config.json"]  # the plan wrote nothing


def test_vlm_rollout_batch_is_the_plans_and_out_of_memory_halves_it(tmp_path, monkeypatch, capsys):
    """Without --batch-size a VLM rollout takes the rows its memory holds, the number its --dry-run plan states
    (the plan's memory less the weights, free once they are loaded); on out-of-memory the generate calls get
    half as wide and every row's answer stays what it was."""
    import torch

    from navcot_cli.models.backends import hf_local
    from navcot_cli.models.decoding import hf_generate
    from navcot_cli.models.spec import BackendSpec, build_backend
    from navcot_cli.models.weights import placement
    from navcot_cli.navigation.loop import _suggested_batch
    from navcot_cli.navigation.rollout import RolloutConfig

    folder = VLM_FAMILIES["Qwen2-VL"](tmp_path / "m", ["go to the kitchen now", "turn left at the stairs"])
    views = tmp_path / "views"
    memory_gb = 0.02
    flags = ("--model", str(folder), "--device", "cpu", "--memory-gb", str(memory_gb))
    plan = _plan(*flags, "--observations", "images", "--image-size", "32", "--data-dir", str(tmp_path))
    assert 1 < plan["batch"] < 256  # sized by the budget, not a bound
    twice = _plan(*flags[:-1], str(2 * memory_gb), "--observations", "images", "--image-size", "32")
    assert twice["batch"] > plan["batch"]
    backend = build_backend(BackendSpec("hf", model=folder, device="cpu", views=views, image_size=32)).load()
    weights = sum(p.numel() * p.element_size() for p in backend.model.parameters())
    assert weights == plan["weights_bytes"]
    monkeypatch.setattr(placement, "free_memory_bytes", lambda device: int(memory_gb * 2**30) - weights)
    assert _suggested_batch(backend, RolloutConfig().resolved()) == plan["batch"]

    prompts = ["Input: go to the kitchen now. Output:", "Input: turn left at the stairs. Output:"] * 3
    backend.batch_size = 8
    want = backend.generate(prompts, 5)
    real, widths = hf_generate.generate_from_inputs, []

    def small_device(model, inputs, *a, **k):
        widths.append(len(inputs["input_ids"]))
        if widths[-1] > 2:
            raise torch.OutOfMemoryError("CUDA out of memory (simulated)")
        return real(model, inputs, *a, **k)

    monkeypatch.setattr(hf_generate, "generate_from_inputs", small_device)
    monkeypatch.setattr(hf_local, "_SAID", set())  # a line said once per process: another test may have said it
    assert backend.generate(prompts, 5) == want
    assert widths == [6, 4, 2, 2, 2] and backend.batch_size == 2  # 8 rows asked, 6 given; then 4; then 2 at a time
    assert "at most 2 rows" in capsys.readouterr().err
