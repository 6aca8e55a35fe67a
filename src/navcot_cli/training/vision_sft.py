"""SFT records that show images, made into a vision model's training batch through its processor.

    batch = collate_vision(processor, model_type, records, views, image_size)
    loss = model(**batch).loss          # the completion's tokens only, as a text run's (`sft_data.encode`)

Each record's prompt is written as the vision backend writes it at rollout (`models.hf_vision.processor_text`:
every `<|view:...|>` marker the family's image text) and run through the processor with the views it names
(read from the folder of views, the longer side resized to `image_size`, as rollout does), so the model is
trained on the image tokens it will be shown. The completion's tokens and eos follow; labels are -100 on the
prompt (images included) and on the padding. Rows are processed one by one and right-padded: per-token
tensors (input_ids, attention_mask, a processor's token-type ids) are padded, the image tensors
(pixel_values, image_grid_thw, ...) concatenated in row order, which is how Qwen2-VL and LLaVA take a batch
(Idefics3 takes (rows, images, ...): a row's missing images are zeros, which the model skips).

`freeze_vision_tower(model)`: the vision encoder takes no gradient (the default of NavCoT-style VLM tuning:
the language model learns the task, the encoder keeps its features).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..records import SFTSample
from .sft_data import IGNORE

VISION_TOWERS = ("visual", "vision_tower", "vision_model")  # the encoder's module name in each family
ROW_IMAGES = ("idefics3", "smolvlm")  # families whose image tensors are (rows, images per row, ...)


def collate_vision(processor, model_type: str, records: Sequence[SFTSample], views: Path, image_size: int) -> dict:
    """The batch of `records`: input_ids, attention_mask, labels (B, T) and the processor's image tensors."""
    import torch

    from ..env.views import load_view
    from ..models.hf_vision import image_text, processor_text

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


def freeze_vision_tower(model) -> int:
    """No gradient for the vision encoder's parameters; returns how many tensors were frozen."""
    n = 0
    for name, p in model.named_parameters():
        if any(f".{t}." in f".{name}" for t in VISION_TOWERS):
            p.requires_grad_(False)
            n += 1
    return n
