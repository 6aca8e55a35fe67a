"""The log-probability a local vision-language model gives each of a few fixed answers after a prompt that shows
views (the TFV verifier's "True." vs "False." after a candidate's image).

API (used by `hf_vision.VisionBackend.answer_logprobs`)::

    vision_answer_logprobs(backend, prefixes, answers) -> list[list[float]]   [prefix][answer]

Each (prefix, answer) is made into tokens exactly as a VLM finetune makes a (prompt, completion) record
(`training.vision_sft.collate_vision`: the prompt through the processor with its views, the completion's tokens
after it, right-padded rows, the image tensors in row order), so the verifier is asked at the tokens it was
trained on; the score is the sum of the answer tokens' log-probabilities (the eos collate adds is not scored),
teacher-forced in one forward per chunk of rows. Nothing is cut: an image cut in half is no image.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

from ...errors import NavcotError
from ...records.view_markers import prompt_views
from ..base import IGNORE
from ..weights.vision_inputs import collate_vision
from .answer_scoring import per_prefix

# rows per forward: a decision's TFV prompts are a few (prefix, answer) pairs, so this only bounds memory
ROWS_PER_FORWARD = 8


class _Pair(NamedTuple):  # what collate_vision reads of a record
    prompt: str
    completion: str


def vision_answer_logprobs(backend, prefixes: Sequence[str], answers: Sequence[str]) -> list[list[float]]:
    """Sum of the answer tokens' log-probabilities for every (prefix, answer) pair, the prefix's views shown."""
    import torch

    if backend.views is None and any(prompt_views(p) for p in prefixes):
        raise NavcotError("a prompt shows view images but the backend has no folder of views (--views)")
    model, model_type = backend.model, backend.model.config.model_type
    pairs = [_Pair(p, a) for p in prefixes for a in answers]
    scores: list[float] = []
    with torch.inference_mode():
        for s in range(0, len(pairs), ROWS_PER_FORWARD):
            batch = collate_vision(
                backend.processor, model_type, pairs[s : s + ROWS_PER_FORWARD], backend.views, backend.image_size
            )
            labels = batch.pop("labels")
            batch = {k: v.to(model.device) if hasattr(v, "to") else v for k, v in batch.items()}
            logits = model(**batch).logits  # (rows, T, V)
            for r in range(labels.shape[0]):
                at = (labels[r] != IGNORE).nonzero().flatten()[:-1]  # the answer's positions, less collate's eos
                # only those positions go to float32: the prompt's full-vocabulary softmax is not needed
                logp = torch.log_softmax(logits[r, at - 1].float(), -1)
                scores.append(float(logp.gather(1, labels[r, at].to(logp.device)[:, None]).sum()))
    return per_prefix(scores, len(prefixes), len(answers))
