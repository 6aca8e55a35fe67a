"""Greedy batched decoding for a local causal LM, with automatic prefix caching.

Why: every NavCoT step prompt begins with the same in-context example, and the prompts of
one episode share its instruction, so most of each prompt was already read by the model
at an earlier step. The released loop reads every prompt whole; here a prompt's key/value
states are reused wherever an earlier prompt had the same tokens, and only the rest
(the options and the history) is prefilled.

As vLLM's automatic prefix caching: a prompt's token ids are cut into blocks of `block`
tokens; a block's KV (all layers) is stored under (its parent block, its tokens), so a block
is found only after the same tokens in the same order — a trie, exact, no hash collisions.
A prompt reuses its longest run of stored blocks, whichever earlier prompt left them;
least-recently-used blocks go first once the store passes `capacity_mb`.

One call of `generate_greedy` keeps the batch in one preallocated key/value buffer (`kv_buffer`),

    row i:  [pad ... | cached_i (copied from the store) | new_i (prefilled now)] -> generated tokens

each row right-aligned, with position ids that count the row's own tokens, so every token
sees exactly the keys it would see alone (padding is masked out). Rows are prefilled in
groups of similar uncached length (a fresh prompt would otherwise make the mostly-cached ones
prefill as wide as it), then decoded together (`decode_loop`); a row leaves once it finishes.
Each decoding step also checks up to `lookahead` draft tokens (`ngram_drafts`, prompt lookup:
what followed the text's last tokens in earlier answers or in the prompt) and keeps those the
model itself picks, so the output is greedy decoding's, in fewer forwards. `control` decides,
per row and step, which tokens are allowed (None: any) and whether the row is done. Whether a
model can be served so at all is checked at load (`loop_support`).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

from .decode_loop import DecodeLoop
from .kv_buffer import Batch, allocate_batch, buffer_cache, cache_kwarg
from .ngram_drafts import NgramPool
from .sampling import Sampling


class DecodeControl(Protocol):
    def allowed(self, row: int, generated: list[int]) -> list[int] | None:
        """Token ids row `row` may write next (None: any token)."""
        ...

    def finished(self, row: int, generated: list[int]) -> bool:
        """Whether the row's continuation is complete (after its last token)."""
        ...


class BlockStore:
    """KV blocks keyed by (parent block id, token ids); LRU past a byte budget."""

    def __init__(self, block: int = 16, capacity_mb: float = 1024):
        self.block = block
        self.capacity = int(capacity_mb * 2**20)
        self._ids: dict[tuple, int] = {}  # (parent id, tokens) -> block id
        self._kv: OrderedDict[int, object] = OrderedDict()  # block id -> tensor (layers, 2, heads, block, dim)
        self._key_of: dict[int, tuple] = {}
        self._next = 1  # 0 is the root
        self.bytes = 0
        self.hit_tokens = self.miss_tokens = 0  # prompt tokens reused / prefilled

    def chain(self, ids: Sequence[int]) -> list[tuple]:
        """The keys of the prompt's full blocks, as far as their parents are known (None after a miss)."""
        keys, parent = [], 0
        for s in range(0, len(ids) - self.block + 1, self.block):
            key = (parent, tuple(ids[s : s + self.block]))
            keys.append(key)
            parent = self._ids.get(key)
            if parent is None:
                break
        return keys

    def match(self, ids: Sequence[int]) -> list:
        """Stored KV tensors of the longest run of leading blocks of `ids` (most recent use refreshed)."""
        out = []
        for key in self.chain(ids):
            bid = self._ids.get(key)
            if bid is None or bid not in self._kv:
                break
            self._kv.move_to_end(bid)
            out.append(self._kv[bid])
        return out

    def add(self, ids: Sequence[int], start_block: int, blocks: list) -> None:
        """Store `blocks` as the prompt's blocks start_block, start_block+1, ..."""
        parent = 0
        for j in range(start_block + len(blocks)):
            key = (parent, tuple(ids[j * self.block : (j + 1) * self.block]))
            bid = self._ids.get(key)
            if bid is None or bid not in self._kv:
                if j < start_block:  # a parent vanished meanwhile: the rest cannot be chained
                    return
                bid = self._next
                self._next += 1
                self._ids[key], self._key_of[bid] = bid, key
                t = blocks[j - start_block]
                self._kv[bid] = t
                self.bytes += t.numel() * t.element_size()
            parent = bid
        self._evict()

    def _evict(self) -> None:
        while self.bytes > self.capacity and self._kv:
            bid, t = self._kv.popitem(last=False)
            self.bytes -= t.numel() * t.element_size()
            self._ids.pop(self._key_of.pop(bid), None)  # its children become unreachable and age out too

    def __len__(self) -> int:
        return len(self._kv)


@dataclass
class GreedyResult:
    tokens: list[list[int]]  # generated ids per row
    last_logits: object | None = None  # (rows, vocab) after the prompt, when max_new_tokens == 0
    forced: set = field(default_factory=set)  # rows where `allowed` overrode the model's first choice


# Rows are prefilled in groups whose uncached tails are within this factor of their group's longest
# (measured best of 2x / 1.5x / 1.25x on R2R): a fresh prompt does not make mostly-cached ones prefill as wide.
PREFILL_GROUP_SPREAD = 1.25


