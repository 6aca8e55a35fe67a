"""`rollout --dry-run` for a vision-language model: the image tokens each option's view adds to a step.

A view reaches the model with its longer side `--image-size` (`env.views.load_view`), so a 4:3 view (the
simulator's 640x480 views, the synthetic world's 64x48) is `image_size` x round(image_size * 3/4). How many
tokens the processor expands it to depends on the family; each rule is transformers' own
(`_get_num_multimodal_tokens` of the family's processor), fed by the model folder's processor files where it
has them, else the defaults the family's processor class has:
- Qwen2-VL / Qwen2.5-VL: the image is resized to multiples of patch_size x spatial_merge_size (28 px) within
  [min_pixels, max_pixels] (`smart_resize`), one token per merged 2x2 patch: 224 x 168 -> 8 x 6 = 48 tokens;
- LLaVA(-1.5): the CLIP tower's crop, whatever the view's size: (336/14)^2 = 576 (+1 for the CLS token the
  processor counts, -1 again under `vision_feature_select_strategy` "default");
- Idefics3 / SmolVLM: image_seq_len tokens per crop, one crop more than the image's split into tiles;
- Gemma-3: `mm_tokens_per_image` (256), whatever the view's size.
Another family's count is unknown: the plan says so and adds none.

The plan is the text plan's keys (`plan.rollout_plan`) with the step's images in `tokens_per_row`: the
prompt assumed (text), VIEWS_PER_STEP views' image tokens, and the new tokens (transformers' `generate`,
no drafts). The batch is what the backend runs (`--batch-size`, else `vision_rows`: the rows a memory budget
holds, as the backend sizes them) and the prefix cache is off (`hf_vision`'s docstring says why).
"""

from __future__ import annotations

from pathlib import Path

from .memory import decode_budget, decode_rows
from .placement import BYTES, kv_bytes_per_token

VIEWS_PER_STEP = 4  # options shown with a view in the planned step (R2R's viewpoints have ~4 neighbours)


def view_pixels(image_size: int) -> tuple[int, int]:
    """(height, width) of a 4:3 view resized as load_view resizes it: its longer side `image_size`."""
    return max(1, round(image_size * 3 / 4)), image_size


def _json(path: Path, name: str) -> dict:
    """A JSON file of the model folder ({} where it has none); a corrupt one is one line (`load_json`)."""
    from ...files.reads import load_json

    f = path / name
    obj = load_json(f) if f.is_file() else {}
    return obj if isinstance(obj, dict) else {}


def _image_settings(path: Path) -> dict:
    """The folder's image-processor settings: preprocessor_config.json (released checkpoints), else the
    `image_processor` that transformers >= 5 nests in processor_config.json; {} for a config alone."""
    return _json(path, "preprocessor_config.json") or _json(path, "processor_config.json").get("image_processor", {})


def _image_processor(path: Path, default_class: str, **defaults):
    """The folder's image processor, else the family's class with `defaults` (a folder holding config.json alone)."""
    import transformers

    settings = dict(_image_settings(path))
    cls = getattr(transformers, settings.pop("image_processor_type", default_class), None)
    settings.pop("processor_class", None)
    return (cls or getattr(transformers, default_class))(**{**defaults, **settings})


