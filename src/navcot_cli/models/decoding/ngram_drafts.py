"""Draft tokens for `prefix_cache.generate_greedy`, guessed by n-gram lookup (prompt lookup decoding).

Why: a NavCoT answer repeats the wording of the in-context example and of earlier answers, so what
followed the text's last few tokens where they occurred before is often what the model writes next.
The decoding loop checks such a guess in one forward and keeps only the tokens the model itself picks,
so a wrong guess costs nothing but the wider forward. `NgramPool` remembers the answers written so far
(across calls); `PromptLookup` guesses for one row from the pool, its prompt and its own answer.
"""

from __future__ import annotations

from collections.abc import Sequence


class NgramPool:
    """The answers written so far, indexed by n-gram: where a text's last tokens occurred in an earlier
    answer, what followed there is a good guess (LADE's n-gram pool; the CoT answers share a template)."""

    def __init__(self, max_ngram: int = 3, keep: int = 4096):
        self.max_ngram, self.keep = max_ngram, keep
        self.index: dict[tuple, tuple[tuple, int]] = {}  # n-gram -> (answer, end of its latest occurrence)

    def add(self, seq: Sequence[int]) -> None:
        seq = tuple(seq)
        for e in range(1, len(seq)):
            for n in range(1, min(self.max_ngram, e) + 1):
                self.index.pop(seq[e - n : e], None)  # re-inserted at the end: the order is of last use
                self.index[seq[e - n : e]] = (seq, e)
        if len(self.index) > self.keep:  # dicts keep insertion order: drop the least recently seen n-grams
            for key in list(self.index)[: len(self.index) - self.keep]:
                del self.index[key]

    def lookup(self, tail: tuple, k: int) -> list[int]:
        hit = self.index.get(tail)
        return list(hit[0][hit[1] : hit[1] + k]) if hit else []


class PromptLookup:
    """Draft tokens (as transformers' prompt lookup decoding): what followed the latest earlier
    occurrence of the text's last 3, else 2, else 1 tokens -- in earlier answers (the pool) first,
    then in this prompt (the in-context example's wording) or this answer."""

    def __init__(self, prompt: Sequence[int], pool: NgramPool | None, max_ngram: int = 3):
        self.prompt, self.pool, self.max_ngram = list(prompt), pool, max_ngram
        self.index: dict[tuple, int] = {}  # n-gram -> where its latest earlier occurrence ends
        self.indexed = 0  # n-grams ending before this position are indexed

    def propose(self, gen: list[int], k: int) -> list[int]:
        if k <= 0:
            return []
        ctx = self.prompt + gen
        for e in range(max(1, self.indexed), len(ctx)):  # index n-grams whose continuation is known
            for n in range(1, min(self.max_ngram, e) + 1):
                self.index[tuple(ctx[e - n : e])] = e
        self.indexed = len(ctx)
        for n in range(min(self.max_ngram, len(ctx)), 0, -1):
            tail = tuple(ctx[-n:])
            if n <= len(gen) and self.pool is not None:  # the pool knows answers, not prompts
                d = self.pool.lookup(tail, k)
                if d:
                    return d
            e = self.index.get(tail)
            if e is not None:
                return ctx[e : e + k]
        return []
