"""The records one expert step gives, per task (`build_sft`'s module docstring says what each task asks).

`step_samples(ep, step, tasks, label, template)` yields one `records.SFTSample` per task (tfv two, vif_all
one per move option); `ExpertStep` is what teacher forcing hands it: where the agent stands, the options on
offer, the expert's and the History field.
"""

from __future__ import annotations

import random
import re
from collections.abc import Iterator
from dataclasses import dataclass

from ..datasets import Episode
from ..env.geometry import AgentState
from ..labelling.landmark_vocabulary import STOPWORDS
from ..records import SFTSample
from ..text.options import Option
from ..text.prompts import (
    TEMPLATES,
    build_step_prompt,
    cot_target,
    dap_target,
    dap_template,
    filtered_text,
    imagination_text,
)
from ..text.verify_prompts import mask_entity, mev_prompt, mev_target, tfv_prompt, tfv_target


@dataclass
class ExpertStep:
    step: int
    state: AgentState
    options: list[Option]
    target: Option  # options[0] (stop) at the last step
    history: str  # the History field text


def step_samples(ep: Episode, st: ExpertStep, tasks, label: str | None, template: str) -> Iterator[SFTSample]:
    letter = st.target.letter
    letters = tuple(o.letter for o in st.options)
    base = None
    for task in tasks:
        if task in ("tfv", "mev"):
            yield from verifier_samples(ep, st, task, label, TEMPLATES[template].observation_last)
            continue
        if task == "vif_all":
            if base is None:
                base = build_step_prompt(ep.instruction, st.options, st.history, step=st.step, template=template)
            yield from every_option_filter_samples(ep, st, label, base)
            continue
        if task == "dap":
            prompt = build_step_prompt(
                ep.instruction, st.options, st.history, step=st.step, template=dap_template(template)
            )
            completion = dap_target(letter)
        else:
            if base is None:
                base = build_step_prompt(ep.instruction, st.options, st.history, step=st.step, template=template)
            full, imag = cot_target(label, letter), imagination_text(label)
            if task == "cot":
                prompt, completion = base, full
            elif task == "fi":
                prompt, completion = base, imag
            elif task == "vif":
                prompt, completion = f"{base}{imag} ", filtered_text(letter)
            else:  # ap
                prompt, completion = f"{base}{imag} {filtered_text(letter)} ", dap_target(letter)
        yield SFTSample(
            f"{ep.instr_id}_{st.step}_{task}", ep.instr_id, st.step, task, prompt, completion, letters, letter
        )


CAPTION_FILLERS = STOPWORDS | {"its", "is", "are"}  # the landmark extractor's, and a caption's verbs


def every_option_filter_samples(ep: Episode, st: ExpertStep, label: str | None, base: str) -> Iterator[SFTSample]:
    """The step's filter sample for each move option: its letter given an imagination that only it shows."""
    letters = tuple(o.letter for o in st.options)
    words = {o.letter: caption_words(o) for o in st.options if not o.is_stop}  # the move options'
    for option in (o for o in st.options if not o.is_stop):
        if option is st.target:
            word = label
        else:
            others = {w for other, ws in words.items() if other != option.letter for w in ws}
            word = next((w for w in reversed(words[option.letter]) if w not in others), None)
        if not word:
            continue  # nothing of its own to imagine (or no caption: an image-only observation)
        sid = f"{ep.instr_id}_{st.step}_vif_all_{option.letter}"
        prompt, completion = f"{base}{imagination_text(word)} ", filtered_text(option.letter)
        yield SFTSample(sid, ep.instr_id, st.step, "vif_all", prompt, completion, letters, st.target.letter)


def caption_words(option: Option) -> list[str]:
    """The words of an option's caption in order, less articles and prepositions ("a garage with a table" ->
    garage, table)."""
    return [w for w in re.findall(r"[a-z]+", (option.caption or "").lower()) if w not in CAPTION_FILLERS]


def verifier_samples(
    ep: Episode, st: ExpertStep, task: str, label: str | None, observation_last: bool = False
) -> Iterator[SFTSample]:
    """The step's TFV pair (True for the expert's option, False for another) or its MEV sample; their query's
    fields in the order of the CoT template beside them (`observation_last`)."""
    letter, letters = st.target.letter, tuple(o.letter for o in st.options)
    sid = f"{ep.instr_id}_{st.step}_{task}"
    if task == "tfv":
        others = [o for o in st.options if o.letter != letter]
        if not others:
            return
        wrong = random.Random(sid).choice(others)  # seeded by the step's id: the same file on every run
        for cand, right, suffix in ((st.target, True, ""), (wrong, False, "_false")):
            prompt = tfv_prompt(ep.instruction, st.options, st.history, cand, observation_last)
            yield SFTSample(sid + suffix, ep.instr_id, st.step, task, prompt, tfv_target(right), letters, letter)
        return
    masked = mask_entity(ep.instruction, label) if label and label != "stop" else None
    if masked is not None:
        prompt = mev_prompt(masked, st.options, st.history, st.target, observation_last)
        yield SFTSample(sid, ep.instr_id, st.step, task, prompt, mev_target(label), letters, letter)
