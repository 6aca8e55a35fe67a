"""Where and how a model runs: `--device auto`, `--dtype auto`, and what its key/value cache costs.

    auto device: "cuda" when torch sees a GPU, else "cpu"
    auto dtype:  bfloat16 on a GPU that supports it (float16 on one that does not), float32 on CPU

`kv_bytes_per_token` reads only the config (layers x key/value heads x head dim x 2 x dtype bytes), so
the rollout's batch and `--dry-run`'s plan come from `config.json` alone: a 7B Llama in bf16 keeps
32 x 32 x 128 x 2 x 2 = 524,288 bytes (0.5 MiB) per token.
"""

from __future__ import annotations

import os

from ...errors import NavcotError

DTYPES = ("auto", "float32", "bfloat16", "float16")
BYTES = {"float32": 4, "bfloat16": 2, "float16": 2}


def pick_device(device: str | None = "auto", check: bool = True) -> str:
    """ "auto" resolved; with `check`, a CUDA device torch cannot see is an error (not when only
    fingerprinting settings before anything loads)."""
    import torch

    device = (device or "auto").strip()
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if check and device.startswith("cuda") and not torch.cuda.is_available():
        raise NavcotError(f"--device {device}: torch sees no CUDA device here (use --device cpu or auto)")
    return device


def pick_dtype(dtype: str | None, device: str) -> str:
    """The dtype name for `device` ("auto" resolved)."""
    dtype = (dtype or "auto").strip()
    if dtype not in DTYPES:
        raise NavcotError(f"--dtype {dtype!r}: expected one of {', '.join(DTYPES)}")
    if dtype != "auto":
        return dtype
    if device.startswith("cuda"):
        import torch

        return "bfloat16" if not torch.cuda.is_available() or torch.cuda.is_bf16_supported() else "float16"
    return "float32"


def text_config(config):
    """The decoder's config (multimodal configs nest it)."""
    return config.get_text_config(decoder=True) if hasattr(config, "get_text_config") else config


def kv_bytes_per_token(config, dtype: str) -> int:
    """Key + value bytes one token occupies in the cache, all layers."""
    c = text_config(config)
    heads = getattr(c, "num_attention_heads", None) or c.n_head
    kv_heads = getattr(c, "num_key_value_heads", None) or heads
    hidden = getattr(c, "hidden_size", None) or c.n_embd
    head_dim = getattr(c, "head_dim", None) or hidden // heads
    layers = getattr(c, "num_hidden_layers", None) or c.n_layer
    return 2 * layers * kv_heads * head_dim * BYTES[dtype]


def free_memory_bytes(device: str) -> int:
    """Memory the cache may take now: free GPU memory, or the host's available memory."""
    if device.startswith("cuda"):
        import torch

        free, _ = torch.cuda.mem_get_info(torch.device(device))
        return int(free)
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


def rows_for_budget(budget_bytes: float, kv_per_token: int, tokens_per_row: int, cap: int = 256) -> int:
    """How many sequences of `tokens_per_row` fit `budget_bytes` of key/value cache (1 .. cap)."""
    per_row = max(1, kv_per_token * max(1, tokens_per_row))
    return max(1, min(cap, int(budget_bytes // per_row)))


def sliding_window(cfg) -> int | None:
    """The shortest sliding window of a text config's layers (None: every layer attends to everything)."""
    kinds = getattr(cfg, "layer_types", None)
    window = getattr(cfg, "sliding_window", None)
    if kinds is not None:
        return window if "sliding_attention" in kinds else None
    if window and getattr(cfg, "use_sliding_window", True) is not False:
        return window
    return None
