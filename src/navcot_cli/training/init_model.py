"""`navcot init-model`: an embedded Llama backbone with a tokenizer trained on the SFT corpus.

Reads build-sft JSONL (prompt + completion texts), trains a SentencePiece BPE tokenizer (byte
fallback, as LLaMA's) on them and saves a randomly initialised Llama of the chosen size (see
`models/tiny.py` SIZES) as an HF folder, then times a few forward+backward passes at the training
length to report tokens/s on this machine.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import NavcotError
from ..files.folders import folder_problem
from ..files.save_errors import writing
from ..models.weights.tiny import SIZES, count_parameters, make_tiny_llama


@dataclass(frozen=True)
class InitModelConfig:
    sft: tuple[str, ...]
    out: str
    size: str = "small"
    seed: int = 0
    max_texts: int = 20000  # tokenizer training sample (BPE training is quick; cap it anyway)
    bench_seq: int = 400
    bench_batch: int = 4
    bench_steps: int = 3
    overwrite: bool = False  # replace an earlier init-model folder at `out` (never a folder of other files)


def _texts(paths, limit, seed):
    import numpy as np

    from .sft_data import load_examples

    texts = []
    for p in paths:
        texts += [e.prompt + e.completion for e in load_examples(p)]
    if len(texts) > limit:
        keep = np.random.default_rng(seed).choice(len(texts), size=limit, replace=False)
        texts = [texts[i] for i in sorted(keep)]
    return texts


def speed(model_dir: Path, seq: int, batch: int, steps: int) -> dict:
    """Training throughput (forward + backward + AdamW step, all parameters), tokens/s."""
    import torch
    from transformers import AutoModelForCausalLM

    model = AutoModelForCausalLM.from_pretrained(model_dir, dtype=torch.float32)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(0)
    ids = torch.randint(4, model.config.vocab_size, (batch, seq), generator=g)
    times = []
    for i in range(steps + 1):  # first one warms up
        t = time.perf_counter()
        loss = model(input_ids=ids, labels=ids).loss
        loss.backward()
        opt.step()
        opt.zero_grad()
        if i:
            times.append(time.perf_counter() - t)
    s = sorted(times)[len(times) // 2]
    return {"tokens_per_s": round(batch * seq / s, 1), "seq": seq, "batch": batch, "threads": torch.get_num_threads()}


def init_model(cfg: InitModelConfig) -> dict:
    from transformers import AutoModelForCausalLM

    if cfg.size not in SIZES:
        raise NavcotError(f"--size {cfg.size!r}: expected one of {', '.join(SIZES)}")
    why = folder_problem(cfg.out, cfg.overwrite)
    if why:  # before the texts are read
        raise NavcotError(why)
    texts = _texts(cfg.sft, cfg.max_texts, cfg.seed)
    t = time.perf_counter()
    with writing(cfg.out):  # a full disk: one line naming the folder, not safetensors' traceback
        out = make_tiny_llama(cfg.out, texts, seed=cfg.seed, overwrite=cfg.overwrite, **SIZES[cfg.size])
    build_s = time.perf_counter() - t
    model = AutoModelForCausalLM.from_pretrained(out)
    _, total = count_parameters(model)
    emb = model.get_input_embeddings().weight.numel() + model.get_output_embeddings().weight.numel()
    c = model.config
    return {
        "out": str(out),
        "size": cfg.size,
        "parameters": total,
        "non_embedding_parameters": total - emb,
        "vocab_size": c.vocab_size,
        "hidden_size": c.hidden_size,
        "layers": c.num_hidden_layers,
        "heads": c.num_attention_heads,
        "intermediate_size": c.intermediate_size,
        "tokenizer_texts": len(texts),
        "build_s": round(build_s, 2),
        "train_speed": speed(out, cfg.bench_seq, cfg.bench_batch, cfg.bench_steps) if cfg.bench_steps else None,
    }
