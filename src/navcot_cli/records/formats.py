"""Every file format that passes between navcot's stages, one frozen dataclass each.

Pipeline order (who writes -> who reads):

    r2r / rxr        the datasets' split files            -> every stage that loads episodes
    captions         caption, data import-captions         -> build-sft, rollout, label (text mode)
    landmarks        extract-landmarks                     -> label-imagination, report
    labels           label-imagination                     -> build-sft
    sft              build-sft                             -> init-model, finetune, sft-eval
    run-card         finetune (run_card.json)              -> rollout, people
    rollout-episodes rollout's work file (OUT.episodes.jsonl) -> rollout (resume), merge-rollouts
    steps            rollout --reasoning                   -> report
    predictions      rollout, data oracle, data random-walk -> score, report
    scores           score --per-episode                   -> people, notebooks
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from .base import Record, spec
from .values import Bad
from .view_markers import prompt_views

N_VIEWS = 36
SFT_TASKS = ("cot", "fi", "vif", "vif_all", "ap", "dap", "tfv", "mev")  # build-sft's tasks; --tasks takes these
RESOLUTIONS = ("parsed", "constrained", "scored", "similarity", "forced_stop", "fallback_stop")


# ----------------------------------------------------------------------------- datasets


@dataclass(frozen=True)
class R2REntry(Record):
    """One path of an R2R-format split file (R2R, R4R, augmentation data): a JSON list of these."""

    FORMAT = "r2r"
    scan: str = spec("Matterport3D scan id", nonempty=True)
    path_id: int | str = spec("the path's id; instr_id is f'{path_id}_{j}'")
    path: tuple[str, ...] = spec("ground-truth viewpoints (only the start for test splits)", nonempty=True)
    heading: float = spec("start heading, radians")
    instructions: tuple[str, ...] = spec("one or more instructions for this path")
    extras: dict = spec("other keys (distance, objId, ...), kept as they are", default_factory=dict)


@dataclass(frozen=True)
class REVERIEEntry(Record):
    """One path of a REVERIE split file (REVERIE_{split}.json, a JSON list of these)."""

    FORMAT = "reverie"
    id: int | str = spec("the entry's id; instr_id is f'{id}_{j}'")
    scan: str = spec("Matterport3D scan id", nonempty=True)
    path: tuple[str, ...] = spec("ground-truth viewpoints", nonempty=True)
    heading: float = spec("start heading, radians")
    instructions: tuple[str, ...] = spec("one or more instructions")
    objId: int | str | None = spec("the target object (none in test splits)", default=None, omit_none=True)
    extras: dict = spec("other keys (path_id, distance, ...), kept as they are", default_factory=dict)


@dataclass(frozen=True)
class RxREntry(Record):
    """One instruction of an RxR guide file (rxr_{split}_guide.jsonl.gz)."""

    FORMAT = "rxr"
    instruction_id: int | str = spec("the instr_id, as a string")
    scan: str = spec("Matterport3D scan id")
    path: tuple[str, ...] = spec("ground-truth viewpoints", nonempty=True)
    heading: float = spec("start heading, radians")
    instruction: str = spec("the instruction text")
    language: str = spec("e.g. en-IN, en-US, hi-IN")
    path_id: int | str | None = spec("the path's id", default=None, omit_none=True)
    extras: dict = spec("other keys, kept as they are", default_factory=dict)


# ----------------------------------------------------------------------------- labelling


@dataclass(frozen=True)
class Caption(Record):
    """The caption of one discretized view (canonical captions JSONL, one line per view)."""

    FORMAT = "captions"
    scan: str = spec("Matterport3D scan id")
    viewpoint: str = spec("viewpoint id")
    view: int = spec("discretized view: 12 headings x 3 elevations, 0..35", min=0, max=N_VIEWS - 1)
    caption: str = spec("the view's caption")


@dataclass(frozen=True)
class Landmarks(Record):
    """The landmarks one instruction mentions, in order (extract-landmarks output)."""

    FORMAT = "landmarks"
    UNIQUE = "instr_id"
    instr_id: str = spec("instruction id")
    instruction: str | None = spec("the instruction text", default=None, omit_none=True, kw_only=True)
    landmarks: tuple[str, ...] = spec("objects and places, in the order the instruction mentions them")


@dataclass(frozen=True)
class ImaginationLabel(Record):
    """The imagination label of one expert step (label-imagination output)."""

    FORMAT = "labels"
    UNIQUE = ("instr_id", "step")
    instr_id: str = spec("instruction id")
    step: int = spec("expert step, 0 = the start", min=0)
    label: str | None = spec(
        "the landmark nearest the next view; 'stop' on the last step; null when the "
        "instruction has no landmarks (image mode)",
        nonempty=True,
    )
    scores: dict[str, float] = spec("cosine similarity of every landmark to the next view", default_factory=dict)
    view: int | None = spec(
        "the view the next viewpoint is seen in; null on the last step", default=None, min=0, max=N_VIEWS - 1
    )
    fallback: Literal["caption"] | None = spec(
        "'caption' when the label is the view's caption (no landmarks)", default=None, omit_none=True
    )


# ----------------------------------------------------------------------------- training


@dataclass(frozen=True)
class ViewRef(Record):
    """One discretized view, by name: its image is VIEWS/{scan}/{viewpoint}/{view}.png (`env.views`)."""

    scan: str = spec("Matterport3D scan id")
    viewpoint: str = spec("the viewpoint the view is seen from (the agent's)")
    view: int = spec("discretized view: 12 headings x 3 elevations, 0..35", min=0, max=N_VIEWS - 1)


@dataclass(frozen=True)
class SFTSample(Record):
    """One instruction-following sample (build-sft output): the prompt, the target, and the options asked."""

    FORMAT = "sft"
    id: str = spec("f'{instr_id}_{step}_{task}' (tfv's False sample: ..._tfv_false)")
    instr_id: str = spec("instruction id")
    step: int = spec("expert step", min=0)
    task: Literal[SFT_TASKS] = spec(  # type: ignore[valid-type]
        "cot: full chain; fi/vif/ap: its three sub-tasks; vif_all: the filter step for every move option; "
        "dap: direct action prediction; tfv/mev: DV-VLN's true-false and masked-entity verification"
    )
    prompt: str = spec("the model's input", nonempty=True)
    completion: str = spec("the target text", nonempty=True)
    letters: tuple[str, ...] = spec("letters of the options the prompt offers, 'A' (stop) first", nonempty=True)
    action: str = spec("letter of the expert's option (the target action)")
    images: tuple[ViewRef, ...] | None = spec(
        "build-sft --observations images|both: the views the prompt's <|view:...|> markers show, in order "
        "(never pixels: a folder of views holds them)",
        default=None,
        omit_none=True,
    )

    def check(self) -> None:
        if self.action not in self.letters:
            raise Bad(f"is {self.action!r}, not one of the offered letters {', '.join(self.letters)}", "action")
        if self.images is not None:
            named = [(v.scan, v.viewpoint, v.view) for v in self.images]
            if named != prompt_views(self.prompt):
                raise Bad("are not the views the prompt's <|view:...|> markers name, in order", "images")


@dataclass(frozen=True)
class RunCard(Record):
    """What a finetune run was (run_card.json): command, config, data hashes, parameters, metrics."""

    FORMAT = "run-card"
    command: str = spec("the command line")
    config: dict[str, Any] = spec("the FinetuneConfig, as JSON")
    # the options the command was given (on its command line or in a --config file), as --config reads them back
    options: dict[str, Any] | None = spec("the options it was given", default=None, omit_none=True, kw_only=True)
    data: dict[str, Any] = spec("train/eval files, their sha256, example and episode counts")
    parameters: dict[str, float] = spec("trainable, total, fraction")
    training: dict[str, Any] = spec("steps, precision, device, wall time, tokens/s")
    metrics: dict[str, Any] = spec("train loss and, with --eval, held-out loss and accuracies")
    history: tuple[dict[str, Any], ...] = spec("per-step training log", default=())
    prompt: dict[str, Any] | None = spec(
        "the prompt settings of the training data (template, style, history, "
        "released_start_bug); rollout refuses others",
        default=None,
        omit_none=True,
    )
    base_model: dict[str, Any] | None = spec(
        "the base model it was trained on: path and content sha256 (rollout and export refuse another base)",
        default=None,
        omit_none=True,
    )
    vision: dict[str, Any] | None = spec(
        "a vision-language model's run: what the records showed (observations), image_size, the folder of "
        "views and the shown views' sha256, model_type, train_projector and what stayed frozen",
        default=None,
        omit_none=True,
    )


# ----------------------------------------------------------------------------- navigation


@dataclass(frozen=True)
class StepOption(Record):
    """One option a rollout step offered."""

    letter: str = spec("A, B, C, ...")
    viewpoint: str | None = spec("where it leads; null for stop")
    text: str = spec("the option's text in the prompt")


@dataclass(frozen=True)
class ParsedAnswer(Record):
    """The model's answer, parsed (text.parser.parse_cot)."""

    imagination: str | None = spec("the imagination's text; null when the answer has none")
    filtered_observation: str | None = spec(
        "the letter the filtered observation names, else its text; null when the answer has none"
    )
    action: str | None = spec("the letter the answer names, if any")
    status: str = spec("ok, or how the parse failed; not_asked for a forced stop")


