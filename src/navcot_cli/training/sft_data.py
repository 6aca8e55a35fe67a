"""SFT records -> token ids with a completion-only loss mask; the deterministic batch order.

A record is one line of `navcot build-sft` output, a `records.SFTSample`:
`{id, instr_id, step, task, prompt, completion, letters, action}`.
The model reads `<s> prompt completion </s>`; labels are -100 on `<s>` and the prompt so the loss
covers the completion (and its `</s>`) only, as in LLaMA2-Accessory's finetuning datasets.

Too long (> max_length tokens): unlike Accessory (which cuts the end, i.e. the target), we drop
prompt tokens from the *left*, after `<s>`: the in-context example goes first, the current
instruction/options/history and the whole target survive.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import NavcotError
from ..models.base import IGNORE
from ..records import SFTSample, read_records

Example = SFTSample  # what the training code calls one record


def load_examples(
    path: str | None = None,
    hf_dataset: str | None = None,
    hf_split: str = "train",
    tasks: tuple[str, ...] | None = None,
) -> list[SFTSample]:
    """Checked records from a JSONL file ('-': standard input) or a `datasets` dataset
    (a save_to_disk folder or a name)."""
    if (path is None) == (hf_dataset is None):
        raise NavcotError("give exactly one of an SFT JSONL file or --hf-dataset")
    if path is not None:
        rows, source = read_records(path, SFTSample), str(path)
    else:
        source = f"{hf_dataset}[{hf_split}]"
        rows = ((ln, SFTSample.from_json(rec, source, ln)) for ln, rec in _hf_rows(hf_dataset, hf_split))
    out = [ex for _, ex in rows if tasks is None or ex.task in tasks]
    if not out:
        raise NavcotError(f"{source}: no records" + (f" with task in {','.join(tasks)}" if tasks else ""))
    return out


def looks_like_local_path(name: str) -> bool:
    """A name meant as a folder on this machine, not a Hub id ("owner/name" or "name")."""
    return name.startswith((".", "/", "~")) or name.count("/") > 1 or name.endswith("/") or Path(name).exists()


def _hf_rows(name: str, split: str):
    """Rows of a `datasets` folder (save_to_disk), or of a Hub dataset when `name` is a Hub id:
    only then does navcot go online, and it says so on stderr."""
    import datasets

    if Path(name).is_dir():
        try:
            ds = datasets.load_from_disk(name)
        except (FileNotFoundError, ValueError) as e:
            raise NavcotError(
                f"--hf-dataset {name}: not a `datasets` folder (save_to_disk): {_first_line(e)}"
            ) from None
        if isinstance(ds, datasets.DatasetDict):
            if split not in ds:
                raise NavcotError(f"{name}: no split '{split}' (has {', '.join(ds)})")
            ds = ds[split]
    elif looks_like_local_path(name):
        raise NavcotError(f"--hf-dataset {name}: folder not found")
    else:
        print(f"--hf-dataset {name}: not a local folder, loading it from the Hugging Face Hub", file=sys.stderr)
        from huggingface_hub.utils import logging as hub_logging

        verbosity = hub_logging.get_verbosity()
        hub_logging.set_verbosity_error()  # not a line per retry
        try:
            ds = datasets.load_dataset(name, split=split)
        except Exception as e:  # offline, unknown id, no such split: one line, not the library's traceback
            raise NavcotError(
                f"--hf-dataset {name}: could not load it from the Hub ({type(e).__name__}: {_first_line(e)})"
            ) from None
        finally:
            hub_logging.set_verbosity(verbosity)
    for i, rec in enumerate(ds, 1):
        yield i, dict(rec)


def data_hash(path: str | None, examples: list[Example]) -> str:
    """sha256 of the file bytes (or of the records when they came from a dataset)."""
    h = hashlib.sha256()
    if path is not None and str(path) != "-":
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    else:
        for ex in examples:
            h.update(f"{ex.id}\t{ex.prompt}\t{ex.completion}\n".encode())
    return h.hexdigest()


def encode(tokenizer, prompt: str, completion: str, max_length: int, _ids=None) -> tuple[list[int], list[int], bool]:
    """(input_ids, labels, truncated): `<s> prompt completion </s>`, labels only on the completion."""
    bos = [tokenizer.bos_token_id] if tokenizer.bos_token_id is not None else []
    p, c = _ids or (
        tokenizer(prompt, add_special_tokens=False)["input_ids"],
        tokenizer(completion, add_special_tokens=False)["input_ids"],
    )
    c = c + [tokenizer.eos_token_id]
    room = max_length - len(bos) - len(c)
    if room < 1:
        raise NavcotError(f"completion of {len(c)} tokens does not fit --max-length {max_length}")
    truncated = len(p) > room
    p = p[len(p) - room :] if truncated else p
    ids = bos + p + c
    labels = [IGNORE] * (len(bos) + len(p)) + c
    return ids, labels, truncated


def collate(batch: list[tuple[list[int], list[int]]], pad_id: int):
    """Right-pad to the longest: input_ids (B, T), attention_mask (B, T), labels (B, T)."""
    import torch

    T = max(len(ids) for ids, _ in batch)
    ids = torch.full((len(batch), T), pad_id, dtype=torch.long)
    lab = torch.full((len(batch), T), IGNORE, dtype=torch.long)
    att = torch.zeros((len(batch), T), dtype=torch.long)
    for i, (x, y) in enumerate(batch):
        ids[i, : len(x)] = torch.tensor(x)
        lab[i, : len(y)] = torch.tensor(y)
        att[i, : len(x)] = 1
    return ids, att, lab


def global_batch_indices(n: int, step: int, global_batch: int, seed: int) -> list[int]:
    """Example indices of optimizer step `step`: a fresh seeded permutation per epoch, last partial batch dropped.

    A pure function of (n, step, seed), so a resumed run sees exactly the batches the unbroken run saw.
    """
    import numpy as np

    per_epoch = max(1, n // global_batch)
    epoch, k = divmod(step, per_epoch)
    perm = np.random.default_rng([seed, epoch]).permutation(n)
    if n < global_batch:  # tiny data: cycle through it
        return [int(perm[(k * global_batch + j) % n]) for j in range(global_batch)]
    return [int(i) for i in perm[k * global_batch : (k + 1) * global_batch]]


@dataclass(frozen=True)
class TrainSet:
    """The training data as finetune's loop reads it, and the schedule it gives."""

    tokenizer: object  # what is saved as the run's tokenizer/ (a VLM's: its processor)
    examples: list  # the records (train)
    held_out: list | None  # the --eval records
    label_counts: list[int]  # loss tokens (the completion and eos) per record
    batch: Callable[[list[int]], dict] = field(repr=False)  # records -> input_ids, attention_mask, labels, ...
    truncated: int  # records whose prompt was cut to --max-length
    per_epoch: int  # optimizer steps per epoch
    total: int  # optimizer steps of the run


