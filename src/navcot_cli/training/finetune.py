"""`navcot finetune`: parameter-efficient in-domain training of a causal LM on build-sft records.

A small recipe (torchtune's shape): `_finetune` is the list of steps -- set up the device, the data
and the model (with the method applied), resume from a checkpoint, train (optimizer steps with
gradient accumulation to the global batch, a checkpoint every N steps), then save and evaluate
(`finetune_card.write_run`). Checkpoints and --resume: `checkpoints`.

Defaults are the paper's / LLaMA2-Accessory's released recipe
(`exps/finetune/sg/alpaca_llamaPeft_normBias_r2r.sh`, `main_finetune.py`): AdamW betas (0.9, 0.95),
lr 1e-3 -> min_lr 5e-6 half-cycle cosine after a linear warm-up (1 warm-up epoch of 2 = half the
steps), weight decay 0.02 (none on biases and norm weights), grad clip 2.0, max 400 tokens, global
batch 16 = 4 GPUs x 2 x accum 2.

Loss: summed token cross-entropy over the completion tokens of the whole global batch divided by
their count, so the result does not depend on how the batch is split into micro-batches/processes.

Multi-GPU: the loop uses accelerate's `Accelerator`; each process takes its share of every global
batch (DDP all-reduces the gradients once per optimizer step). Run it as
    accelerate launch --num_processes 4 $(which navcot) finetune --model llama-2-7b --train ... --out ...
(checked here on CPU: `ACCELERATE_USE_CPU=true torchrun --nproc_per_node 2 $(which navcot) finetune ...`
runs gloo DDP and logs the single-process losses to 1e-7 with --method bias).
On CUDA the defaults switch to bf16 autocast and gradient checkpointing; with bf16 and a PEFT method
the frozen base is loaded in bf16 (7B: ~13.5 GB) and only the trainable tensors are kept in fp32.

Resume: the batch of step s is a pure function of (seed, s), and a checkpoint holds the rest (the
trainable tensors, the optimizer, the torch RNG), so `--resume` reproduces the unbroken run.

A vision-language model (`hf_vision.is_vision_model`) runs the same recipe: `vision_sft.vision_inputs` reads
what the records show before it loads, its data is collated through its processor (`vision_train_set`), and
the method acts on its language model only (`models.vision_methods`).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import NavcotError
from ..files.atomic import atomic_dir
from ..files.fingerprint import normalise
from ..files.folders import MARKER, all_files, folder_problem, foreign_files, write_marker
from ..files.locks import launched_rank
from ..models.weights.hub import resolve_model
from ..models.weights.model_files import read_model_type
from ..models.weights.peft_methods import MethodConfig, apply_method, check_method
from ..models.weights.placement import pick_device
from ..models.weights.trained_runs import find_trained_dir, load_trained_into, read_trained_run
from ..progress import progress
from .checkpoints import check_latest_checkpoint, local_model, resume, resume_key, save_checkpoint
from .finetune_card import write_run
from .sft_data import TrainSet, completion_loss, global_batch_indices, load_examples, text_train_set
from .tracking import check_tracker, end_tracking, start_tracking, tracker_settings, tracking_card


@dataclass(frozen=True)
class FinetuneConfig:
    model: str  # base model: a folder (HF format) or a hub id (org/name[@revision])
    out: str
    train: str | None = None  # build-sft JSONL
    hf_dataset: str | None = None  # or a datasets folder / name
    hf_split: str = "train"
    eval: str | None = None  # held-out build-sft JSONL (e.g. val_unseen)
    tasks: tuple[str, ...] | None = None  # keep only these tasks (None: all)
    method: MethodConfig = field(default_factory=MethodConfig)
    lr: float = 1e-3
    min_lr: float = 5e-6
    weight_decay: float = 0.02
    warmup_frac: float = 0.5  # Accessory: warmup_epochs 1 of epochs 2
    grad_clip: float = 2.0
    max_length: int = 400
    global_batch: int = 16
    micro_batch: int = 4
    epochs: float = 2.0
    max_steps: int | None = None  # overrides epochs
    max_episodes: int | None = None  # low-resource: keep this many instr_ids (seeded choice)
    seed: int = 0
    save_every: int = 0  # checkpoint every N optimizer steps (0: never)
    resume: bool = False
    overwrite: bool = False  # replace an earlier run in `out` (trained beside it, swapped in at the end)
    init_from: str | None = None  # a previous run (or its adapter/) to start from
    eval_limit: int | None = 500  # eval examples (None: all)
    gen_tokens: int = 64  # max new tokens when generating for accuracy
    precision: str = "auto"  # auto | no | bf16 | fp16
    report_to: str = "none"  # an experiment tracker (accelerate's): none | tensorboard | trackio | wandb
    device: str = "auto"  # auto (CUDA when present) | cpu | cuda
    gradient_checkpointing: bool | None = None  # None: on for CUDA
    views: str | None = None  # a VLM on image records: the folder of views (None: the SFT card's)
    image_size: int | None = None  # a VLM on image records: a view's longer side (None: the SFT card's)
    train_projector: bool = False  # a VLM: the projector trains too (the vision tower never)
    quiet: bool = False
    command: str = ""

    def __post_init__(self):
        """Settings that cannot train fail here, before the data or the model is read."""
        if self.train is not None and self.hf_dataset is not None:
            raise NavcotError("give exactly one of --train FILE or --hf-dataset NAME, not both")
        # (--lr 0 is refused by the CLI; from Python it evaluates a start point without moving it)
        for flag, v in (
            ("--lr", self.lr),
            ("--min-lr", self.min_lr),
            ("--weight-decay", self.weight_decay),
            ("--grad-clip", self.grad_clip),
        ):
            if not (math.isfinite(v) and v >= 0):
                raise NavcotError(f"{flag} must be a finite number >= 0, got {v}")
        if self.min_lr > self.lr:
            raise NavcotError(f"--min-lr {self.min_lr} is above --lr {self.lr}")
        if not (math.isfinite(self.warmup_frac) and 0 <= self.warmup_frac <= 1):
            raise NavcotError(f"--warmup-frac must be in [0, 1], got {self.warmup_frac}")
        if not (math.isfinite(self.epochs) and self.epochs > 0):
            raise NavcotError(f"--epochs must be a finite number > 0, got {self.epochs}")
        for flag, v in (
            ("--global-batch", self.global_batch),
            ("--micro-batch", self.micro_batch),
            ("--max-length", self.max_length),
            ("--gen-tokens", self.gen_tokens),
        ):
            if v < 1:
                raise NavcotError(f"{flag} must be >= 1, got {v}")
        check_batches(self.global_batch, self.micro_batch)
        for flag, v in (
            ("--max-steps", self.max_steps),
            ("--max-episodes", self.max_episodes),
            ("--eval-limit", self.eval_limit),
        ):
            if v is not None and v < 1:
                raise NavcotError(f"{flag} must be >= 1, got {v}")
        if self.save_every < 0:
            raise NavcotError(f"--save-every must be >= 0, got {self.save_every}")
        if self.precision not in ("auto", "no", "bf16", "fp16"):
            raise NavcotError(f"--precision {self.precision!r}: expected auto, no, bf16 or fp16")
        check_tracker(self.report_to)
        if self.resume and self.overwrite:
            raise NavcotError("give --resume (continue the run in --out) or --overwrite (replace it), not both")
        if self.image_size is not None and not 8 <= self.image_size <= 4096:
            raise NavcotError(f"--image-size must be 8..4096 pixels, got {self.image_size}")


def check_batches(global_batch: int, micro_batch: int) -> None:
    """A step takes --global-batch rows, so a micro-batch holds at most that many (the card would say more)."""
    if micro_batch > global_batch:
        raise NavcotError(
            f"--micro-batch {micro_batch} is larger than --global-batch {global_batch} (the rows of one "
            "optimizer step): give a --micro-batch of at most that many"
        )


def _select_episodes(examples, n, seed):
    import numpy as np

    ids = sorted({e.instr_id for e in examples})
    if n >= len(ids):
        return examples
    keep = set(np.random.default_rng(seed).choice(ids, size=n, replace=False).tolist())
    return [e for e in examples if e.instr_id in keep]


def lr_at(step: int, total: int, cfg: FinetuneConfig) -> float:
    """Accessory's adjust_learning_rate: linear warm-up, then half-cycle cosine to min_lr."""
    warm = int(cfg.warmup_frac * total)
    if step < warm:
        return cfg.lr * step / warm
    ratio = (step - warm) / max(1, total - warm)
    return cfg.min_lr + (cfg.lr - cfg.min_lr) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, ratio)))


