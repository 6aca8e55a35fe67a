"""One decoding call's key/value buffer, and the cache object that hands it to the model's forward.

Why: transformers' DynamicLayer grows its cache with `torch.cat`, a copy of the whole cache at every
decoding step. `prefix_cache.generate_greedy` instead allocates one buffer for the whole call and lets
the model write into it in place (`buffer_cache`), which is also what lets a row's cached prefix be
copied in from the prefix store, and its new blocks out, with one copy each. Nothing here imports
torch or transformers until it is used.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass
class Batch:
    """One call's rows, each right-aligned: row r holds prompts[order[r]], whose last token is at
    column width - 1, followed by what the row generates."""

    prompts: Sequence[Sequence[int]]
    order: list[int]  # row -> prompt index, longest uncached tail first
    # keys and values of every layer in one tensor (layers, 2, rows, kv heads, columns, head dim), laid
    # out as the prefix store's blocks; layer l reads kv[l, 0] / kv[l, 1]
    kv: object
    mask: object  # (rows, columns): 1 over each row's real tokens
    width: int  # the longest prompt's length


def allocate_batch(model, prompts: Sequence[Sequence[int]], order: list[int], max_new_tokens: int) -> Batch:
    """Zeroed buffers with room for the longest prompt and `max_new_tokens` after it."""
    import torch

    cfg = model.config.get_text_config(decoder=True)
    width = max(len(p) for p in prompts)
    heads = getattr(cfg, "num_key_value_heads", None) or cfg.num_attention_heads
    dim = getattr(cfg, "head_dim", None) or cfg.hidden_size // cfg.num_attention_heads
    shape = (cfg.num_hidden_layers, 2, len(prompts), heads, width + max_new_tokens, dim)
    kv = torch.zeros(shape, dtype=model.dtype, device=model.device)
    mask = torch.zeros((len(prompts), width + max_new_tokens), dtype=torch.long, device=model.device)
    return Batch(prompts, order, kv, mask, width)


def buffer_cache(model, kv, filled: int):
    """A DynamicCache whose layers are views of `kv` (layers, 2, rows, ...), its first `filled` columns
    already written: the forward's new keys and values land in `kv`."""
    from transformers import DynamicCache

    cache = DynamicCache(config=model.config)
    cache.layers = [_buffer_layer(k, v, filled) for k, v in kv]
    return cache


def cache_kwarg(model) -> str | None:
    """The name under which the model's forward takes a Cache (transformers renamed it), or None."""
    import inspect

    base = model.get_base_model() if hasattr(model, "get_base_model") else model  # a peft wrapper: (*args, **kw)
    names = inspect.signature(type(base).forward).parameters  # the class's: an instance may wrap it
    return next((k for k in ("cache", "past_key_values") if k in names), None)


def _buffer_layer_class():
    import torch
    from transformers.cache_utils import DynamicLayer

    class BufferLayer(DynamicLayer):
        """A DynamicLayer over buffers allocated once for the whole call: `update` writes the new
        keys in place (DynamicLayer's `torch.cat` copies the whole cache at every decoding step)."""

        def __init__(self, kbuf, vbuf, filled: int):
            super().__init__()
            self.kbuf, self.vbuf, self.n = kbuf, vbuf, filled
            self.dtype, self.device, self.is_initialized = kbuf.dtype, kbuf.device, True
            self.keys, self.values = kbuf[:, :, :filled], vbuf[:, :, :filled]

        def update(self, key_states, value_states, *args, **kwargs):
            t = key_states.shape[-2]
            self.kbuf[:, :, self.n : self.n + t] = key_states
            self.vbuf[:, :, self.n : self.n + t] = value_states
            self.n += t
            self.keys, self.values = self.kbuf[:, :, : self.n], self.vbuf[:, :, : self.n]
            return self.keys, self.values

        def get_seq_length(self) -> int:
            return self.n

        def batch_select_indices(self, indices) -> None:
            self.kbuf, self.vbuf = self.kbuf[indices], self.vbuf[indices]
            self.keys, self.values = self.kbuf[:, :, : self.n], self.vbuf[:, :, : self.n]

        def grow(self, extra: int) -> None:
            pad = self.kbuf.new_zeros((*self.kbuf.shape[:2], extra, self.kbuf.shape[3]))
            self.kbuf, self.vbuf = torch.cat([self.kbuf, pad], dim=2), torch.cat([self.vbuf, pad], dim=2)
            self.keys, self.values = self.kbuf[:, :, : self.n], self.vbuf[:, :, : self.n]

    return BufferLayer


def _buffer_layer(kbuf, vbuf, filled: int):
    global _BUFFER_LAYER
    if _BUFFER_LAYER is None:
        _BUFFER_LAYER = _buffer_layer_class()  # defined on first use: importing this module loads no torch
    return _BUFFER_LAYER(kbuf, vbuf, filled)


_BUFFER_LAYER = None