def schedule(n: int, global_batch: int, epochs: float, max_steps: int | None) -> tuple[int, int]:
    """(optimizer steps per epoch, steps of the run) for `n` records."""
    per_epoch = max(1, n // global_batch)
    return per_epoch, max_steps or max(1, int(round(epochs * per_epoch)))


def text_train_set(cfg, model_dir: Path, examples: list, held_out: list | None) -> TrainSet:
    """A causal LM's training data: every record tokenized once (`encode_all`), collated per micro-batch."""
    from transformers import AutoTokenizer

    tokenizer = AutoTokenizer.from_pretrained(model_dir)
    if tokenizer.pad_token_id is None:  # real LLaMA tokenizers have none
        tokenizer.pad_token = tokenizer.unk_token or tokenizer.eos_token
    enc = encode_all(tokenizer, examples, cfg.max_length)
    encoded, n_trunc = [(ids, labels) for ids, labels, _ in enc], sum(t for *_, t in enc)

    def batch(rows: list[int]) -> dict:
        ids, att, lab = collate([encoded[i] for i in rows], tokenizer.pad_token_id)
        return {"input_ids": ids, "attention_mask": att, "labels": lab}

    counts = [sum(1 for y in labels if y != IGNORE) for _, labels in encoded]
    per_epoch, total = schedule(len(encoded), cfg.global_batch, cfg.epochs, cfg.max_steps)
    return TrainSet(tokenizer, examples, held_out, counts, batch, n_trunc, per_epoch, total)


def encode_all(tokenizer, examples, max_length: int, chunk: int = 2048):
    """`encode` for many examples, tokenizing in batches (the fast tokenizer runs them in parallel)."""
    out = []
    for j in range(0, len(examples), chunk):
        part = examples[j : j + chunk]
        ps = tokenizer([e.prompt for e in part], add_special_tokens=False)["input_ids"]
        cs = tokenizer([e.completion for e in part], add_special_tokens=False)["input_ids"]
        out += [encode(tokenizer, e.prompt, e.completion, max_length, (p, c)) for e, p, c in zip(part, ps, cs)]
    return out


def _first_line(e: BaseException, limit: int = 160) -> str:
    text = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return text if len(text) <= limit else text[: limit - 1] + "…"


def completion_loss(model, ids, att, lab, **inputs):
    """Summed cross-entropy of the completion tokens of a collated batch (`inputs`: the model's other
    inputs, a VLM's image tensors from `vision_sft.collate_vision`).

    The logits are computed only at the positions that predict a completion token of some row: the
    prompt is most of each row, and its logits were a (B, T, vocabulary) float tensor held for the
    backward (for a 7B model with a 32k vocabulary, 128 KB per position) that no loss term reads. The
    loss is the same sum (the same history to the last digit over 20 steps of the synthetic demo).
    """
    import torch

    targets = lab[:, 1:]
    keep = (targets != IGNORE).any(dim=0).nonzero().squeeze(1)  # positions t whose token t+1 is labelled
    if _accepts_logits_to_keep(model):
        logits = model(input_ids=ids, attention_mask=att, logits_to_keep=keep, **inputs).logits
    else:  # a family whose forward has no logits_to_keep: every position, then the same columns
        logits = model(input_ids=ids, attention_mask=att, **inputs).logits[:, keep]
    return torch.nn.functional.cross_entropy(
        logits.float().reshape(-1, logits.size(-1)), targets[:, keep].reshape(-1), ignore_index=IGNORE, reduction="sum"
    )


def _accepts_logits_to_keep(model) -> bool:
    """Whether the causal LM under a DDP and/or PEFT wrapper takes transformers' `logits_to_keep` argument."""
    import inspect

    inner = getattr(model, "module", model)  # DistributedDataParallel
    inner = inner.get_base_model() if hasattr(inner, "get_base_model") else inner  # PeftModel
    return "logits_to_keep" in inspect.signature(inner.forward).parameters
