"""One decision per prompt: the model's answer resolved to one of the offered letters, never at random.

Each step's `resolution` says how its letter was chosen:
  parsed       the CoT parsed and its action is an offered letter
  constrained  the letter after "Action:" was forced among the options (a logits mask in the decoding
               loop; on a server, every letter comes from a request the server constrains)
  scored       no usable action: the model's best offered letter after "...Action:"
  similarity   llm-clip: the option whose text is nearest the imagination (`TextSimilarity`)
  forced_stop  the step limit (made by `agent.step_batch`, no model call)
  fallback_stop  a server that cannot constrain (OpenAI's API without the letters' token ids) had no
               offered letter in its top logprobs (counted)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..records import ParsedAnswer, SampledChain, Selection


@dataclass
class Decision:
    raw_output: str
    parsed: ParsedAnswer
    action: str
    resolution: str
    samples: tuple[SampledChain, ...] | None = None  # sampled: every chain, resolved (navigation.sampled)
    selection: Selection | None = None  # and how one was chosen


def _prefix_for_letter(prompt: str, text: str) -> str:
    """Text that ends right after "Action:", for scoring the letters."""
    k = text.find("Action:")
    if k >= 0:
        return prompt + text[: k + len("Action:")]
    body = text.rstrip()
    sep = " " if body and not body.endswith("\n") else ""
    return prompt + body + sep + "Action:"


def decide(
    backend,
    prompts: Sequence[str],
    options: Sequence[Sequence],
    mode: str,
    max_new_tokens: int,
    similarity=None,
    gens=None,
) -> list[Decision]:
    """Resolve each prompt to one offered letter (see the module docstring for the resolutions)."""
    from ..text.parser import parse_cot

    letters = [[o.letter for o in opts] for opts in options]
    if gens is None:
        gens = backend.generate(list(prompts), max_new_tokens, letters=letters)
    out: list[Decision | None] = [None] * len(prompts)
    to_score = []
    for i, (g, ls) in enumerate(zip(gens, letters)):
        p = parsed = parse_cot(g.text, ls, expect_cot=mode in ("navcot", "llm-clip"))
        if mode == "llm-clip" and p.imagination:
            best = similarity.best(p.imagination, [o.caption or o.text for o in options[i]])
            out[i] = Decision(g.text, parsed, options[i][best].letter, "similarity")
        elif p.action in ls:
            out[i] = Decision(g.text, parsed, p.action, "constrained" if g.constrained else "parsed")
        else:
            out[i] = Decision(g.text, parsed, "", "scored")
            to_score.append(i)
    if to_score:
        picks = backend.pick_letter(
            [_prefix_for_letter(prompts[i], gens[i].text) for i in to_score], [letters[i] for i in to_score]
        )
        for i, L in zip(to_score, picks):
            if L in letters[i]:
                out[i].action = L
            else:  # deterministic and counted; only a remote server without the letters can get here
                out[i].action, out[i].resolution = "A", "fallback_stop"
    return out  # type: ignore[return-value]


class TextSimilarity:
    """llm-clip: the option nearest the imagination by sentence embeddings (label-imagination's
    `SentenceEmbedder`, MiniLM by default); each distinct text is embedded once per rollout."""

    def __init__(self, model_dir: str | None = None):
        from ..models.weights.embedders import SentenceEmbedder

        self.embedder = SentenceEmbedder(model_dir)
        self._cache: dict[str, object] = {}

    def _embed(self, texts: list[str]):
        import numpy as np

        new = [t for t in dict.fromkeys(texts) if t not in self._cache]
        if new:
            self._cache.update(zip(new, self.embedder.encode_text(new)))
        return np.stack([self._cache[t] for t in texts])

    def best(self, query: str, candidates: list[str]) -> int:
        import numpy as np

        return int(np.argmax(self._embed(candidates) @ self._embed([query])[0]))  # ties: the first (stop)


NO_PARSE = ParsedAnswer(None, None, None, "not_asked")  # a decision the model was not asked for
