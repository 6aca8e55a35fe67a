"""A finished finetune run's files: the trained weights, tokenizer/, loss_curve.png, the held-out
metrics and run_card.json -- written last: its presence marks a finished run."""

from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from ..files.atomic import atomic_open
from ..files.fingerprint import make_card
from ..files.folders import ensure_navcot_dir
from ..files.locks import command_config
from ..models.weights.trained_runs import save_trained
from .checkpoints import RUN_GROWS
from .sft_data import data_hash

if TYPE_CHECKING:
    from .finetune import FinetuneConfig
    from .sft_data import TrainSet


def write_run(
    cfg: FinetuneConfig,
    out: Path,
    acc,
    model_dir: Path,
    data: TrainSet,
    model,
    gradient_checkpointing: bool,
    training: dict,
    history: list,
    key: dict,
    vision=None,
) -> dict:
    """Save the trained `model` (unwrapped) and its tokenizer into `out`, evaluate it on --eval, and
    write the run card (`training`: the card's facts about the loop); return the card. A VLM run
    (`vision`: its `VisionInputs`) saves its processor as tokenizer/ (and into a full run's model/, so
    that folder loads as a VLM checkpoint) and records what it was shown."""
    model.eval()
    if gradient_checkpointing:  # generation wants its KV cache back
        model.gradient_checkpointing_disable()
        model.config.use_cache = True
    ensure_navcot_dir(out, grows=RUN_GROWS)
    base = cfg.model if not Path(cfg.model).exists() else str(model_dir.resolve())
    extra = {"train_projector": cfg.train_projector} if vision is not None else None
    trained_dir = save_trained(model, out, cfg.method, base_model=base, extra=extra)
    from ..files.save_errors import writing

    for folder in [out / "tokenizer"] + ([trained_dir] if vision is not None and cfg.method.method == "full" else []):
        with writing(folder):
            data.tokenizer.save_pretrained(folder)
    _plot(history, out / "loss_curve.png", f"{cfg.method.method} on {Path(cfg.train or cfg.hf_dataset).name}")
    metrics = {
        "train_loss_last": history[-1]["loss"] if history else None,
        "train_loss_first": history[0]["loss"] if history else None,
    }
    if cfg.eval:
        metrics.update(_evaluate(cfg, acc, model, data, vision))
    card = _run_card(cfg, model_dir, data, model, training, metrics, history, key)
    if vision is not None:  # rollout --observations is checked against card["prompt"], which says the same
        card["vision"] = {**vision.card(), "model_type": vision.model_type, "train_projector": cfg.train_projector}
        card["vision"]["frozen"] = "the vision tower" + ("" if cfg.train_projector else " and the projector")
        if "prompt" in card and card["prompt"].get("observations", "captions") != "captions":
            card["prompt"]["image_size"] = vision.image_size  # --image-size may differ from build-sft's
    from ..records import RunCard, write_record

    write_record(out / "run_card.json", RunCard.from_json(card, out / "run_card.json"), indent=1)
    return card


def _evaluate(cfg: FinetuneConfig, acc, model, data: TrainSet, vision=None) -> dict:
    from .sft_eval import evaluate

    with acc.autocast():  # bf16 base + fp32 trainables need autocast at eval time too
        if vision is not None:  # the processor is the run's tokenizer
            from .vision_eval import evaluate_vision

            return evaluate_vision(
                model, data.tokenizer, vision, data.held_out, cfg.eval_limit, cfg.gen_tokens, cfg.seed
            )
        return evaluate(
            model,
            data.tokenizer,
            data.held_out,
            cfg.tasks,
            cfg.max_length,
            cfg.eval_limit,
            cfg.gen_tokens,
            acc.device,
            cfg.seed,
            cfg.quiet,
        )


def _run_card(
    cfg: FinetuneConfig, model_dir: Path, data: TrainSet, model, training: dict, metrics, history, key
) -> dict:
    n_train = sum(p.numel() for p in model.parameters() if p.requires_grad)
    n_total = sum(p.numel() for p in model.parameters())
    card = {
        "command": cfg.command or " ".join(sys.argv),
        **({"options": options} if (options := command_config()) is not None else {}),
        "config": {**asdict(cfg), "tasks": list(cfg.tasks) if cfg.tasks else None},
        "data": {
            "train": cfg.train or cfg.hf_dataset,
            "train_sha256": data_hash(cfg.train, data.examples),
            "examples": len(data.examples),
            "episodes": len({e.instr_id for e in data.examples}),
            "truncated": data.truncated,
            "eval": cfg.eval,
            "eval_sha256": data_hash(cfg.eval, data.held_out) if cfg.eval else None,
        },
        # what rollout and export check the base they are given against (by content: a model of the same
        # shape, or this one re-initialised in place, is another base)
        "base_model": {
            "path": str(model_dir.resolve()) if Path(cfg.model).exists() else cfg.model,
            "sha256": key["model"],
        },
        "parameters": {"trainable": n_train, "total": n_total, "fraction": n_train / n_total},
        "training": training,
        "metrics": metrics,
        "history": history,
        **make_card(key),  # navcot version, fingerprint and the settings it hashes
    }
    prompt = _trained_prompt_settings(cfg)
    if prompt is not None:  # rollout refuses other prompt settings than these
        card["prompt"] = prompt
    return card


def _trained_prompt_settings(cfg: FinetuneConfig) -> dict | None:
    """The prompt settings build-sft recorded in the train file's run card (OUT.run.json), if it did.
    (A --hf-dataset carries none: rollout then cannot check the prompts.)"""
    from .build_sft import read_sft_card

    prompt = read_sft_card(cfg.train).get("prompt")
    if not isinstance(prompt, dict):
        return None
    if cfg.tasks:  # only the tasks this run trained on
        prompt = {**prompt, "tasks": [t for t in prompt.get("tasks", []) if t in cfg.tasks]}
    return prompt


def _plot(history: list, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([h["step"] for h in history], [h["loss"] for h in history], lw=1)
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("train loss (completion tokens)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=100, format="png")
    plt.close(fig)
