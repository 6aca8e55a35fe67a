"""Sampled decoding: temperature and nucleus (top-p) sampling with one seeded generator per prompt.

API (used by the hf backend's decoding loop and by rollout's --samples)::

    Sampling(temperature, top_p, draws=1)        validated when made; draws: a decision's rows per prompt
    sample_token(logits, sampling, generator, allowed=None) -> int
    row_seed(seed, *parts) -> int                a prompt's own seed, from the run's seed and what names the row
    check_sampling_decodes(how)                  refuses a model that decodes with transformers' generate

Why one generator per prompt: the tokens a prompt samples must not depend on which other prompts share its
batch, how the batch is ordered, or how many draft tokens a step checks. Each prompt draws from its own
generator once per token it writes, so the same seed gives the same text however the rollout is batched.
Sampling happens on the CPU (one small row at a time), where torch's generator is the same on every machine.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from ..errors import NavcotError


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

    x = logits.detach().float().cpu() / sampling.temperature
    if allowed:
        keep = torch.full_like(x, float("-inf"))
        keep[allowed] = 0.0
        x = x + keep
    probs = torch.softmax(x, dim=-1)
    if sampling.top_p < 1:
        p, idx = probs.sort(descending=True)
        # the smallest prefix whose mass reaches top_p (the most likely token always stays)
        outside = p.cumsum(0) - p >= sampling.top_p
        p[outside] = 0.0
        probs = torch.zeros_like(probs).scatter_(0, idx, p)
    return int(torch.multinomial(probs, 1, generator=generator))


def check_sampling_decodes(how: str) -> None:
    """Sampling draws in navcot's decoding loop; a model decoded by transformers' generate cannot sample."""
    if how != "loop":
        raise NavcotError(
            f"sampling (--temperature > 0) needs navcot's decoding loop, and this model decodes with "
            f"transformers' generate ({how}); use --temperature 0 --samples 1"
        )
