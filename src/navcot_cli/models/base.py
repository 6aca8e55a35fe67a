"""The one protocol every text-generation backend follows, and a lazy registry.

Like lm-evaluation-harness: a backend is a class looked up by a short name; its module is
imported only when first asked for, so listing the names costs nothing and torch loads only
for "hf". Every stage that asks a model for text (extract-landmarks, rollout) uses it:

    generate(prompts, max_new_tokens, stop=None, letters=None) -> list[Generation]
        one greedy continuation per prompt, cut at the first `stop` string (dropped).
        With `letters` (per prompt, the offered option letters) the token after "Action:"
        is constrained to them where the backend can, and the continuation ends at its
        `Action: X` (kept) -- the end of a NavCoT chain of thought.
    pick_letter(prefixes, letters) -> list[str | None]
        for text that ends with "Action:", the offered letter the model rates highest
        (None: the backend could not rate any, e.g. a server's top logprobs lack them).

Backends: "hf" (a local causal LM, `hf_local`), "openai" (any OpenAI-compatible server: vLLM,
SGLang, llama.cpp, TGI, `openai_compat`), "fake" (deterministic, tests). The stages build theirs
from a checked `spec.BackendSpec` (`spec.build_backend`), loaded on first use.
Letters are matched the same way everywhere: a token "is" letter L when its text, leading
spaces stripped, starts with L and is not followed by a letter or digit ("C", " C", " C.").
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from ..errors import NavcotError
from ..text.parser import ACTION  # a CoT ends at its action, as the parser reads it

# Case-sensitive on purpose: servers stop at "Action:" exactly (`openai_compat`) and the scoring prefix looks for
# it (`decision`); matching "action:" too would constrain answers the other backends leave free (issue 20).
ACTION_OPEN = re.compile(r"Action:\s*$")
LETTER_TOKEN = re.compile(r"^\s*([A-Z])(?![A-Za-z0-9])")
IGNORE = -100  # a label the loss skips (transformers' ignore index): the prompt's tokens and the padding


@dataclass
class Generation:
    text: str  # the continuation, cut at a stop string or after the CoT's `Action: X`
    constrained: bool = False  # the letter after "Action:" was forced among the offered letters


@runtime_checkable
class Backend(Protocol):
    #: identifies the model and its decoding settings (cache keys, rollout fingerprints)
    name: str

    def generate(
        self,
        prompts: Sequence[str],
        max_new_tokens: int,
        stop: list[str] | None = None,
        letters: Sequence[Sequence[str]] | None = None,
    ) -> list[Generation]: ...

    # Optional (rollout --samples / --select verify): generate(..., sampling=Sampling, seeds=[one per prompt])
    # draws instead of decoding greedily, and answer_logprobs(prefixes, answers) -> [[log P(answer | prefix)]].

    def pick_letter(self, prefixes: Sequence[str], letters: Sequence[Sequence[str]]) -> list[str | None]: ...


# name -> "module:Class", imported on first use
BACKENDS: dict[str, str] = {
    "hf": "navcot_cli.models.backends.hf_local:TransformersBackend",
    "hf-vision": "navcot_cli.models.backends.hf_vision:VisionBackend",  # --backend hf on a vision-language model
    "openai": "navcot_cli.models.backends.openai_compat:OpenAIBackend",
    "fake": "navcot_cli.models.backends.fake:FakeBackend",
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


def cut_at_action(text: str) -> str:
    """Keep text up to and including the first `Action: X` (and a directly following '.')."""
    m = ACTION.search(text)
    if not m:
        return text
    end = m.end()
    if text[end : end + 1] == ".":
        end += 1
    return text[:end]


def finish_text(text: str, stop: list[str] | None, letters) -> str:
    """A backend's raw continuation -> what `generate` returns (same rule for every backend)."""
    text = cut_at_stop(text, stop)
    return cut_at_action(text) if letters is not None else text