@dataclass(frozen=True)
class SampledChain(Record):
    """One of a step's K sampled chains of thought, resolved to a letter as a greedy answer is."""

    raw_output: str = spec("the model's text")
    parsed: ParsedAnswer = spec("the parsed answer")
    action: str = spec("the letter it resolved to")
    resolution: Literal[RESOLUTIONS] = spec("how (see navigation.decision)")  # type: ignore[valid-type]


@dataclass(frozen=True)
class VerifierCheck(Record):
    """What the two verifiers said of one candidate letter (--select verify)."""

    tfv_p_true: float = spec("TFV: P(True) / (P(True) + P(False))", min=0, max=1)
    tfv: bool = spec("TFV accepted it (P(True) > 0.5)")
    mev_answer: str | None = spec("MEV: the model's text for the masked landmark; null when none was masked")
    mev: bool | None = spec("MEV recovered the masked landmark; null when none was masked")


@dataclass(frozen=True)
class Selection(Record):
    """How a step's action was chosen among its sampled chains (navigation.selection)."""

    method: Literal["vote", "verify"] = spec("vote (self-consistency) or verify (DV-VLN)")
    votes: dict[str, int] = spec("letter -> how many samples chose it")
    majority: str = spec("the letter vote alone chooses")
    overruled: bool = spec("verification chose another letter than the majority")
    scores: dict[str, float] | None = spec("verify: letter -> votes x verifier successes", default=None, omit_none=True)
    checks: dict[str, VerifierCheck] | None = spec(
        "verify: letter -> the verifiers' answers", default=None, omit_none=True
    )