def _param_groups(model, wd):
    decay, no_decay = [], []
    for n, p in model.named_parameters():
        if p.requires_grad:
            (no_decay if n.endswith(".bias") or n.endswith("norm.weight") else decay).append(p)
    return [{"params": no_decay, "weight_decay": 0.0}, {"params": decay, "weight_decay": wd}]


def finetune(cfg: FinetuneConfig) -> dict:
    """Train, save adapter/model + tokenizer + run card + loss curve into cfg.out; return the run card.

    A new run is written into cfg.out as it goes (its checkpoints are what --resume continues); an
    earlier run there is replaced only with cfg.overwrite, and then the new run is trained in a
    folder beside it and swapped in at the end (`files.atomic.atomic_dir`): a failed run leaves the old one.
    """
    out = Path(cfg.out)
    if (out / "run_card.json").exists() and not (cfg.resume or cfg.overwrite):
        raise NavcotError(
            f"{out}: already holds a finished run (run_card.json); pass --overwrite to replace it, "
            "or pick another --out"
        )
    why = folder_problem(out, cfg.overwrite, resume=cfg.resume)
    if why:
        raise NavcotError(why)
    if cfg.resume:
        check_latest_checkpoint(out)  # one to continue from, and whole
    # every input is read and checked before the model loads and anything is written (a bad --eval
    # line used to fail after training, leaving an unfinished run)
    data = _read_inputs(cfg)
    main = launched_rank()[0] == 0  # only the main process writes
    if cfg.overwrite and main and out.is_dir() and any(p.name != MARKER for p in out.iterdir()):
        with atomic_dir(out, overwrite=True) as work:
            return _finetune(cfg, work, data)
    keep = set(foreign_files(out)) if out.is_dir() else set()  # a resumed run's folder may hold the user's files
    card = _finetune(cfg, out, data)
    if card and main:
        write_marker(out, files=[f for f in all_files(out) if f not in keep], grows=("checkpoints",))
    return card


