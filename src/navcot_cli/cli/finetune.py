"""`navcot finetune`: train the navigator LLM on build-sft records (or plan the job with --dry-run)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace

import typer

from . import app
from .options import Method, Precision, Seed, Tracker, split_list
from .options_models import MemoryGb
from .options_outputs import Json, Quiet, ReplaceRun, RunOut
from .options_training import (
    AdapterLayers,
    AdapterLen,
    BaseModel,
    Epochs,
    EvalFile,
    EvalLimit,
    FinetuneDryRun,
    GenTokens,
    GlobalBatch,
    GradClip,
    GradientCheckpointing,
    HfDataset,
    HfSplit,
    InitFrom,
    KeepTasks,
    LoraR,
    Lr,
    MaxEpisodes,
    MaxLength,
    MaxSteps,
    MicroBatch,
    MinLr,
    MixedPrecision,
    ReportTo,
    Resume,
    SaveEvery,
    Train,
    TrainDevice,
    TrainImageSize,
    TrainProjector,
    TrainViews,
    TuningMethod,
    WarmupFrac,
    WeightDecay,
)
from .tables import print_fields, print_plan


@app.command("finetune")
def finetune_cmd(
    ctx: typer.Context,
    model: BaseModel,
    out: RunOut = None,
    train: Train = None,
    hf_dataset: HfDataset = None,
    hf_split: HfSplit = "train",
    eval_file: EvalFile = None,
    tasks: KeepTasks = None,
    method: TuningMethod = Method.bias,
    adapter_len: AdapterLen = 10,
    adapter_layers: AdapterLayers = 30,
    lora_r: LoraR = 8,
    lr: Lr = 1e-3,
    min_lr: MinLr = 5e-6,
    weight_decay: WeightDecay = 0.02,
    warmup_frac: WarmupFrac = 0.5,
    grad_clip: GradClip = 2.0,
    max_length: MaxLength = 400,
    global_batch: GlobalBatch = 16,
    micro_batch: MicroBatch = 4,
    epochs: Epochs = 2.0,
    max_steps: MaxSteps = None,
    max_episodes: MaxEpisodes = None,
    save_every: SaveEvery = 0,
    resume: Resume = False,
    overwrite: ReplaceRun = False,
    init_from: InitFrom = None,
    views: TrainViews = None,
    image_size: TrainImageSize = None,
    train_projector: TrainProjector = False,
    eval_limit: EvalLimit = 500,
    gen_tokens: GenTokens = 64,
    precision: MixedPrecision = Precision.auto,
    report_to: ReportTo = Tracker.none,
    device: TrainDevice = "auto",
    grad_ckpt: GradientCheckpointing = None,
    dry_run: FinetuneDryRun = False,
    memory_gb: MemoryGb = None,
    seed: Seed = 0,
    quiet: Quiet = False,
    json_out: Json = False,
) -> None:
    """Finetune a causal LM on build-sft records, loss on the completion tokens only.

    Reads --train (or --hf-dataset) and the --model folder; writes into --out: adapter/ (bias,
    adapter, lora) or model/ (full), tokenizer/, run_card.json (command, config, data hash,
    trainable parameters, metrics, loss history), loss_curve.png, checkpoints/ (with --save-every).
    With --eval it reports held-out loss, teacher-forced action accuracy and, for CoT, imagination
    accuracy. Defaults follow NavCoT's released LLaMA2-Accessory recipe (lr 1e-3, wd 0.02, cosine
    with warm-up, clip 2.0, 400 tokens, global batch 16). Several GPUs:
    `accelerate launch --num_processes 4 $(which navcot) finetune ...`.

    A vision-language model (config.json with a vision_config) trains on records that show images (build-sft
    --observations images|both, the views read from the folder the SFT file's run card names, or --views)
    through its processor: the method on the language model, the vision tower and the projector frozen
    (--train-projector: the projector trains too). Its run card records what it was shown, so rollout
    --observations and --image-size are checked against it. A text-only model given image records is refused.

    Example: navcot finetune --model runs/small --train sft_train.jsonl --eval sft_val_unseen.jsonl
    --tasks cot --method bias --max-steps 200 --out runs/ft_cot

    A VLM: navcot finetune --model Qwen/Qwen2-VL-2B-Instruct --train sft_images.jsonl --method lora
    --max-length 1024 --out runs/ft_vlm

    Plan a 7B job: navcot finetune --model meta-llama/Llama-2-7b-hf --method bias --dry-run --json
    """
    options = SimpleNamespace(**locals())  # the parsed options by name, for the plain functions below
    if dry_run:
        print_finetune_plan(options)
        return
    from ..training.finetune import finetune

    check_finetune_files(options)
    card = finetune(finetune_config(options))
    if card:  # None on a non-main accelerate process
        print_finetune_summary(options, card)


def method_config(o: SimpleNamespace):
    """Which parameters train, and the method's own sizes."""
    from ..models.weights.peft_methods import MethodConfig

    return MethodConfig(
        method=o.method.value,
        adapter_len=o.adapter_len,
        adapter_layers=o.adapter_layers,
        lora_r=o.lora_r,
        lora_alpha=2 * o.lora_r,
    )


def print_finetune_plan(o: SimpleNamespace) -> None:
    """--dry-run: the memory plan from the model's config alone, and whether it fits."""
    from ..models.weights.plan import finetune_plan
    from ..training.finetune import check_batches

    check_batches(o.global_batch, micro_batch(o))
    plan = finetune_plan(
        str(o.model),
        method_config(o),
        o.device,
        o.precision.value,
        o.global_batch,
        micro_batch(o),
        o.max_length,
        o.grad_ckpt,
        memory_gb=o.memory_gb,
        train_projector=o.train_projector,
    )
    if o.device in (None, "", "auto") and plan["device"] == "cpu":  # a GPU job planned on a laptop
        typer.echo(
            "Note: this machine has no GPU, so this plans a CPU run (float32, no gradient checkpointing); "
            "--device cuda plans the GPU run (bf16), --memory-gb its memory",
            err=True,
        )
    print_plan(f"finetune --dry-run: {o.method.value} on {o.model}", plan, o.json_out)


def hf_dataset_path(spec: str | None) -> Path | None:
    """--hf-dataset given as a folder (save_to_disk) is an input on disk; a hub name is not."""
    return Path(spec) if spec and Path(spec).exists() else None


def check_finetune_files(o: SimpleNamespace) -> None:
    """Every input is there, --eval included, and the run folder may be written, before the model loads."""
    from ..errors import NavcotError
    from ..files.guard import check_inputs, check_outputs
    from ..models.weights.model_files import check_model

    if o.out is None:
        raise NavcotError("--out is required (the run folder to write)")
    if o.train is None and o.hf_dataset is None:
        raise NavcotError("finetune needs its data: --train FILE (from build-sft) or --hf-dataset FOLDER")
    if o.resume and o.overwrite:
        raise NavcotError("give --resume (continue the run in --out) or --overwrite (replace it), not both")
    check_model(o.model)
    check_inputs(files=[o.train, o.eval_file], folders=[o.init_from, o.views])
    if o.resume:
        from ..training.checkpoints import check_latest_checkpoint

        check_latest_checkpoint(o.out)
    check_outputs(
        files=[o.out / "run_card.json", o.out / "loss_curve.png"],
        folders=[o.out],
        inputs=[o.model, o.train, o.eval_file, o.init_from, o.views, hf_dataset_path(o.hf_dataset)],
        overwrite=o.overwrite,
        resume=o.resume,
    )


def finetune_config(o: SimpleNamespace):
    """The stage's `FinetuneConfig` from the options (and the command line, for the run card)."""
    from ..training.finetune import FinetuneConfig

    return FinetuneConfig(
        model=str(o.model),
        out=str(o.out),
        train=str(o.train) if o.train else None,
        hf_dataset=o.hf_dataset,
        hf_split=o.hf_split,
        eval=str(o.eval_file) if o.eval_file else None,
        tasks=split_list(o.tasks) or None,
        method=method_config(o),
        lr=o.lr,
        min_lr=o.min_lr,
        weight_decay=o.weight_decay,
        warmup_frac=o.warmup_frac,
        grad_clip=o.grad_clip,
        max_length=o.max_length,
        global_batch=o.global_batch,
        micro_batch=micro_batch(o),
        epochs=o.epochs,
        max_steps=o.max_steps,
        max_episodes=o.max_episodes,
        seed=o.seed,
        save_every=o.save_every,
        resume=o.resume,
        overwrite=o.overwrite,
        init_from=str(o.init_from) if o.init_from else None,
        eval_limit=o.eval_limit or None,
        gen_tokens=o.gen_tokens,
        precision=o.precision.value,
        report_to=o.report_to.value,
        device=o.device,
        gradient_checkpointing=o.grad_ckpt,
        views=str(o.views) if o.views else None,
        image_size=o.image_size,
        train_projector=o.train_projector,
        quiet=o.quiet,
        command=" ".join(["navcot"] + sys.argv[1:]),
    )


def micro_batch(o: SimpleNamespace) -> int:
    """--micro-batch as given (larger than --global-batch is refused); its default is at most --global-batch,
    so `--global-batch 2` alone trains in one micro-batch of 2, as the run card then says."""
    given = o.ctx.get_parameter_source("micro_batch").name != "DEFAULT"
    return o.micro_batch if given else min(o.micro_batch, o.global_batch)


def print_finetune_summary(o: SimpleNamespace, card: dict) -> None:
    """The run's size, speed and held-out metrics: one JSON object (--json) or a table."""
    summary = {
        "out": str(o.out),
        "trainable": card["parameters"]["trainable"],
        "steps": card["training"]["steps"],
        "tokens_per_s": card["training"]["tokens_per_s"],
        **{k: v for k, v in card["metrics"].items()},
    }
    if o.json_out:
        typer.echo(json.dumps(summary))
        return
    print_fields(
        f"finetune {o.method.value} -> {o.out}",
        summary,
        header="metric",
        value=lambda v: f"{v:.4f}" if isinstance(v, float) else str(v),
    )
