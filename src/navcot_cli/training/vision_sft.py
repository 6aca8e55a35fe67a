"""`navcot finetune` on a vision-language model: what its records show, and their training batches.

`vision_inputs` decides, before the model loads, what the records show and where their views are (the SFT
file's run card, or --views / --image-size), and `vision_train_set` is the data finetune's loop reads (records
collated through the processor per micro-batch by `models.vision_inputs.collate_vision`, nothing cut).

`freeze_vision_tower(model)`: the vision encoder takes no gradient (the default of NavCoT-style VLM tuning:
the language model learns the task, the encoder keeps its features; `models.vision_methods` is what
finetune applies: the method on the language model, tower and projector frozen).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import NavcotError
from ..models.base import IGNORE
from ..models.weights.model_files import read_model_type
from ..models.weights.vision_inputs import collate_vision
from ..models.weights.vision_methods import VISION_TOWERS, check_vision_method
from ..progress import progress
from ..records import SFTSample
from .sft_data import TrainSet, schedule


def freeze_vision_tower(model) -> int:
    """No gradient for the vision encoder's parameters; returns how many tensors were frozen."""
    n = 0
    for name, p in model.named_parameters():
        if any(f".{t}." in f".{name}" for t in VISION_TOWERS):
            p.requires_grad_(False)
            n += 1
    return n


# --------------------------------------------------------------------------- navcot finetune on a VLM


@dataclass(frozen=True)
class VisionInputs:
    """What a VLM finetune shows the model, fixed before it loads (the run card's `vision`)."""

    model_type: str
    observations: str  # captions | images | both: what the records' prompts show (the SFT card's)
    views: Path | None  # the folder of views (None: the records show no image)
    image_size: int  # a view's longer side in pixels, as rollout must feed it
    views_sha256: str | None  # the content of every view the records show (the resume fingerprint's)

    def card(self) -> dict:
        views = str(self.views) if self.views else None
        return dict(
            observations=self.observations, image_size=self.image_size, views=views, views_sha256=self.views_sha256
        )


def vision_inputs(cfg, model_dir: Path, examples: list[SFTSample]) -> VisionInputs | None:
    """None for a text-only --model given text records; else the checked `VisionInputs`: a text-only model
    given image records, a method or --init-from a VLM run does not take, no folder of views, or a
    view image missing are one NavcotError line."""
    from ..models.weights.vision_inputs import is_vision_model
    from ..text.observations import DEFAULT_IMAGE_SIZE

    shows = next((e for e in examples if e.images), None)
    if not is_vision_model(model_dir):
        if shows is not None:
            raise NavcotError(
                f"{cfg.train or cfg.hf_dataset}: record {shows.id} shows view images (build-sft --observations "
                f"images|both), but --model {cfg.model} is text-only (its config.json has no vision_config): "
                "give a vision-language model, or build-sft --observations captions"
            )
        return None
    check_vision_method(cfg.method.method, f"--model {cfg.model}")
    if cfg.init_from:
        raise NavcotError(f"--init-from is not offered for a vision-language model yet (--model {cfg.model})")
    settings, prompt = _sft_card(cfg.train)
    observations = prompt.get("observations", "captions") if prompt else ("images" if shows else "captions")
    image_size = cfg.image_size or prompt.get("image_size") or DEFAULT_IMAGE_SIZE
    model_type = read_model_type(model_dir)
    if shows is None:  # captions on a VLM: plain text through its processor
        return VisionInputs(model_type, observations, None, image_size, None)
    views = cfg.views or settings.get("views")
    if not views:
        raise NavcotError(
            f"{cfg.train or cfg.hf_dataset}: its records show view images, but no run card beside it names their "
            "folder of views: give --views"
        )
    return VisionInputs(model_type, observations, Path(views), image_size, _views_hash(Path(views), examples))


def _sft_card(train: str | None) -> tuple[dict, dict]:
    """(settings, prompt) of the build-sft run card beside the train file ({} where there is none)."""
    from .build_sft import read_sft_card

    obj = read_sft_card(train)
    parts = obj.get("settings"), obj.get("prompt")
    return tuple(p if isinstance(p, dict) else {} for p in parts)


def _views_hash(views: Path, examples: list[SFTSample]) -> str:
    """ "sha256:..." of every view the records show, by name and bytes; a missing one fails here (one line)."""
    from ..env.views import views_hash

    return views_hash(views, ((v.scan, v.viewpoint, v.view) for e in examples for v in e.images or ()))


def vision_train_set(
    cfg, model_dir: Path, examples: list[SFTSample], vision: VisionInputs, held_out: list | None = None
) -> TrainSet:
    """A VLM's training data: records collated through its processor per micro-batch (`collate_vision`).
    Nothing is cut (an image cut in half is no image): a record longer than --max-length is refused."""
    from transformers import AutoProcessor

    processor = AutoProcessor.from_pretrained(model_dir)
    tok = processor.tokenizer
    if tok.pad_token_id is None:
        tok.pad_token = tok.eos_token or tok.unk_token

    def batch(rows: list[int]) -> dict:
        return collate_vision(
            processor, vision.model_type, [examples[i] for i in rows], vision.views, vision.image_size
        )

    counts = []  # loss tokens per record, read off the labels the loop will see
    # every record through the processor once (its length with the image tokens it expands to): at a large
    # --image-size this took minutes before the first step without a word, so it has its own bar
    with progress(len(examples), "finetune: measuring the records with their images", cfg.quiet) as advance:
        for i, e in enumerate(examples):
            one = batch([i])
            n = one["input_ids"].shape[1]
            if n > cfg.max_length:
                raise NavcotError(
                    f"{cfg.train or cfg.hf_dataset}: record {e.id} is {n} tokens with its images, above "
                    f"--max-length {cfg.max_length} (a prompt that shows images is not cut); give a larger --max-length"
                )
            counts.append(int((one["labels"] != IGNORE).sum()))
            advance()
    per_epoch, total = schedule(len(examples), cfg.global_batch, cfg.epochs, cfg.max_steps)
    return TrainSet(processor, examples, held_out, counts, batch, 0, per_epoch, total)
