"""Sampling and the TFV verifier's answer scores through an OpenAI-compatible server (`rollout --samples`,
`--select verify` with `--backend openai`).

API (used by `openai_compat.OpenAIBackend.generate` / `answer_logprobs`)::

    server_seed(row_seed) -> int                  a row's seed as every server takes it (31 bits)
    sampled_generate(backend, prompts, max_new_tokens, stop, letters, sampling, seeds) -> list[Generation]
    answer_logprobs(backend, prefixes, answers) -> [[log P(answer's first word | prefix)]]
    next_token_top(choice) -> [(token, logprob)]  the first generated token's top logprobs, as either shape says
    check_verifier(flavour, api)                  refuses a route whose answers carry no logprobs

Sampling: the request is the greedy one (`flavours.Flavour.greedy`: every other knob off) with the flavour's
`sampled` fields: temperature, top_p and a seed. The seed of row r is `server_seed(seeds[r])`, and `seeds` come
from `sampling.row_seed(--seed, instr_id, step, sample)`, so a rerun sends the same requests. A decision's
`sampling.draws` rows (one prompt, K samples) are one request with `n` K seeded by its first row where the
flavour honours `n` (vLLM, SGLang, OpenAI), else K requests, each with its row's seed (llama.cpp refuses
n != 1; TGI ignores n). The letter after "Action:" is then asked per sample, constrained by the server as for
greedy, and drawn with that sample's own seed (the local sampler draws it from the offered letters too).

TFV's P(True): one greedy token after the TFV prompt with the flavour's logprob fields (`logprobs` on
completions, `logprobs` + `top_logprobs` on chat, llama.cpp's `n_probs` too); an answer's score is the
log of the summed probability of the offered tokens that spell its first word ("True", " True", "True."), -inf
when none is among the top tokens the server gives. Whether a server repeats a seeded answer is its own
matter
(docs/guide/generate-then-verify.md: vLLM and llama.cpp do on the same build; SGLang only with
--enable-deterministic-inference).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

from ...errors import NavcotError
from ..base import Generation, finish_text


def server_seed(row_seed: int) -> int:
    """A row's 63-bit seed folded to 31 bits: llama.cpp reads a uint32 (and 0xFFFFFFFF means random)."""
    return row_seed % 2**31


def _groups(prompts: Sequence[str], letters, draws: int, one_request: bool) -> list[list[int]]:
    """The rows each request draws: a decision's `draws` rows together where `n` is honoured, else one each."""
    if not one_request or draws <= 1:
        return [[r] for r in range(len(prompts))]
    if len(prompts) % draws:
        raise ValueError(f"{len(prompts)} rows are not runs of {draws} samples")
    groups = [list(range(s, s + draws)) for s in range(0, len(prompts), draws)]
    for g in groups:
        if any(prompts[r] != prompts[g[0]] or (letters and letters[r] != letters[g[0]]) for r in g):
            raise ValueError("the rows of one decision must repeat its prompt and letters")
    return groups


def sampled_generate(backend, prompts, max_new_tokens, stop, letters, sampling, seeds) -> list[Generation]:
    """One sampled continuation per row (see the module docstring); rows keep their order."""
    if seeds is None or len(seeds) != len(prompts):
        raise ValueError("sampling needs one seed per prompt")
    flavour = backend.flavour
    groups = _groups(prompts, letters, sampling.draws, flavour.samples_in_one_request)

    def fields(row: int) -> dict:
        return flavour.sampled(sampling.temperature, sampling.top_p, server_seed(seeds[row]))

    def draw(rows: list[int]) -> list[Generation]:
        p, ls = prompts[rows[0]], (letters[rows[0]] if letters is not None else None)
        step = ls is not None and backend.constrains  # the chain of thought, then the letter it constrains
        route, body = backend.request_body(p, max_new_tokens, ["Action:"] + list(stop or []) if step else stop)
        body.update(fields(rows[0]))
        if len(rows) > 1:
            body["n"] = len(rows)
        out = []
        for r, (text, finish, _) in zip(rows, backend.answer_choices(route, body, len(rows))):
            if step:
                out.append(backend.finish_step(p, ls, text, finish, stop, fields(r)))
            else:
                out.append(Generation(finish_text(text, stop, ls)))
        return out

    gens: list[Generation | None] = [None] * len(prompts)
    for rows, drawn in zip(groups, backend.map_requests(draw, groups)):
        for r, g in zip(rows, drawn):
            gens[r] = g
    return gens  # type: ignore[return-value]


def next_token_top(choice: dict) -> list[tuple[str, float]]:
    """(token, logprob) of the first generated token's most likely tokens: completions' `top_logprobs[0]`
    ({token: logprob}: vLLM, SGLang, OpenAI, llama-cpp-python) or `content[0].top_logprobs` (chat, and
    llama.cpp's own /v1/completions); [] when the answer has none."""
    try:
        lp = choice["logprobs"]
        if "top_logprobs" in lp:
            return [(str(t), float(v)) for t, v in (lp["top_logprobs"][0] or {}).items()]
        return [(str(t["token"]), float(t["logprob"])) for t in lp["content"][0]["top_logprobs"]]
    except (KeyError, IndexError, TypeError, ValueError, AttributeError):
        return []


def _first_word(answer: str) -> str:
    m = re.match(r"\s*(\w+)", answer)
    if m is None:
        raise ValueError(f"answer {answer!r} has no word to score")
    return m.group(1)


def _spells(token: str, word: str) -> bool:
    """The token is the word, with spaces before and punctuation after at most ("True", " True", "True.")."""
    return re.fullmatch(r"\s*" + re.escape(word) + r"[^\w]*", token) is not None


def _logsumexp(values: list[float]) -> float:
    if not values:
        return float("-inf")
    top = max(values)
    return top + math.log(sum(math.exp(v - top) for v in values))


def check_verifier(flavour, api: str) -> None:
    """--select verify reads TFV's P(True) from logprobs: refuse a route whose answers carry none."""
    if flavour.logprob_fields(api, 1) is None:
        other = [a for a in ("completions", "chat") if a in flavour.top_logprobs]
        hint = f": use --api {other[0]}" if other else ""
        raise NavcotError(
            f"--select verify: --server {flavour.name} gives no token logprobs on --api {api}, and TFV reads "
            f"P(True) from them{hint}"
        )


def answer_logprobs(backend, prefixes: list[str], answers: list[str]) -> list[list[float]]:
    """For each prefix, log P(answer's first word) per answer, from one greedy token's top logprobs."""
    check_verifier(backend.flavour, backend.api)
    extra = backend.flavour.logprob_fields(backend.api, backend.top_logprobs)
    words = [_first_word(a) for a in answers]

    def score(prefix: str) -> list[float]:
        route, body = backend.request_body(prefix, 1, extra=extra)
        choice = backend.answer_text(route, body)[2]
        tops = next_token_top(choice)
        if not tops:  # none at all (not merely none that spells an answer): every P(True) would be 0.5, a vote
            raise NavcotError(
                f"--select verify: the server at {backend.base_url} answered {route} without the token logprobs "
                f"--select verify asked for ({', '.join(extra)}); TFV reads P(True) from them: serve the verifier "
                "where logprobs are returned (vLLM, SGLang, llama.cpp), or use --select vote"
            )
        return [_logsumexp([v for t, v in tops if _spells(t, w)]) for w in words]

    return backend.map_requests(score, prefixes)
