"""The slow, always-works decoding path: transformers' own `generate`, with our rules.

For a model our loop (`prefix_cache.generate_greedy`) is not proven on -- a sliding window shorter
than the sequence, hybrid layers, a transformers version whose internals the loop's feature test
rejects -- the local backend decodes with `model.generate` instead: greedy, the whole batch left-padded,
the same `DecodeControl` deciding per row which tokens may come next (a logits processor that masks
all but the offered letters after "Action:") and when the row is done (a per-row stopping criterion).
Same answers as the loop, without the prefix cache or the drafts; the backend says so once.
A vision backend (`hf_vision`) decodes here always, from its processor's tensors (`generate_from_inputs`).
It samples here too (`generate_from_inputs(..., sampling, seeds)`): generate stays greedy and a logits
processor draws each row's token from the row's own seeded generator (`vision_sampling`).
"""

from __future__ import annotations

from collections.abc import Sequence

from .prefix_cache import DecodeControl, GreedyResult
from .sampling import Sampling


def generate_with_transformers(
    model,
    prompts: Sequence[Sequence[int]],
    max_new_tokens: int,
    control: DecodeControl | None = None,
    eos_id: int | None = None,
    pad_id: int = 0,
    sampling: Sampling | None = None,
    seeds: Sequence[int] | None = None,
) -> GreedyResult:
    """Greedy continuation of each prompt (token ids); with max_new_tokens == 0, the logits after each prompt.
    With `sampling` (one seed per row), each row's tokens drawn from its own generator, as in navcot's loop."""
    import torch

    n, W = len(prompts), max(len(p) for p in prompts)
    ids = torch.full((n, W), pad_id, dtype=torch.long)
    mask = torch.zeros((n, W), dtype=torch.long)
    for i, p in enumerate(prompts):  # left padding: generate appends on the right
        ids[i, W - len(p) :] = torch.tensor(list(p), dtype=torch.long)
        mask[i, W - len(p) :] = 1
    return generate_from_inputs(
        model, {"input_ids": ids, "attention_mask": mask}, max_new_tokens, control, eos_id, pad_id, sampling, seeds
    )


# greedy stays greedy: transformers 5 fills every setting a GenerationConfig leaves unset (None) from the
# checkpoint's generation_config.json, whose penalties (Qwen2-VL-Instruct's repetition_penalty 1.05, ...) would
# then change the logits every step; set to what they are without them
NEUTRAL_LOGITS = dict(
    repetition_penalty=1.0,
    encoder_repetition_penalty=1.0,
    no_repeat_ngram_size=0,
    encoder_no_repeat_ngram_size=0,
    min_length=0,
)


def generate_from_inputs(
    model,
    inputs: dict,
    max_new_tokens: int,
    control: DecodeControl | None = None,
    eos_id: int | None = None,
    pad_id: int = 0,
    sampling: Sampling | None = None,
    seeds: Sequence[int] | None = None,
) -> GreedyResult:
    """`generate_with_transformers` from model inputs already made: left-padded `input_ids` (n, W) and
    `attention_mask`, and whatever else the model takes (a processor's `pixel_values`, ...). With `sampling`
    (one seed per row), each row's tokens are drawn from its own generator (`vision_sampling.SampledRows`)."""
    import torch
    from transformers import GenerationConfig

    n, W = inputs["input_ids"].shape
    dev = model.device
    inputs = {k: v.to(dev) if hasattr(v, "to") else v for k, v in inputs.items()}
    # a fresh config: the checkpoint's generation_config (sampling, penalties) must not change greedy decoding
    gcfg = GenerationConfig(
        max_new_tokens=max(1, max_new_tokens),
        do_sample=False,
        num_beams=1,
        eos_token_id=eos_id,
        pad_token_id=pad_id,
        **NEUTRAL_LOGITS,
    )
    if max_new_tokens == 0:
        with torch.inference_mode():
            out = model.generate(
                **inputs,
                generation_config=gcfg,
                output_logits=True,
                return_dict_in_generate=True,
            )
        return GreedyResult([[] for _ in range(n)], out.logits[0].float())

    done: list[list[int] | None] = [None] * n  # a row's tokens once it finished
    forced: set[int] = set()
    extra = {}
    if control is not None or sampling is not None:
        extra = _row_rules(control, done, forced, W, eos_id, sampling, seeds)
    with torch.inference_mode():
        out = model.generate(**inputs, generation_config=gcfg, **extra)
    tokens = []
    for i in range(n):
        gen = done[i] if done[i] is not None else out[i, W:].tolist()
        if eos_id is not None and eos_id in gen:
            gen = gen[: gen.index(eos_id) + 1]
        tokens.append(gen[:max_new_tokens])
    return GreedyResult(tokens, forced=forced)


def _row_rules(control, done: list, forced: set, W: int, eos_id, sampling, seeds) -> dict:
    """generate's logits processor (the offered letters after "Action:", or each row's sampled token) and its
    per-row stopping criterion (eos, or `control` says the row is finished), both writing into done/forced."""
    import torch
    from transformers import LogitsProcessor, LogitsProcessorList, StoppingCriteria, StoppingCriteriaList

    n = len(done)

    class Letters(LogitsProcessor):
        def __call__(self, input_ids, scores):
            for i in range(n):
                allowed = control.allowed(i, input_ids[i, W:].tolist()) if done[i] is None else None
                if allowed:
                    if int(scores[i].argmax()) not in allowed:
                        forced.add(i)
                    keep = scores[i, allowed].clone()
                    scores[i] = float("-inf")
                    scores[i, allowed] = keep
            return scores

    class RowDone(StoppingCriteria):
        def __call__(self, input_ids, scores, **kwargs):
            for i in range(n):
                if done[i] is None:
                    gen = input_ids[i, W:].tolist()
                    if gen and (gen[-1] == eos_id or (control is not None and control.finished(i, gen))):
                        done[i] = gen
            return torch.tensor([d is not None for d in done], device=input_ids.device)

    if sampling is not None:
        from .vision_sampling import SampledRows

        pick = SampledRows(sampling, seeds, control, done, forced, W)
    else:
        pick = Letters()
    return dict(logits_processor=LogitsProcessorList([pick]), stopping_criteria=StoppingCriteriaList([RowDone()]))
