"""A caching wrapper for any backend, keyed by a hash of the request.

As in lm-evaluation-harness: each (backend name, prompt, max_new_tokens, stop)
is hashed; answers are appended to a JSONL file so a rerun, or a crash and
rerun, never asks the model twice. The inner backend is built by a factory
only on the first cache miss: a full cache hit loads no model at all.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Callable

from ..jsonl import ResumableWriter
from .base import Backend


def request_key(name: str, prompt: str, max_new_tokens: int, stop: list[str] | None) -> str:
    blob = json.dumps([name, prompt, max_new_tokens, list(stop or [])], ensure_ascii=False)
    return hashlib.sha256(blob.encode()).hexdigest()


class CachingBackend:
    def __init__(self, factory: Callable[[], Backend], name: str, cache_path: str | Path):
        self._factory = factory
        self._inner: Backend | None = None
        self.name = name
        self.hits = self.misses = 0
        self._writer = ResumableWriter(cache_path, key_fn=lambda r: r["key"])
        self._answers: dict[str, str] = {}
        with open(cache_path, encoding="utf-8") as f:
            for line in f:
                rec = json.loads(line)
                self._answers[rec["key"]] = rec["output"]

    @property
    def loaded(self) -> bool:
        return self._inner is not None

    def generate(self, prompts: list[str], max_new_tokens: int, stop: list[str] | None = None) -> list[str]:
        keys = [request_key(self.name, p, max_new_tokens, stop) for p in prompts]
        todo = [i for i, k in enumerate(keys) if k not in self._answers]
        # duplicates inside one batch are asked once
        uniq: dict[str, int] = {}
        for i in todo:
            uniq.setdefault(keys[i], i)
        self.hits += len(prompts) - len(todo)
        self.misses += len(uniq)
        if uniq:
            if self._inner is None:
                self._inner = self._factory()
            idx = list(uniq.values())
            outs = self._inner.generate([prompts[i] for i in idx], max_new_tokens, stop)
            for i, out in zip(idx, outs):
                self._answers[keys[i]] = out
                self._writer.write({"key": keys[i], "prompt": prompts[i], "output": out})
        return [self._answers[k] for k in keys]

    def close(self) -> None:
        self._writer.close()
