"""A deterministic backend for tests: no weights, same prompt -> same text.

`respond(prompt) -> text` answers (default: `responses`, a map from a prompt substring to a
fixed answer, first match wins, else a hash-seeded word salad of `max_new_tokens` words);
`pick(prefix, letters) -> letter` rates letters (default: the first). `calls` records every
prompt and `batches` counts generate() calls, so tests can check what reached the model.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence

from ..base import Generation, finish_text

_WORDS = ["door", "hallway", "stairs", "kitchen", "table", "left", "right", "walk", "stop", "bed"]


class FakeBackend:
    def __init__(
        self,
        responses: dict[str, str] | None = None,
        name: str = "fake",
        respond: Callable[[str], str] | None = None,
        pick: Callable[[str, Sequence[str]], str | None] | None = None,
    ):
        self.responses = dict(responses or {})
        self.name = name
        self.settings = {
            "backend": "fake",
            "name": name,
            "responses": self.responses,
        }  # `respond`/`pick`: the test's own
        self.respond = respond
        self.pick = pick or (lambda prefix, letters: letters[0])
        self.calls: list[str] = []
        self.batches = 0

    def _answer(self, prompt: str, max_new_tokens: int) -> str:
        if self.respond is not None:
            return self.respond(prompt)
        for key, text in self.responses.items():
            if key in prompt:
                return " ".join(text.split(" ")[:max_new_tokens])
        h = hashlib.sha256(prompt.encode()).digest()
        return " ".join(_WORDS[b % len(_WORDS)] for b in h[: min(8, max_new_tokens)])

    def generate(self, prompts, max_new_tokens, stop=None, letters=None) -> list[Generation]:
        self.calls.extend(prompts)
        self.batches += 1
        return [Generation(finish_text(self._answer(p, max_new_tokens), stop, letters)) for p in prompts]

    def pick_letter(self, prefixes, letters) -> list[str | None]:
        return [self.pick(p, ls) for p, ls in zip(prefixes, letters)]