def _read_inputs(cfg: FinetuneConfig) -> tuple[list, list | None, object]:
    """(train examples, eval examples or None, a VLM's `VisionInputs` or None), each record and shown view
    checked; --init-from holds a trained run."""
    examples = load_examples(cfg.train, cfg.hf_dataset, cfg.hf_split, cfg.tasks)
    if cfg.max_episodes:
        examples = _select_episodes(examples, cfg.max_episodes, cfg.seed)
    held_out = load_examples(cfg.eval, tasks=cfg.tasks) if cfg.eval else None
    if cfg.init_from and Path(cfg.init_from).exists():
        run = read_trained_run(cfg.init_from, "--init-from")
        if run is None:
            find_trained_dir(Path(cfg.init_from))  # says what it expected
        elif cfg.method.method != "full":
            run.check_base(local_model(cfg.model))  # its adapter only fits the base it was trained on
    from ..models.weights.model_files import check_model_files

    # a cut model.safetensors, a config-only folder or one without a tokenizer: one line, not a traceback
    model_dir = resolve_model(cfg.model, "--model")
    check_model_files(model_dir, f"--model {cfg.model}", weights=True, tokenizer=True)
    from .vision_sft import vision_inputs

    return examples, held_out, vision_inputs(cfg, model_dir, examples)


# --------------------------------------------------------------------------- the recipe


