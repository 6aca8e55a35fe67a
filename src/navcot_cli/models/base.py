"""The one protocol every text-generation backend follows, and a lazy registry.

Like lm-evaluation-harness: a backend is a class with `generate`; it is looked
up by a short name and its module is imported only when first asked for, so
listing the names costs nothing and torch loads only for "hf".
"""

from __future__ import annotations

import importlib
from typing import Protocol, runtime_checkable

from ..errors import NavcotError


@runtime_checkable
class Backend(Protocol):
    #: a string that identifies the model and its decoding settings (cache key part)
    name: str

    def generate(self, prompts: list[str], max_new_tokens: int, stop: list[str] | None = None) -> list[str]:
        """One greedy completion per prompt, cut at the first stop string (not included)."""
        ...


# name -> "module:Class", imported on first use
BACKENDS: dict[str, str] = {
    "hf": "navcot_cli.models.hf_local:HFLocalBackend",
    "openai": "navcot_cli.models.openai_compat:OpenAICompatBackend",
    "fake": "navcot_cli.models.fake:FakeBackend",
}


def register(name: str, target: str) -> None:
    """Add a backend as "package.module:Class" (imported lazily)."""
    BACKENDS[name] = target


def get_backend(name: str, **kwargs) -> Backend:
    target = BACKENDS.get(name)
    if target is None:
        raise NavcotError(f"unknown backend {name!r} (choose from {', '.join(sorted(BACKENDS))})")
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls)(**kwargs)


def cut_at_stop(text: str, stop: list[str] | None) -> str:
    """Truncate at the earliest stop string; the stop string itself is dropped."""
    if not stop:
        return text
    cut = len(text)
    for s in stop:
        i = text.find(s)
        if s and i != -1:
            cut = min(cut, i)
    return text[:cut]
