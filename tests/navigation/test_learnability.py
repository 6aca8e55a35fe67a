"""The synthetic world can be learnt from navcot's prompts: a reader that sees only the prompt text
(the instruction, the options, the history) follows it, both on build-sft's records and in a rollout;
and the imagination labels the method derives from it are the landmark of the next place, every time.

The first synthetic world named 3 of a path's up to 6 rooms: a perfect reader got about three moves
in four right and the trained agent stayed below the random walk. The second named each place by room
and object: the label was the room for 58% of the moves and the object for 42%, as the sentence model's
similarities fell, a coin flip no agent can learn. These tests fail on such worlds.
"""

from __future__ import annotations

import re

import pytest

from navcot_cli.datasets.synthetic import OBJECTS
from navcot_cli.labelling.label import LabelConfig, label_imagination
from navcot_cli.labelling.landmarks import LandmarkConfig, extract_landmarks
from navcot_cli.models.backends.fake import FakeBackend
from navcot_cli.navigation.loop import run_rollout
from navcot_cli.navigation.rollout import RolloutConfig
from navcot_cli.records import SFTSample, read_records
from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

pytestmark = pytest.mark.synthetic_world

_NAME = re.compile(r"\b(" + "|".join(sorted(map(re.escape, OBJECTS), key=len, reverse=True)) + r")\b")
_OPTION = re.compile(r"([A-Z])\. [a-z ]+ to <a (.+?) with a (.+?)>")


def _query(prompt: str) -> tuple[str, str, str]:
    """(instruction, observation, history) of the prompt's last Input (the in-context example is not read)."""
    q = prompt.rsplit("Input: Instruction: ", 1)[1]
    instruction, rest = q.split(" Observation: ", 1)
    observation, history = rest.split(". History: ", 1)
    return instruction, observation, history


def read_answer(prompt: str) -> str:
    """The letter a reader of the prompt picks: the place the instruction names after the moves made so far
    (History: "Step t." = t moves made), found among the options by its caption's object; stop when all are
    reached."""
    instruction, observation, history = _query(prompt)
    instruction = re.sub(r"^Starting at the [a-z ]+?, ", "", instruction)  # the start is no target
    places = _NAME.findall(instruction)  # one object per place, in path order
    moves = int(m.group(1)) if (m := re.match(r"Step (\d+)\.", history)) else 0
    if moves >= len(places):
        return "A"
    for letter, _room, obj in _OPTION.findall(observation):
        if obj == places[moves]:
            return letter
    return "A"


def test_a_prompt_reader_answers_every_expert_step(synthetic_world, tmp_path):
    """Teacher forced: on every build-sft record of both tasks the reader's letter is the expert's."""
    out = tmp_path / "sft.jsonl"
    build_sft(synthetic_world, out, BuildSFTConfig(split="val_unseen", tasks=("dap",), quiet=True))
    recs = [r for _, r in read_records(out, SFTSample)]
    right = sum(read_answer(r.prompt) == r.action for r in recs)
    assert len(recs) > 100
    assert right == len(recs), f"the reader got {right}/{len(recs)} expert steps right"


def test_a_prompt_reader_succeeds_in_a_rollout(synthetic_world, tmp_path):
    """The rollout's prompts carry what the training prompts carry: the reader as the model ends on the goal."""
    backend = FakeBackend(respond=lambda p: f"Action: {read_answer(p)}.")
    res = run_rollout(synthetic_world, tmp_path / "p.json", RolloutConfig(split="val_unseen", mode="dap"), backend)
    assert res.scores["sr"] == 100.0, res.scores


def _cot_reader(prompt: str, imagination: str | None = None) -> str:
    letter = read_answer(prompt)
    _, observation, _ = _query(prompt)
    caption = {L: obj for L, _, obj in _OPTION.findall(observation)}.get(letter, "stop")
    return (
        f"Imagination: {imagination or caption}. Filtered observation: {letter} matches the imagination. "
        f"Action: {letter}."
    )


def test_rollout_reports_the_imagination_distribution_and_flags_a_collapse(synthetic_world, tmp_path):
    cfg = RolloutConfig(split="val_unseen", limit=12)
    varied = run_rollout(synthetic_world, tmp_path / "a.json", cfg, FakeBackend(respond=_cot_reader))
    assert varied.imaginations["distinct"] > 5 and not varied.imaginations["collapsed"]
    assert varied.scores["sr"] == 100.0  # the reader, now writing a chain of thought
    stuck = run_rollout(
        synthetic_world, tmp_path / "b.json", cfg, FakeBackend(respond=lambda p: _cot_reader(p, imagination="balcony"))
    )
    assert stuck.imaginations["collapsed"] and stuck.imaginations["top"][0][0] == "balcony"
    assert stuck.as_dict()["imaginations"]["top_share"] == 1.0  # in --json too


def test_every_imagination_label_is_the_next_places_landmark(synthetic_world, tmp_path):
    """The method's labels (landmarks, then the one most similar to the next view) name the expert's next
    place on every move: the imagination the agent is trained to write can be read off the instruction."""
    lm, labels = tmp_path / "lm.jsonl", tmp_path / "labels.jsonl"
    extract_landmarks(synthetic_world, lm, LandmarkConfig(split="train", quiet=True))
    label_imagination(synthetic_world, lm, labels, LabelConfig(split="train", quiet=True))
    out = tmp_path / "sft.jsonl"
    build_sft(synthetic_world, out, BuildSFTConfig(split="train", tasks=("cot",), labels=labels, quiet=True))
    moves = [r for _, r in read_records(out, SFTSample) if r.action != "A"]
    named = 0
    for r in moves:
        _, observation, _ = _query(r.prompt)
        obj = {L: o for L, _, o in _OPTION.findall(observation)}[r.action]
        named += r.completion.startswith(f"Imagination: {obj}.")
    assert len(moves) > 100
    assert named == len(moves), f"{named}/{len(moves)} labels name the next place's object"
