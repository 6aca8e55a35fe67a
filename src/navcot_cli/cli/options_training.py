"""Options of training: finetune's method and hyperparameters (defaults: NavCoT's released recipe),
build-sft's tokenizer, init-model's backbone."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .options import (
    Dtype,
    GgufType,
    Method,
    ModelSize,
    Precision,
    Tracker,
    check_tasks,
    fraction,
    non_negative_float,
    positive_float,
)

# finetune: what it trains on
BaseModel = Annotated[
    Path,
    typer.Option(
        "--model",
        help="Base model: a folder (HF format: LLaMA-2-7B, or one from init-model) or a hub id, e.g. "
        "meta-llama/Llama-2-7b-hf or org/name@revision (Hugging Face cache; HF_HUB_OFFLINE=1 honoured).",
    ),
]
Train = Annotated[Path | None, typer.Option("--train", help="build-sft JSONL to train on.")]
HfDataset = Annotated[str | None, typer.Option("--hf-dataset", help="Or a `datasets` folder (save_to_disk) / name.")]
HfSplit = Annotated[str, typer.Option("--hf-split", help="Split of --hf-dataset.")]
EvalFile = Annotated[Path | None, typer.Option("--eval", help="Held-out build-sft JSONL evaluated at the end.")]
KeepTasks = Annotated[
    str | None,
    typer.Option("--tasks", help="Keep only these tasks, e.g. cot or fi,vif,ap or dap.", callback=check_tasks),
]
MaxEpisodes = Annotated[
    int | None,
    typer.Option("--max-episodes", min=1, max=1_000_000_000, help="Low-resource: train on this many instr_ids."),
]
InitFrom = Annotated[Path | None, typer.Option("--init-from", help="Start from a previous run's adapter/model.")]
# finetune a vision-language model on records that show images (build-sft --observations images|both)
TrainViews = Annotated[
    Path | None,
    typer.Option(
        "--views",
        help="A VLM on image records: the folder of views, VIEWS/{scan}/{viewpoint}/{view}.png (default: the "
        "one the train file's run card, OUT.run.json, names).",
    ),
]
TrainImageSize = Annotated[
    int | None,
    typer.Option(
        "--image-size", min=8, max=4096, help="A VLM on image records: a view's longer side (default: build-sft's)."
    ),
]
TrainProjector = Annotated[
    bool,
    typer.Option("--train-projector", help="A VLM: the projector (vision -> language) trains too; the tower never."),
]

# finetune: which parameters train
TuningMethod = Annotated[Method, typer.Option("--method", help="Which parameters train.")]
AdapterLen = Annotated[int, typer.Option("--adapter-len", min=1, max=4096, help="adapter: prompt length.")]
AdapterLayers = Annotated[
    int, typer.Option("--adapter-layers", min=1, max=4096, help="adapter: top layers with prompts.")
]
LoraR = Annotated[int, typer.Option("--lora-r", min=1, max=65_536, help="lora: rank.")]

# finetune: the optimizer and its schedule
Lr = Annotated[float, positive_float("--lr", "Peak learning rate.")]
MinLr = Annotated[float, non_negative_float("--min-lr", "Final learning rate of the cosine.")]
WeightDecay = Annotated[float, non_negative_float("--weight-decay", "AdamW weight decay (not on biases/norms).")]
WarmupFrac = Annotated[float, fraction("--warmup-frac", "Fraction of steps of linear warm-up.")]
GradClip = Annotated[float, non_negative_float("--grad-clip", "Gradient norm clip (0: off).")]
MaxLength = Annotated[
    int, typer.Option("--max-length", min=2, max=10_000_000, help="Max tokens per sample (prompt cut from the left).")
]
GlobalBatch = Annotated[
    int, typer.Option("--global-batch", min=1, max=1_000_000, help="Samples per optimizer step, all processes.")
]
MicroBatch = Annotated[
    int, typer.Option("--micro-batch", min=1, max=1_000_000, help="Samples per forward pass per process.")
]
Epochs = Annotated[float, positive_float("--epochs", "Epochs (ignored with --max-steps).")]
MaxSteps = Annotated[
    int | None, typer.Option("--max-steps", min=1, max=1_000_000_000, help="Optimizer steps (a fixed budget).")
]
SaveEvery = Annotated[
    int, typer.Option("--save-every", min=0, max=1_000_000_000, help="Checkpoint every N steps (0: never).")
]
Resume = Annotated[
    bool,
    typer.Option(
        "--resume",
        help="Continue from the latest checkpoint in --out (a run there without one is refused; a new or empty "
        "--out starts at step 0).",
    ),
]

# finetune: the held-out evaluation and the hardware
EvalLimit = Annotated[
    int, typer.Option("--eval-limit", min=0, max=1_000_000_000, help="Evaluate on this many held-out samples (0: all).")
]
GenTokens = Annotated[
    int, typer.Option("--gen-tokens", min=1, max=1_000_000, help="Max new tokens per greedy eval answer.")
]
MixedPrecision = Annotated[
    Precision, typer.Option("--precision", help="Mixed precision: auto (bf16 on CUDA), no, bf16, fp16.")
]
ReportTo = Annotated[
    Tracker,
    typer.Option(
        "--report-to",
        help="Log losses, learning rate and held-out metrics to an experiment tracker: none, tensorboard "
        "(event files in OUT/logs), trackio or wandb (WANDB_MODE=offline works).",
    ),
]
TrainDevice = Annotated[
    str, typer.Option("--device", help="auto (CUDA when present), cpu or cuda (several GPUs: accelerate launch).")
]
GradientCheckpointing = Annotated[
    bool | None,
    typer.Option("--gradient-checkpointing/--no-gradient-checkpointing", help="Default: on with CUDA."),
]
FinetuneDryRun = Annotated[
    bool,
    typer.Option(
        "--dry-run",
        help="Print the plan from the model's config alone (meta device: a folder with only config.json is "
        "enough) and exit: model, model_type, method, device, weights_dtype, parameters_total, trainable, "
        "trainable_fraction, weights_bytes, gradient_bytes, optimizer_bytes, activation_bytes (estimate), "
        "total_bytes, global_batch, micro_batch, accumulation_steps, gradient_checkpointing, max_length, "
        "memory_bytes, fits (yes/no: total_bytes against memory_bytes).",
    ),
]
# build-sft
Tokenizer = Annotated[
    Path | None,
    typer.Option("--tokenizer", help="Local tokenizer folder: also report prompt lengths in tokens."),
]

# init-model
SftFiles = Annotated[list[Path], typer.Option("--sft", help="build-sft JSONL(s) whose texts train the tokenizer.")]
BackboneSize = Annotated[
    ModelSize,
    typer.Option(
        "--size",
        help="tiny (~0.1 M params, tests) | small (~1.3 M, CPU experiments) | mini (tiny's body, whole-word "
        "pieces: learns to read options on a CPU) | mini-conv (mini's width as an LFM2 hybrid, two convolution layers "
        "then two attention layers: learns which option shows a word; the synthetic demo's).",
    ),
]
BenchSteps = Annotated[
    int, typer.Option("--bench-steps", min=0, max=10_000, help="Timed training steps for tokens/s (0: skip).")
]

# navcot export
FinetuneRun = Annotated[Path, typer.Argument(help="A `navcot finetune` output folder.")]
Gguf = Annotated[bool, typer.Option("--gguf", help="Also convert to GGUF with llama.cpp's convert_hf_to_gguf.py.")]
GgufTensorType = Annotated[
    GgufType, typer.Option("--gguf-type", help="GGUF tensor type (f32: the same greedy answers).")
]
Converter = Annotated[
    Path | None,
    typer.Option("--converter", help="llama.cpp's convert_hf_to_gguf.py (default: $NAVCOT_GGUF_CONVERTER)."),
]
RunBaseModel = Annotated[
    Path | None, typer.Option("--base-model", help="The run's base model folder, if it moved since training.")
]
ExportDtype = Annotated[Dtype, typer.Option("--dtype", help="Weights' dtype: auto (the base model's).")]