@dataclass(frozen=True)
class RolloutStep(Record):
    """One decision of a rollout (`rollout --reasoning`, one line per step; read by `report`)."""

    FORMAT = "steps"
    instr_id: str = spec("instruction id")
    step: int = spec("decision number, 0 = at the start", min=0)
    viewpoint: str = spec("where the agent stood")
    options: tuple[StepOption, ...] = spec("the options offered, A (stop) first")
    prompt: str | None = spec("the prompt; null for a stop forced at the step limit")
    raw_output: str = spec("the model's text")
    parsed: ParsedAnswer = spec("the parsed answer")
    action: str | None = spec("the letter taken")
    action_viewpoint: str | None = spec("where it led; null for stop")
    resolution: Literal[RESOLUTIONS] = spec("how the letter was chosen (see navigation.decision)")  # type: ignore[valid-type]
    samples: tuple[SampledChain, ...] | None = spec(
        "--samples K: every sampled chain (raw_output is the chosen one's); absent for greedy",
        default=None,
        omit_none=True,
    )
    selection: Selection | None = spec("--samples K: how one action was chosen", default=None, omit_none=True)


Viewpoints = tuple[str, ...]
TrajectoryStep = str | tuple[str, float, float] | Viewpoints


def _is_number_text(x) -> bool:
    """A string that reads as a number ("0.5", "-1e-3", "nan"): no viewpoint id looks like one."""
    if type(x) is not str:
        return False
    try:
        float(x)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class Prediction(Record):
    """One episode of a predictions file (R2R submission format; a JSON list or JSON lines of these)."""

    FORMAT = "predictions"
    UNIQUE = "instr_id"
    # a string, as every navcot file writes it ("123_0"; RxR's "123"): a JSON number is refused as in every
    # other record (RxR's own integer instruction_id is turned into a string when its split is read)
    instr_id: str = spec("instruction id")
    trajectory: tuple[TrajectoryStep, ...] = spec(
        "[viewpoint, heading, elevation] per step; a plain viewpoint or DUET's list of viewpoints also works",
        nonempty=True,
        empty_msg="is empty (it must at least contain the start viewpoint)",
    )

    def check(self) -> None:
        for i, step in enumerate(self.trajectory):
            # [vp, "0.5", "0"]: heading and elevation quoted, not three viewpoints (DUET's lists name viewpoints)
            if type(step) is tuple and len(step) == 3 and all(_is_number_text(x) for x in step[1:]):
                raise Bad(
                    f"heading and elevation must be numbers, got strings {step[1]!r}, {step[2]!r}", f"trajectory[{i}]"
                )
            # [vp, "north", "0"]: one of them reads as a number, so these are not three viewpoints either
            if type(step) is tuple and len(step) == 3 and any(_is_number_text(x) for x in step[1:]):
                raise Bad(
                    f"heading and elevation must be numbers (radians), got {step[1]!r}, {step[2]!r}", f"trajectory[{i}]"
                )

    @property
    def logged(self) -> list[str]:
        """Every viewpoint as the trajectory lists it (a turn in place repeats one)."""
        flat: list[str] = []
        for step in self.trajectory:
            if type(step) is str:
                flat.append(step)
            elif len(step) == 3 and type(step[1]) is not str:
                flat.append(step[0])
            else:
                flat.extend(step)
        return flat

    @property
    def viewpoints(self) -> list[str]:
        """The visited viewpoints; consecutive repeats (turns in place) collapsed."""
        flat = self.logged
        return [v for i, v in enumerate(flat) if i == 0 or v != flat[i - 1]]