def _finetune(cfg: FinetuneConfig, out: Path, data: tuple[list, list | None, object]) -> dict:
    """`finetune`, writing the run into `out` (cfg.out itself, or the folder that replaces it): the
    recipe, a step a line (their order is the RNG's: the seed, then the method's initial weights)."""
    if cfg.quiet:
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()
    model_dir = resolve_model(cfg.model, "--model")
    init_dir = resolve_model(cfg.init_from, "--init-from") if cfg.init_from else None
    check_method(cfg.method.method, read_model_type(model_dir), f"--model {cfg.model}")  # before any data is read
    acc, precision, cuda = _setup_device(cfg, out)
    train_set = _setup_data(cfg, model_dir, data)
    vision = data[2]
    model, optimizer, gc = _setup_model(cfg, acc, precision, cuda, model_dir, init_dir, vision is not None)
    key = resume_key(cfg, precision, "cuda" if cuda else "cpu", vision)
    start, history = resume(cfg, out, model, optimizer, key, acc.is_main_process)
    model, optimizer = acc.prepare(model, optimizer)
    model.train()
    start_tracking(cfg, acc, out)
    train_s, tokens_seen = _train(cfg, out, acc, train_set, model, optimizer, start, history, key)
    acc.wait_for_everyone()
    if not acc.is_main_process:
        return {}
    training = {
        "steps": train_set.total,
        "resumed_from": start,
        "steps_per_epoch": train_set.per_epoch,
        "processes": acc.num_processes,
        "precision": precision,
        "gradient_checkpointing": bool(gc),
        "device": str(acc.device),
        "wall_s": round(train_s, 2),
        "tokens_per_s": round(tokens_seen / train_s, 1) if train_s > 0 else None,
        **tracking_card(cfg),
    }
    trained = acc.unwrap_model(model)
    card = write_run(cfg, out, acc, model_dir, train_set, trained, gc, training, history, key, vision)
    end_tracking(cfg, acc, card["metrics"], train_set.total)
    return card


def _setup_device(cfg: FinetuneConfig, out: Path):
    """(accelerate's Accelerator, the precision --precision auto resolved to, whether on CUDA), torch seeded."""
    import torch
    from accelerate import Accelerator

    cuda = pick_device(cfg.device).startswith("cuda")
    precision = (
        cfg.precision if cfg.precision != "auto" else ("bf16" if cuda and torch.cuda.is_bf16_supported() else "no")
    )
    acc = Accelerator(mixed_precision=precision, cpu=not cuda, **tracker_settings(cfg, out))
    if cfg.global_batch % acc.num_processes:
        raise NavcotError(f"--global-batch {cfg.global_batch} is not divisible by {acc.num_processes} processes")
    torch.manual_seed(cfg.seed)
    if not cuda:
        # Small models trained with weight decay drift into subnormal floats, which x86 CPUs compute
        # many times slower (the demo's 200-step DAP finetune: 663 s, 175 s with this); flush them to 0.
        torch.set_flush_denormal(True)
    return acc, precision, cuda


def _setup_data(cfg: FinetuneConfig, model_dir: Path, data: tuple[list, list | None, object]) -> TrainSet:
    examples, held_out, vision = data
    if vision is None:
        return text_train_set(cfg, model_dir, examples, held_out)
    from .vision_sft import vision_train_set

    return vision_train_set(cfg, model_dir, examples, vision, held_out)


