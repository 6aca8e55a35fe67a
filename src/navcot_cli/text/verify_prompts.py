"""The two verifier prompts of generate-then-verify (DV-VLN, Li et al. 2026, arXiv 2601.18492), in NavCoT's format.

API (used by build-sft's tfv/mev tasks and by rollout's --select verify)::

    tfv_prompt(instruction, options, history, candidate, observation_last=False) -> str    "True." or "False."
    tfv_target(is_right) -> "True." | "False."
    mask_entity(instruction, entity) -> instruction with the first whole-word match replaced by [MASK], or None
    mev_prompt(masked_instruction, options, history, candidate, observation_last=False) -> str    the masked entity
    mev_target(entity) -> "<entity>."
    choose_masked_entity(landmarks, imaginations) -> the landmark to mask at this step, or None

True-False Verification (TFV) asks whether taking the candidate option conforms to the instruction, the history
and the observation. Masked-Entity Verification (MEV) hides one landmark of the instruction and asks the model to
name it, assuming the candidate is taken: a candidate that leads where the instruction goes makes the hidden
landmark recoverable from what that option shows.

The paper describes both channels but its prompt wording is not reproduced here (navcot could not read it
offline); these prompts keep NavCoT's `Input: ... Output:` shape so one finetuned model can learn CoT, TFV and
MEV side by side, and they name the candidate by its letter *and* its text, so the verifier need not look it up.
Which landmark MEV hides is navcot's choice, stated in `choose_masked_entity`.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence

from .imagination import words
from .options import Option
from .prompts import observation_text, step_input

MASK = "[MASK]"
TRUE, FALSE = "True", "False"


def _context(instruction: str, options: Sequence[Option], history: str, observation_last: bool) -> str:
    """The CoT query's Input line, in the field order of the template the model was trained with."""
    return step_input(instruction, observation_text(options), history, observation_last)


def tfv_prompt(
    instruction: str, options: Sequence[Option], history: str, candidate: Option, observation_last: bool = False
) -> str:
    """Does taking `candidate` follow the instruction? The model's next word is True or False."""
    return (
        f"{_context(instruction, options, history, observation_last)} Candidate: {candidate.line()}.\n"
        "Question: does taking the candidate follow the instruction? Answer True or False.\nOutput: "
    )


def tfv_target(is_right: bool) -> str:
    return f"{TRUE if is_right else FALSE}."


def mask_entity(instruction: str, entity: str) -> str | None:
    """The instruction with the first whole-word, case-insensitive occurrence of `entity` masked; None if absent."""
    entity = " ".join(entity.split())
    if not entity:
        return None
    pattern = r"(?<![\w])" + r"\s+".join(map(re.escape, entity.split())) + r"(?![\w])"
    m = re.search(pattern, instruction, flags=re.IGNORECASE)
    if m is None:
        return None
    return instruction[: m.start()] + MASK + instruction[m.end() :]


def mev_prompt(
    masked_instruction: str, options: Sequence[Option], history: str, candidate: Option, observation_last: bool = False
) -> str:
    """Name the masked landmark, assuming `candidate` is taken; the model's text is the landmark."""
    return (
        f"{_context(masked_instruction, options, history, observation_last)} Candidate: {candidate.line()}.\n"
        f"Question: taking the candidate, what is {MASK}?\nOutput: "
    )


def mev_target(entity: str) -> str:
    return " ".join(entity.split()).rstrip(".") + "."


def mev_recovered(answer: str, entity: str) -> bool:
    """The model's MEV answer names the masked entity (its first line, normalised, equals the entity's)."""
    first = answer.strip().splitlines()[0] if answer.strip() else ""
    return words(first) == words(entity) != ""


def choose_masked_entity(landmarks: Sequence[str], imaginations: Sequence[str | None]) -> str | None:
    """The landmark MEV hides at a step: the one the sampled imaginations name most often (ties: the earlier
    landmark in the instruction), else the instruction's first landmark; None without landmarks.

    The sampled chains say which part of the instruction the agent believes comes next; hiding that
    landmark asks each candidate to account for exactly it.
    """
    marks = [" ".join(x.split()) for x in landmarks if x and x.strip()]
    if not marks:
        return None
    named = Counter(words(i) for i in imaginations if i)
    score = [(named.get(words(m), 0), -k) for k, m in enumerate(marks)]
    best = max(range(len(marks)), key=lambda k: score[k])
    return marks[best]
