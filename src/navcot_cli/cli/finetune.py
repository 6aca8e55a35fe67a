"""`navcot finetune` and `navcot init-model`: train the navigator LLM on build-sft records."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from .tables import print_fields
from .options import Json, Quiet, Seed


def _tasks(s: Optional[str]):
    return tuple(t.strip() for t in s.split(",") if t.strip()) if s else None


@app.command("finetune")
def finetune_cmd(
    model: Annotated[Path, typer.Option("--model", help="Base model folder (HF format: LLaMA-2-7B, or one from init-model).")],
    out: Annotated[Path, typer.Option("--out", help="Output run folder.")],
    train: Annotated[Optional[Path], typer.Option("--train", help="build-sft JSONL to train on.")] = None,
    hf_dataset: Annotated[Optional[str], typer.Option("--hf-dataset", help="Or a `datasets` folder (save_to_disk) / name.")] = None,
    hf_split: Annotated[str, typer.Option("--hf-split", help="Split of --hf-dataset.")] = "train",
    eval_file: Annotated[Optional[Path], typer.Option("--eval", help="Held-out build-sft JSONL evaluated at the end.")] = None,
    tasks: Annotated[Optional[str], typer.Option("--tasks", help="Keep only these tasks, e.g. cot or fi,vif,ap or dap.")] = None,
    method: Annotated[str, typer.Option("--method", help="bias | adapter | lora | full.")] = "bias",
    adapter_len: Annotated[int, typer.Option("--adapter-len", help="adapter: prompt length.")] = 10,
    adapter_layers: Annotated[int, typer.Option("--adapter-layers", help="adapter: top layers with prompts.")] = 30,
    lora_r: Annotated[int, typer.Option("--lora-r", help="lora: rank.")] = 8,
    lr: Annotated[float, typer.Option("--lr", help="Peak learning rate.")] = 1e-3,
    min_lr: Annotated[float, typer.Option("--min-lr", help="Final learning rate of the cosine.")] = 5e-6,
    weight_decay: Annotated[float, typer.Option("--weight-decay", help="AdamW weight decay (not on biases/norms).")] = 0.02,
    warmup_frac: Annotated[float, typer.Option("--warmup-frac", help="Fraction of steps of linear warm-up.")] = 0.5,
    grad_clip: Annotated[float, typer.Option("--grad-clip", help="Gradient norm clip (0: off).")] = 2.0,
    max_length: Annotated[int, typer.Option("--max-length", help="Max tokens per sample (prompt cut from the left).")] = 400,
    global_batch: Annotated[int, typer.Option("--global-batch", help="Samples per optimizer step, all processes.")] = 16,
    micro_batch: Annotated[int, typer.Option("--micro-batch", help="Samples per forward pass per process.")] = 4,
    epochs: Annotated[float, typer.Option("--epochs", help="Epochs (ignored with --max-steps).")] = 2.0,
    max_steps: Annotated[Optional[int], typer.Option("--max-steps", help="Optimizer steps (a fixed budget).")] = None,
    max_episodes: Annotated[Optional[int], typer.Option("--max-episodes", help="Low-resource: train on this many instr_ids.")] = None,
    save_every: Annotated[int, typer.Option("--save-every", help="Checkpoint every N steps (0: never).")] = 0,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from the latest checkpoint in --out.")] = False,
    init_from: Annotated[Optional[Path], typer.Option("--init-from", help="Start from a previous run's adapter/model.")] = None,
    eval_limit: Annotated[int, typer.Option("--eval-limit", help="Evaluate on this many held-out samples (0: all).")] = 500,
    gen_tokens: Annotated[int, typer.Option("--gen-tokens", help="Max new tokens per greedy eval answer.")] = 64,
    precision: Annotated[str, typer.Option("--precision", help="auto (bf16 on CUDA) | no | bf16 | fp16.")] = "auto",
    grad_ckpt: Annotated[Optional[bool], typer.Option("--gradient-checkpointing/--no-gradient-checkpointing",
                                                      help="Default: on with CUDA.")] = None,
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

    Example: navcot finetune --model runs/small --train sft_train.jsonl --eval sft_val_unseen.jsonl
    --tasks cot --method bias --max-steps 200 --out runs/ft_cot
    """
    from ..training.finetune import FinetuneConfig, finetune
    from ..models.peft_methods import MethodConfig

    cfg = FinetuneConfig(
        model=str(model), out=str(out), train=str(train) if train else None, hf_dataset=hf_dataset, hf_split=hf_split,
        eval=str(eval_file) if eval_file else None, tasks=_tasks(tasks),
        method=MethodConfig(method=method, adapter_len=adapter_len, adapter_layers=adapter_layers, lora_r=lora_r, lora_alpha=2 * lora_r),
        lr=lr, min_lr=min_lr, weight_decay=weight_decay, warmup_frac=warmup_frac, grad_clip=grad_clip,
        max_length=max_length, global_batch=global_batch, micro_batch=micro_batch, epochs=epochs, max_steps=max_steps,
        max_episodes=max_episodes, seed=seed, save_every=save_every, resume=resume,
        init_from=str(init_from) if init_from else None, eval_limit=eval_limit or None, gen_tokens=gen_tokens, precision=precision,
        gradient_checkpointing=grad_ckpt, quiet=quiet, command=" ".join(["navcot"] + sys.argv[1:]),
    )
    card = finetune(cfg)
    if not card:  # a non-main accelerate process
        return
    summary = {"out": str(out), "trainable": card["parameters"]["trainable"], "steps": card["training"]["steps"],
               "tokens_per_s": card["training"]["tokens_per_s"], **{k: v for k, v in card["metrics"].items()}}
    if json_out:
        typer.echo(json.dumps(summary))
        return
    print_fields(f"finetune {method} -> {out}", summary, header="metric",
                 value=lambda v: f"{v:.4f}" if isinstance(v, float) else str(v))


@app.command("init-model")
def init_model_cmd(
    sft: Annotated[list[Path], typer.Option("--sft", help="build-sft JSONL(s) whose texts train the tokenizer.")],
    out: Annotated[Path, typer.Option("--out", help="Output model folder (HF format).")],
    size: Annotated[str, typer.Option("--size", help="tiny (~0.1 M params, tests) | small (~1.3 M, CPU experiments).")] = "small",
    bench_steps: Annotated[int, typer.Option("--bench-steps", help="Timed training steps for tokens/s (0: skip).")] = 3,
    seed: Seed = 0,
    json_out: Json = False,
) -> None:
    """Build an embedded Llama-architecture backbone offline: BPE tokenizer trained on the SFT texts + random weights.

    Reads the --sft files (prompt + completion of every record); writes --out, a folder that
    `AutoModelForCausalLM.from_pretrained` and `navcot finetune --model` load, and prints its size and
    its training speed (tokens/s, forward+backward+AdamW at 4 x 400 tokens) on this machine.

    Example: navcot init-model --sft sft_train.jsonl --out runs/small --size small
    """
    from ..training.init_model import InitModelConfig, init_model

    info = init_model(InitModelConfig(sft=tuple(str(p) for p in sft), out=str(out), size=size, seed=seed, bench_steps=bench_steps))
    if json_out:
        typer.echo(json.dumps(info))
        return
    flat = {**{k: v for k, v in info.items() if k != "train_speed"}, **(info["train_speed"] or {})}
    print_fields(f"init-model {size} -> {out}", flat, header="field")
