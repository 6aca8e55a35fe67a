"""Sampled chains inside transformers' `generate`: each row's token drawn from the row's own seeded generator.

API (used by `hf_generate.generate_from_inputs` when the vision backend samples)::

    SampledRows(sampling, seeds, control, done, forced, prompt_width)     a logits processor

Why a logits processor and not `do_sample=True`: generate's sampler draws every row from one global RNG, so
a row's text would depend on which rows share its batch. Here `generate` stays greedy, and the processor,
called once per step with every row's float32 logits (rows, V), draws each decoding row's token as the text
backend's loop does (`sampling.sampled_pick`: among the offered letters for a row whose letter is
constrained, else from the step's batched `nucleus_probs`; one generator per row, seeded by
`sampling.row_seed`) and leaves every other logit of the row at -inf, so greedy's argmax writes exactly the
drawn token. A row finished by the stopping criterion (`done[i]`
set) draws nothing more: generate writes pad there and drops it, and its generator is its own anyway.
"""

from __future__ import annotations

from .sampling import Sampling, nucleus_probs, sampled_pick


class SampledRows:
    """What `generate` calls after each forward (a plain callable is all LogitsProcessorList needs)."""

    def __init__(self, sampling: Sampling, seeds, control, done: list, forced: set, prompt_width: int):
        import torch

        if seeds is None:
            raise ValueError("sampling needs one seed per prompt")
        self.sampling, self.control, self.done, self.forced, self.W = sampling, control, done, forced, prompt_width
        self.generators = [torch.Generator().manual_seed(s) for s in seeds]

    def __call__(self, input_ids, scores):  # input_ids (rows, W + written), scores (rows, V) float32
        picks: dict[int, int] = {}
        free = []  # decoding rows without a constraint now: their nucleus is made in one batched call
        for i, gen in enumerate(self.generators):
            if self.done[i] is not None:
                continue
            written = input_ids[i, self.W :].tolist()
            allowed = self.control.allowed(i, written) if self.control is not None else None
            if allowed:
                picks[i], forced = sampled_pick(scores[i], self.sampling, gen, allowed)
                if forced:
                    self.forced.add(i)
            else:
                free.append(i)
        if free:
            probs = nucleus_probs(scores[free], self.sampling)
            for i, row in zip(free, probs):
                picks[i] = sampled_pick(scores[i], self.sampling, self.generators[i], probs=row)[0]
        out = scores.clone()  # finished rows keep their logits: generate writes pad for them whatever they say
        for i, tok in picks.items():
            out[i] = float("-inf")
            out[i, tok] = 0.0
        return out
