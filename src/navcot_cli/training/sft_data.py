"""SFT records -> token ids with a completion-only loss mask; the deterministic batch order.

A record is one line of `navcot build-sft` output: `{id, instr_id, step, task, prompt, completion}`.
The model reads `<s> prompt completion </s>`; labels are -100 on `<s>` and the prompt so the loss
covers the completion (and its `</s>`) only, as in LLaMA2-Accessory's finetuning datasets.

Too long (> max_length tokens): unlike Accessory (which cuts the end, i.e. the target), we drop
prompt tokens from the *left*, after `<s>`: the in-context example goes first, the current
instruction/options/history and the whole target survive.
"""

from __future__ import annotations

import hashlib
import sys
from dataclasses import dataclass
from pathlib import Path

from ..errors import NavcotError, where

TASKS = ("cot", "fi", "vif", "ap", "dap")
FIELDS = ("id", "instr_id", "step", "task", "prompt", "completion")
IGNORE = -100


@dataclass
class Example:
    id: str
    instr_id: str
    step: int
    task: str
    prompt: str
    completion: str


def _check(rec: dict, source: str, lineno: int | None) -> Example:
    for f in ("prompt", "completion"):
        if not isinstance(rec.get(f), str) or not rec[f].strip():
            raise NavcotError(f"{where(source, lineno, f)} must be a non-empty string")
    if rec.get("task") not in TASKS:
        raise NavcotError(f"{where(source, lineno, 'task')} is {rec.get('task')!r}, expected one of {', '.join(TASKS)}")
    if not isinstance(rec.get("step"), int):
        raise NavcotError(f"{where(source, lineno, 'step')} must be an integer")
    return Example(str(rec["id"]), str(rec["instr_id"]), rec["step"], rec["task"], rec["prompt"], rec["completion"])


def load_examples(path: str | None = None, hf_dataset: str | None = None, hf_split: str = "train",
                  tasks: tuple[str, ...] | None = None) -> list[Example]:
    """Checked records from a JSONL file or a `datasets` dataset (a save_to_disk folder or a name)."""
    from ..jsonl import read_jsonl

    if (path is None) == (hf_dataset is None):
        raise NavcotError("give exactly one of an SFT JSONL file or --hf-dataset")
    if path is not None:
        rows = ((ln, rec) for ln, rec in read_jsonl(path, required=FIELDS))
        source = str(path)
    else:
        rows, source = _hf_rows(hf_dataset, hf_split), f"{hf_dataset}[{hf_split}]"
    out = []
    for ln, rec in rows:
        for f in FIELDS:  # read_jsonl checks this already; a dataset does not
            if f not in rec:
                raise NavcotError(f"{where(source, ln, f)} is missing")
        ex = _check(rec, source, ln)
        if tasks is None or ex.task in tasks:
            out.append(ex)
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
            raise NavcotError(f"--hf-dataset {name}: not a `datasets` folder (save_to_disk): {_first_line(e)}") from None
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
            raise NavcotError(f"--hf-dataset {name}: could not load it from the Hub ({type(e).__name__}: "
                              f"{_first_line(e)})") from None
        finally:
            hub_logging.set_verbosity(verbosity)
    for i, rec in enumerate(ds, 1):
        yield i, dict(rec)


def data_hash(path: str | None, examples: list[Example]) -> str:
    """sha256 of the file bytes (or of the records when they came from a dataset)."""
    h = hashlib.sha256()
    if path is not None:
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
    p, c = _ids or (tokenizer(prompt, add_special_tokens=False)["input_ids"],
                    tokenizer(completion, add_special_tokens=False)["input_ids"])
    c = c + [tokenizer.eos_token_id]
    room = max_length - len(bos) - len(c)
    if room < 1:
        raise NavcotError(f"completion of {len(c)} tokens does not fit --max-length {max_length}")
    truncated = len(p) > room
    p = p[len(p) - room:] if truncated else p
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
    return [int(i) for i in perm[k * global_batch:(k + 1) * global_batch]]


def encode_all(tokenizer, examples, max_length: int, chunk: int = 2048):
    """`encode` for many examples, tokenizing in batches (the fast tokenizer runs them in parallel)."""
    out = []
    for j in range(0, len(examples), chunk):
        part = examples[j:j + chunk]
        ps = tokenizer([e.prompt for e in part], add_special_tokens=False)["input_ids"]
        cs = tokenizer([e.completion for e in part], add_special_tokens=False)["input_ids"]
        out += [encode(tokenizer, e.prompt, e.completion, max_length, (p, c)) for e, p, c in zip(part, ps, cs)]
    return out


def _first_line(e: BaseException, limit: int = 160) -> str:
    text = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return text if len(text) <= limit else text[: limit - 1] + "…"