def generate_greedy(
    model,
    prompts: Sequence[Sequence[int]],
    max_new_tokens: int,
    store: BlockStore | None,
    control: DecodeControl | None = None,
    eos_id: int | None = None,
    pad_id: int = 0,
    lookahead: int = 8,
    pool: NgramPool | None = None,
    sampling: Sampling | None = None,
    seeds: Sequence[int] | None = None,
) -> GreedyResult:
    """Greedy continuation of each prompt (token ids); with max_new_tokens == 0, the logits after each prompt.
    With `sampling` (and one seed per prompt) the tokens are drawn instead (`decode_loop`)."""
    import torch

    n = len(prompts)
    block = store.block if store is not None else 1
    # reuse: the longest stored run of blocks, leaving at least one token to prefill
    reused = [store.match(ids)[: (len(ids) - 1) // block] if store is not None else [] for ids in prompts]
    stored = [len(b) * block for b in reused]  # leading tokens whose KV is in the store
    order = sorted(range(n), key=lambda i: len(prompts[i]) - stored[i], reverse=True)
    batch = allocate_batch(model, prompts, order, max_new_tokens)
    kw = cache_kwarg(model)  # `cache` (transformers >= 5.2x) or `past_key_values`
    with torch.inference_mode():
        logits, cached = _prefill(model, kw, batch, reused, [len(prompts[i]) - stored[i] for i in order], pad_id)
        if store is not None:
            store.hit_tokens += cached
            store.miss_tokens += sum(len(ids) for ids in prompts) - cached
            _store_prompt_blocks(store, batch.kv, [prompts[i] for i in order], [stored[i] for i in order], batch.width)
        if max_new_tokens == 0:
            back = torch.empty(n, dtype=torch.long)
            back[torch.tensor(order)] = torch.arange(n)
            return GreedyResult([[] for _ in range(n)], logits[back.to(model.device)].float())
        loop = DecodeLoop(model, kw, batch, control, eos_id, pad_id, max_new_tokens, sampling, seeds)
        gen, forced = loop.run(logits, lookahead, pool)
    if pool is not None:
        for g in gen:
            pool.add(g)
    return GreedyResult(gen, forced=forced)


def _prefill_groups(tails: list[int]) -> list[tuple[int, int]]:
    """Spans [a, b) of rows (sorted by uncached tail, longest first) that prefill together: every tail
    in a span is within PREFILL_GROUP_SPREAD of the span's first."""
    groups, start = [], 0
    for k in range(1, len(tails) + 1):
        if k == len(tails) or PREFILL_GROUP_SPREAD * tails[k] < tails[start]:
            groups.append((start, k))
            start = k
    return groups


def _prefill(model, kw: str | None, batch: Batch, reused: list, tails: list[int], pad_id: int):
    """Prefill every row, group by group: the logits after each prompt (rows in batch order), and how
    many prompt tokens came from the store instead."""
    import torch

    last_logits, cached = [], 0
    for a, b in _prefill_groups(tails):
        logits, c = _prefill_group(model, kw, batch, reused, a, b, tails[a], pad_id)
        last_logits.append(logits)
        cached += c
    return torch.cat(last_logits), cached


def _prefill_group(model, kw: str | None, batch: Batch, reused: list, a: int, b: int, tail: int, pad_id: int):
    """Rows a..b-1: their stored blocks copied in, the last `tail` tokens of each read in one forward."""
    import torch

    new_ids = torch.full((b - a, tail), pad_id, dtype=torch.long)
    pos = torch.zeros((b - a, tail), dtype=torch.long)
    cached = 0
    for r, i in enumerate(batch.order[a:b]):
        ids = batch.prompts[i]
        start = batch.width - len(ids)  # the row's first column
        c = max(0, len(ids) - tail)  # cached tokens used; a shorter tail re-reads some instead of padding
        if c:
            batch.kv[:, :, a + r, :, start : start + c] = torch.cat(reused[i], dim=3)[..., :c, :]
        new_ids[r, tail - (len(ids) - c) :] = torch.tensor(ids[c:])
        pos[r, tail - (len(ids) - c) :] = torch.arange(c, len(ids))
        batch.mask[a + r, start : batch.width] = 1
        cached += c
    cache = buffer_cache(model, batch.kv[:, :, a:b], batch.width - tail)  # views: writes land in kv
    out = model(
        input_ids=new_ids.to(model.device),
        attention_mask=batch.mask[a:b, : batch.width],
        position_ids=pos.to(model.device),
        **{kw: cache},
        use_cache=True,
        logits_to_keep=1,
    )
    return out.logits[:, -1, :], cached


def _store_prompt_blocks(store: BlockStore, kv, prompts, stored, width: int) -> None:
    """Copy each prompt's full blocks that the store lacks out of the batch's buffer (row r = prompts[r])."""
    block = store.block
    for r, ids in enumerate(prompts):
        first, last = stored[r] // block, len(ids) // block
        if last <= first:
            continue
        s = width - len(ids) + first * block  # the cache column of the row's first new block
        e = s + (last - first) * block
        row = kv[:, :, r, :, s:e].clone()  # (L, 2, H, T, D): one copy
        store.add(ids, first, list(row.split(block, dim=3)))  # views of that copy, freed when all of them are evicted
