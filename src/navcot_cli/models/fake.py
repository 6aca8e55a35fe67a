"""A deterministic backend for tests: no weights, same prompt -> same text.

By default it answers with a hash-seeded word salad; `responses` maps a prompt
substring to a fixed answer (first match wins), and `calls` records every
prompt so tests can check what reached the model.
"""

from __future__ import annotations

import hashlib

from .base import cut_at_stop

_WORDS = ["door", "hallway", "stairs", "kitchen", "table", "left", "right", "walk", "stop", "bed"]


class FakeBackend:
    def __init__(self, responses: dict[str, str] | None = None, name: str = "fake"):
        self.responses = dict(responses or {})
        self.name = name
        self.calls: list[str] = []

    def _answer(self, prompt: str) -> str:
        for key, text in self.responses.items():
            if key in prompt:
                return text
        h = hashlib.sha256(prompt.encode()).digest()
        return " ".join(_WORDS[b % len(_WORDS)] for b in h[:8])

    def generate(self, prompts: list[str], max_new_tokens: int, stop: list[str] | None = None) -> list[str]:
        self.calls.extend(prompts)
        out = []
        for p in prompts:
            words = self._answer(p).split(" ")
            out.append(cut_at_stop(" ".join(words[:max_new_tokens]), stop))
        return out