@dataclass(frozen=True)
class RolloutEpisode(Record):
    """One finished episode in a rollout's work file (OUT.episodes.jsonl), with every step."""

    FORMAT = "rollout-episodes"
    instr_id: str = spec("instruction id")
    index: int = spec("the episode's position in the split", min=0)
    trajectory: tuple[tuple[str, float, float], ...] = spec("[viewpoint, heading, elevation] per move", nonempty=True)
    steps: tuple[RolloutStep, ...] = spec("every decision")
    fingerprint: str | None = spec(
        "the settings that made it (a rerun with others refuses to resume)", default=None, omit_none=True
    )

    def prediction(self) -> Prediction:
        return Prediction(self.instr_id, self.trajectory)


# ----------------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class ScoreRow(Record):
    """One episode's scores (`score --per-episode`); rates in percent, TL and NE in metres."""

    FORMAT = "scores"
    instr_id: str = spec("instruction id")
    tl: float = spec("trajectory length, m")
    ne: float = spec("navigation error, m")
    osr: float = spec("oracle success, %")
    sr: float = spec("success, %")
    spl: float = spec("success weighted by path length, %")
    cls: float = spec("coverage weighted by length score, %")
    ndtw: float = spec("normalized dynamic time warping, %")
    sdtw: float = spec("success weighted nDTW, %")


FORMATS: dict[str, type[Record]] = {
    c.FORMAT: c
    for c in (
        R2REntry,
        REVERIEEntry,
        RxREntry,
        Caption,
        Landmarks,
        ImaginationLabel,
        SFTSample,
        RunCard,
        RolloutEpisode,
        RolloutStep,
        Prediction,
        ScoreRow,
    )
}
# formats stored as one JSON document rather than JSON lines
JSON_LIST_FORMATS = {"r2r", "reverie"}  # a JSON list of records (predictions accept both)
JSON_OBJECT_FORMATS = {"run-card"}  # one object
