"""A caching wrapper for any backend, keyed by a hash of the request.

As in lm-evaluation-harness: each (backend name, prompt, max_new_tokens, stop)
is hashed; answers are appended to a JSONL file so a rerun, or a crash and
rerun, never asks the model twice. The inner backend is built by a factory
only on the first cache miss: a full cache hit loads no model at all.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

from ...errors import NavcotError, where
from ...files.reads import read_jsonl
from ...files.resumable import ResumableWriter
from ..base import Backend, Generation


def request_key(name: str, prompt: str, max_new_tokens: int, stop: list[str] | None, letters=None) -> str:
    parts = [name, prompt, max_new_tokens, list(stop or [])] + ([list(letters)] if letters is not None else [])
    blob = json.dumps(parts, ensure_ascii=False)
    return hashlib.sha256(blob.encode()).hexdigest()


class CachingBackend:
    """`settings` (the inner backend's fingerprint: model by content hash, dtype, device, ...)
    go into the cache's run card `<cache>.run.json`; a cache made with other settings is refused,
    naming the setting, unless `overwrite` starts it again. A bad line in the middle of the cache
    is an error naming it (no paid answer is ever dropped); a torn last line is redone."""

    def __init__(
        self,
        factory: Callable[[], Backend],
        name: str,
        cache_path: str | Path,
        settings: dict | None = None,
        overwrite: bool = False,
    ):
        self._factory = factory
        self._inner: Backend | None = None
        self.name = name
        self.settings = dict(settings) if settings is not None else {"backend": name}
        self.hits = self.misses = 0
        self._writer = ResumableWriter(
            cache_path,
            key_fn=lambda r: r["key"],
            settings={"stage": "model-answer-cache", **self.settings},
            overwrite=overwrite,
        )
        self._answers: dict[str, str] = {}
        try:
            for lineno, rec in read_jsonl(cache_path, required=("key", "output")):
                if not isinstance(rec["output"], str):
                    raise NavcotError(f"{where(cache_path, lineno, 'output')} must be a string")
                self._answers[rec["key"]] = rec["output"]
        except BaseException:
            self._writer.close()
            raise

    @property
    def loaded(self) -> bool:
        return self._inner is not None

    def _load(self) -> Backend:
        if self._inner is None:
            self._inner = self._factory()
        return self._inner

    def generate(self, prompts, max_new_tokens, stop=None, letters=None) -> list[Generation]:
        keys = [
            request_key(self.name, p, max_new_tokens, stop, letters[i] if letters is not None else None)
            for i, p in enumerate(prompts)
        ]
        todo = [i for i, k in enumerate(keys) if k not in self._answers]
        # duplicates inside one batch are asked once
        uniq: dict[str, int] = {}
        for i in todo:
            uniq.setdefault(keys[i], i)
        self.hits += len(prompts) - len(todo)
        self.misses += len(uniq)
        if uniq:
            idx = list(uniq.values())
            outs = self._load().generate(
                [prompts[i] for i in idx],
                max_new_tokens,
                stop,
                [letters[i] for i in idx] if letters is not None else None,
            )
            for i, out in zip(idx, outs):
                self._answers[keys[i]] = out.text
                self._writer.write({"key": keys[i], "prompt": prompts[i], "output": out.text})
        return [Generation(self._answers[k]) for k in keys]

    def pick_letter(self, prefixes, letters):
        return self._load().pick_letter(prefixes, letters)  # not cached: only rollout asks, and it has no cache

    def close(self) -> None:
        self._writer.close(drop_if_new_and_empty=True)  # a cache this run made and put nothing in goes again