def _setup_model(
    cfg: FinetuneConfig, acc, precision: str, cuda: bool, model_dir: Path, init_dir: Path | None, vision: bool
):
    """(model with the method applied, its AdamW, whether gradient checkpointing is on); a VLM is loaded as
    rollout loads it (`hf_vision.load_vision_model`), the method on its language model."""
    import torch

    base = model_dir
    if init_dir and cfg.method.method == "full":
        base = find_trained_dir(init_dir)  # full: the previous model *is* the base
    half = precision == "bf16" and cfg.method.method != "full"
    dtype = torch.bfloat16 if half else torch.float32
    # straight onto this process's device in the training dtype: no fp32 copy of a 7B on the host
    if vision:
        from ..models.backends.hf_vision import load_vision_model
        from ..models.weights.vision_methods import apply_vision_method

        model = apply_vision_method(
            load_vision_model(base, None, dtype, acc.device)[0], cfg.method, cfg.train_projector
        )
    else:
        from transformers import AutoModelForCausalLM

        model = apply_method(
            AutoModelForCausalLM.from_pretrained(base, dtype=dtype, device_map={"": acc.device}), cfg.method
        )
    for p in model.parameters():  # fp32 master copies of what AdamW updates
        if p.requires_grad and p.dtype != torch.float32:
            p.data = p.data.float()
    if init_dir and cfg.method.method != "full":
        load_trained_into(model, find_trained_dir(init_dir), cfg.method)
    gc = cfg.gradient_checkpointing if cfg.gradient_checkpointing is not None else cuda
    if gc:
        model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
        if hasattr(model, "enable_input_require_grads"):
            model.enable_input_require_grads()
    optimizer = torch.optim.AdamW(_param_groups(model, cfg.weight_decay), lr=cfg.lr, betas=(0.9, 0.95))
    return model, optimizer, gc


def _train(cfg: FinetuneConfig, out: Path, acc, data: TrainSet, model, optimizer, start, history, key):
    """The optimizer steps from `start` on, each appended to `history`, a checkpoint every --save-every
    steps; (seconds, tokens seen)."""
    t0, tokens_seen = time.time(), 0
    quiet = cfg.quiet or not acc.is_main_process
    with progress(data.total, "finetune", quiet, done=start, status="loss -") as advance:
        for step in range(start, data.total):
            step_loss, tokens = _optimizer_step(cfg, acc, data, model, optimizer, step)
            tokens_seen += tokens
            history.append({"step": step + 1, "loss": step_loss, "lr": optimizer.param_groups[0]["lr"]})
            if cfg.report_to != "none":
                acc.log({"train/loss": step_loss, "train/lr": history[-1]["lr"], "train/tokens": tokens}, step=step + 1)
            advance(status=f"loss {step_loss:.3f}")
            if cfg.save_every and (step + 1) % cfg.save_every == 0 and step + 1 < data.total and acc.is_main_process:
                save_checkpoint(out, step + 1, acc.unwrap_model(model), optimizer, history, normalise(key))
    return time.time() - t0, tokens_seen


def _optimizer_step(cfg: FinetuneConfig, acc, data: TrainSet, model, optimizer, step: int) -> tuple[float, int]:
    """One step on global batch `step` (this process's share, in micro-batches); (its loss, tokens seen)."""
    import torch

    world = acc.num_processes
    idx = global_batch_indices(len(data.label_counts), step, cfg.global_batch, cfg.seed)
    n_tok = sum(data.label_counts[i] for i in idx)  # whole global batch
    mine = idx[acc.process_index :: world]
    micro = [mine[j : j + cfg.micro_batch] for j in range(0, len(mine), cfg.micro_batch)]
    for g in optimizer.param_groups:
        g["lr"] = lr_at(step, data.total, cfg)
    loss_sum, tokens = 0.0, 0
    for j, mb in enumerate(micro):
        batch = {k: v.to(acc.device) for k, v in data.batch(mb).items()}
        ids, att, lab = batch.pop("input_ids"), batch.pop("attention_mask"), batch.pop("labels")
        ctx = acc.no_sync(model) if j < len(micro) - 1 else contextlib.nullcontext()
        with ctx, acc.autocast():
            tok_loss = completion_loss(model, ids, att, lab, **batch)  # batch: a VLM's image tensors, or none
            # DDP averages gradients over processes; scale so the sum is over the global batch
            loss = tok_loss * world / n_tok
            acc.backward(loss)
        loss_sum += tok_loss.item()
        tokens += int(att.sum())
    if cfg.grad_clip > 0:
        acc.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], cfg.grad_clip)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return acc.reduce(torch.tensor(loss_sum, device=acc.device), reduction="sum").item() / n_tok, tokens