def image_tokens_per_view(path: Path, config, image_size: int) -> int | None:
    """Image tokens the processor gives one view at `image_size` (None: a family this does not know)."""
    h, w = view_pixels(image_size)
    kind, vision = config.model_type, getattr(config, "vision_config", None)
    processor = _json(path, "processor_config.json")  # the processor's own settings, beside its tokenizer's
    if kind in ("qwen2_vl", "qwen2_5_vl"):
        merge = vision.spatial_merge_size
        images = _image_processor(path, "Qwen2VLImageProcessor", patch_size=vision.patch_size, merge_size=merge)
        return images.get_number_of_image_patches(h, w) // merge**2
    if kind == "llava":
        crop = _image_settings(path).get("crop_size") or {}
        side_h, side_w = crop.get("height", vision.image_size), crop.get("width", vision.image_size)
        n = (side_h // vision.patch_size) * (side_w // vision.patch_size) + processor.get(
            "num_additional_image_tokens", 1
        )
        strategy = processor.get("vision_feature_select_strategy", config.vision_feature_select_strategy)
        return n - 1 if strategy == "default" else n
    if kind in ("idefics3", "smolvlm"):
        images = _image_processor(path, "Idefics3ImageProcessor")
        _, rows, cols = images.get_number_of_image_patches(h, w)
        per_crop = (vision.image_size // vision.patch_size) ** 2 // config.scale_factor**2
        return processor.get("image_seq_len", per_crop) * (rows * cols + 1)
    if kind == "gemma3":
        return processor.get("image_seq_length", config.mm_tokens_per_image)
    return None


def vision_rows(config, dtype: str, free_bytes: float, longest: int, max_new_tokens: int, cap: int | None) -> int:
    """Rows per generate call (and episodes in flight) of a VLM rollout: `cap` (--batch-size), else the rows whose
    key/value cache and prefill activations fit 0.85 (the text backend's memory_fraction) of `free_bytes`;
    `longest`: a row's prompt tokens with its views' image tokens. One formula for the run and its plan."""
    if cap:
        return cap
    return decode_rows(config, dtype, decode_budget(free_bytes, 0.85, 0), longest, max_new_tokens, 0)


def step_image_tokens(path: Path, config, image_size: int | None) -> int:
    """Image tokens of a planned step's VIEWS_PER_STEP views (0 for captions or a family whose rule is unknown)."""
    return VIEWS_PER_STEP * (image_tokens_per_view(path, config, image_size) or 0) if image_size else 0


def vision_rollout_plan(path: Path, config, net, dev: str, dtype: str, plan: dict) -> dict:
    """The plan of a VLM rollout: `plan` holds the text plan's settings (model, prompt_tokens_assumed,
    max_new_tokens, image_size (None: captions), batch_size, memory_bytes)."""
    size, prompt, new = plan.pop("image_size"), plan.pop("prompt_tokens_assumed"), plan.pop("max_new_tokens")
    per_view = image_tokens_per_view(path, config, size) if size else 0
    views = VIEWS_PER_STEP if size else 0
    images = views * (per_view or 0)  # step_image_tokens, from the count already read
    total = sum(p.numel() for p in net.parameters())
    kv = kv_bytes_per_token(config, dtype)
    tokens = prompt + images + new
    # the backend's own sizing: what the weights leave of the memory once they are loaded
    free = max(0, plan["memory_bytes"] - total * BYTES[dtype])
    batch = vision_rows(config, dtype, free, prompt + images, new, plan.pop("batch_size"))
    h, w = view_pixels(size) if size else (0, 0)
    return {
        "model": plan["model"],
        "model_type": config.model_type,
        "device": dev,
        "weights_dtype": dtype,
        "parameters_total": total,
        "weights_bytes": total * BYTES[dtype],
        "view_pixels": f"{w}x{h} (a 4:3 view, --image-size {size})" if size else "none (captions)",
        "image_tokens_per_view": per_view if per_view is not None else f"unknown for {config.model_type}",
        "views_per_step_assumed": views,
        "image_tokens_per_step": images,
        "kv_bytes_per_token": kv,
        "tokens_per_row": tokens,
        "tokens_per_row_is": f"{prompt} prompt text (assumed) + {views} views x {per_view or 0} image tokens + "
        f"{new} new: the key/value cache one episode holds",
        "kv_bytes_per_row": kv * tokens,
        "prefix_cache_bytes": 0,
        "memory_bytes": plan["memory_bytes"],
        "batch": batch,
        "kv_bytes_in_flight": batch * kv * tokens,
        "decoding": "generate (transformers', a vision-language model)",
        "prompt_tokens_assumed": prompt,
    }
