"""Rows per decoding call: how many sequences' key/value cache and activations fit a memory budget.

One formula for the rollout (`hf_local.TransformersBackend.rows_per_call`, on the loaded model) and
its `--dry-run` plan (`plan.rollout_plan`, from the config alone), so the plan states the batch the
run uses.
"""

from __future__ import annotations

from .placement import kv_bytes_per_token, rows_for_budget, text_config


def decode_budget(free_bytes: float, memory_fraction: float, prefix_room: float) -> float:
    """Bytes the rows may take: a fraction of the memory free once the weights are in, less what the
    prefix store may still grow by."""
    return memory_fraction * free_bytes - prefix_room


def tokens_per_row(longest: int, max_new_tokens: int, lookahead: int) -> int:
    """Cache columns one row holds: its prompt, the new tokens and their rejected drafts."""
    return longest + max_new_tokens * (1 + lookahead)


def decode_rows(
    config, dtype: str, budget: float, longest: int, max_new_tokens: int, lookahead: int, cap: int | None = None
) -> int:
    """Rows whose key/value cache plus prefill activations and draft logits fit `budget` (at most `cap`)."""
    c = text_config(config)
    b = 2 if dtype != "float32" else 4
    hidden = getattr(c, "hidden_size", 0) or 0
    inter = getattr(c, "intermediate_size", None) or 4 * hidden
    vocab = getattr(c, "vocab_size", 0) or 0
    tokens = tokens_per_row(longest, max_new_tokens, lookahead)
    per_row_extra = longest * (4 * hidden + 2 * inter) * b + (1 + lookahead) * vocab * 4
    rows = rows_for_budget(budget, kv_bytes_per_token(c, dtype) + per_row_extra // max(1, tokens), tokens)
    return min(rows, cap) if cap else rows
