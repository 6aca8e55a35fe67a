"""Sampled decoding: temperature and nucleus (top-p) sampling with one seeded generator per prompt.

API (used by the hf backend's decoding loop, transformers' generate through `vision_sampling.SampledRows`
for the models the loop does not run, and rollout's --samples)::

    Sampling(temperature, top_p, draws=1)        validated when made; draws: a decision's rows per prompt
    sample_token(logits, sampling, generator, allowed=None) -> int
    nucleus_probs(logits, sampling) -> probs     batched: every row and draft position of a step at once
    draw(probs_row, generator) -> int            multinomial's one-sample draw, from a row of nucleus_probs
    sampled_pick(logits, sampling, generator, allowed=None, probs=None) -> (token, forced)
    row_seed(seed, *parts) -> int                a prompt's own seed, from the run's seed and what names the row

Why one generator per prompt: the tokens a prompt samples must not depend on which other prompts share its
batch, how the batch is ordered, or how many draft tokens a step checks. Each prompt draws from its own
generator once per token it writes, so the same seed gives the same text however the rollout is batched.
Sampling happens on the CPU (one small row at a time), where torch's generator is the same on every machine.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from ...errors import NavcotError


@dataclass(frozen=True)
class Sampling:
    temperature: float = 1.0
    top_p: float = 1.0
    # the rows come in runs of `draws` copies of one prompt (one decision's samples): a server that takes `n`
    # draws a run in one request (`models.server_sampling`); the local sampler draws every row alike
    draws: int = 1

    def __post_init__(self):
        if not self.temperature > 0 or self.temperature != self.temperature:
            raise NavcotError(f"--temperature must be > 0 for sampling, got {self.temperature}")
        if not 0 < self.top_p <= 1:
            raise NavcotError(f"--top-p must be in (0, 1], got {self.top_p}")
        if self.draws < 1:
            raise NavcotError(f"--samples must be >= 1, got {self.draws}")


def row_seed(seed: int, *parts) -> int:
    """A 63-bit seed for one sampled row, from the run's seed and the row's names (episode, step, sample)."""
    digest = hashlib.sha256(repr((seed, *parts)).encode()).digest()
    return int.from_bytes(digest[:8], "big") >> 1


def sample_token(logits, sampling: Sampling, generator, allowed: list[int] | None = None) -> int:
    """One token drawn from softmax(logits / T), restricted to `allowed` and to the top-p nucleus."""
    import torch

    x = logits.detach().float().cpu()
    if allowed:
        keep = torch.full_like(x, float("-inf"))
        keep[allowed] = 0.0
        x = x + keep
    return draw(nucleus_probs(x, sampling), generator)


# The nucleus is looked for among each row's most likely tokens first: a top-k is a tenth of a full sort's cost
# on a CPU, and a trained model's nucleus is a few tokens. Rows whose top NUCLEUS_FIRST_LOOK do not reach top_p
# are sorted whole.
NUCLEUS_FIRST_LOOK = 64


def nucleus_probs(logits, sampling: Sampling):
    """softmax(logits / T) over the last dimension, zero outside each row's top-p nucleus (the smallest prefix of
    the tokens by probability whose mass reaches top_p; the most likely token always stays); any leading shape,
    so one call serves every row and draft position a decoding step read."""
    import torch

    probs = torch.softmax(logits.detach().float().cpu() / sampling.temperature, dim=-1)
    if sampling.top_p >= 1:
        return probs
    flat = probs.reshape(-1, probs.shape[-1])
    p, idx = flat.topk(min(NUCLEUS_FIRST_LOOK, flat.shape[-1]), dim=-1)
    mass = p.cumsum(-1)
    # past the first look every token is outside when its mass already reaches top_p (the sums only grow)
    wide = mass[:, -1] < sampling.top_p
    p[mass - p >= sampling.top_p] = 0.0
    kept = torch.zeros_like(flat).scatter_(-1, idx, p)
    if wide.any():
        p, idx = flat[wide].sort(dim=-1, descending=True)
        p[p.cumsum(-1) - p >= sampling.top_p] = 0.0
        kept[wide] = torch.zeros_like(p).scatter_(-1, idx, p)
    return kept.reshape(probs.shape)


def draw(probs, generator) -> int:
    """One token from a row of `nucleus_probs`: torch.multinomial(probs, 1)'s own one-sample draw (the argmax of
    probs / Exp(1) noise from the generator), written out so the probabilities can be made for a whole batch at
    once and each row still draws exactly what multinomial would."""
    import torch

    noise = torch.empty_like(probs).exponential_(1, generator=generator)
    return int((probs / noise).argmax())


def sampled_pick(
    logits, sampling: Sampling, generator, allowed: list[int] | None = None, probs=None
) -> tuple[int, bool]:
    """A row's sampled token and whether the constraint changed the model's own first choice: with `allowed`
    (the offered letters) drawn among them; else from `probs` (the row's `nucleus_probs`, made beforehand for a
    whole step) when given. The one rule of the text backend's loop and the vision backend's processor."""
    if allowed or probs is None:
        forced = bool(allowed) and int(logits.argmax()) not in allowed
        return sample_token(logits, sampling, generator, allowed), forced
    return draw(probs, generator), False
