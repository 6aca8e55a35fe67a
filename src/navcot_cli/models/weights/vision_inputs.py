"""What a vision-language model is shown, through its processor: a navcot prompt's view markers made the
family's image text, the views read from the folder of views, rollout's prompts as one left-padded batch
(`prompt_inputs`) and SFT records as a training batch (`collate_vision`).

    batch = collate_vision(processor, model_type, records, views, image_size)
    loss = model(**batch).loss          # the completion's tokens only, as a text run's (`sft_data.encode`)

Each record's prompt is written as the vision backend writes it at rollout (`processor_text`: every
`<|view:...|>` marker the family's image text) and run through the processor with the views it names (read
from the folder of views, the longer side resized to `image_size`, as rollout does), so the model is trained
on the image tokens it will be shown. The completion's tokens and eos follow; labels are -100 on the prompt
(images included) and on the padding. Rows are processed one by one and right-padded: per-token tensors
(input_ids, attention_mask, a processor's token-type ids) are padded, the image tensors (pixel_values,
image_grid_thw, ...) concatenated in row order, which is how Qwen2-VL and LLaVA take a batch (Idefics3 takes
(rows, images, ...): a row's missing images are zeros, which the model skips).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from ...errors import NavcotError
from ...records import SFTSample
from ...records.view_markers import split_at_views
from ..base import IGNORE

# model_type -> how a prompt writes one image, "{}" standing for the processor's image token
IMAGE_TEXT = {
    "qwen2_vl": "<|vision_start|>{}<|vision_end|>",
    "qwen2_5_vl": "<|vision_start|>{}<|vision_end|>",
    "gemma3": "<start_of_image>",  # the processor expands its begin-of-image token
}


def image_text(processor, model_type: str) -> str:
    """How a prompt writes one image for this family, before the processor expands it."""
    return IMAGE_TEXT.get(model_type, "{}").format(getattr(processor, "image_token", "<image>"))


def processor_text(prompt: str, image_text: str) -> tuple[str, list[tuple[str, str, int]]]:
    """A navcot prompt as the processor reads it (each view marker made `image_text`) and its views, in order."""
    pieces, refs = split_at_views(prompt)
    return image_text.join(pieces), refs


def is_vision_model(model_dir: str | Path | None) -> bool:
    """Whether the folder's config.json describes a vision-language model (it has a vision tower)."""
    cfg = Path(model_dir) / "config.json" if model_dir else None
    if cfg is None or not cfg.is_file():
        return False
    try:
        return "vision_config" in json.loads(cfg.read_text())
    except (OSError, ValueError):
        return False


def prompt_inputs(processor, image_text: str, views: Path | None, image_size: int, prompts: Sequence[str]) -> dict:
    """The processor's tensors for rollout prompts (left-padded as its tokenizer pads): each marker the family's
    image text, each view read from `views` with its longer side `image_size`."""
    from ...env.views import load_view

    texts, images = [], []
    for p in prompts:
        text, refs = processor_text(p, image_text)
        if refs and views is None:
            raise NavcotError("a prompt shows view images but the backend has no folder of views (--views)")
        texts.append(text)
        images.append([load_view(views, *ref, size=image_size) for ref in refs])  # per prompt
    shown = images if any(images) else None
    return dict(processor(text=texts, images=shown, return_tensors="pt", padding=True))


ROW_IMAGES = ("idefics3", "smolvlm")  # families whose image tensors are (rows, images per row, ...)


def collate_vision(processor, model_type: str, records: Sequence[SFTSample], views: Path, image_size: int) -> dict:
    """The batch of `records`: input_ids, attention_mask, labels (B, T) and the processor's image tensors."""
    import torch

    from ...env.views import load_view

    tok, marker = processor.tokenizer, image_text(processor, model_type)
    rows, images = [], []
    for rec in records:
        text, refs = processor_text(rec.prompt, marker)
        pics = [load_view(views, *ref, size=image_size) for ref in refs]
        enc = processor(text=[text], images=pics or None, return_tensors="pt")
        completion = tok(rec.completion, add_special_tokens=False)["input_ids"] + [tok.eos_token_id]
        rows.append((enc, torch.tensor(completion)))
        images.append({k: v for k, v in enc.items() if not _per_token(k, v, enc)})
    T = max(enc["input_ids"].shape[1] + len(c) for enc, c in rows)
    batch: dict = {}
    for k in [k for k, v in rows[0][0].items() if _per_token(k, v, rows[0][0])]:
        pad = tok.pad_token_id if k == "input_ids" else 0
        out = torch.full((len(rows), T), pad, dtype=rows[0][0][k].dtype)
        for i, (enc, c) in enumerate(rows):
            n = enc[k].shape[1]
            out[i, :n] = enc[k][0]
            out[i, n : n + len(c)] = c if k == "input_ids" else (1 if k == "attention_mask" else 0)
        batch[k] = out
    labels = torch.full((len(rows), T), IGNORE, dtype=torch.long)
    for i, (enc, c) in enumerate(rows):
        n = enc["input_ids"].shape[1]
        labels[i, n : n + len(c)] = c
    batch["labels"] = labels
    for k in dict.fromkeys(k for im in images for k in im):  # a row without a view adds none
        parts = [im[k] for im in images if k in im]
        if model_type in ROW_IMAGES:  # (1, images, ...) per row: pad the images with zeros (no image) and stack
            most = max(p.shape[1] for p in parts)
            parts = [torch.nn.functional.pad(p, (0, 0) * (p.dim() - 2) + (0, most - p.shape[1])) for p in parts]
        batch[k] = torch.cat(parts)
    return batch


def _per_token(key: str, value, enc) -> bool:
    return hasattr(value, "shape") and value.dim() == 2 and value.shape == enc["input_ids"].shape
