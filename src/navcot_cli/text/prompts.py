"""Prompt templates, all in one place, and the one function that assembles a step's prompt.

API (used by build-sft and rollout)::

    build_step_prompt(instruction, options, history, *, step, template="navcot") -> str
        instruction: str; options: list[Option] (A = stop first); history: the History
        field text (see options.history_text); step: 0-based step (picks the in-context
        example: NavCoT shows a first-step example at step 0, a later-step one after).
    cot_target(label, letter) -> "Imagination: open door. Filtered observation: C matches the imagination. Action: C."
    imagination_text(label) -> "Imagination: open door."   (the chain's first part; fi's target)
    dap_target(letter) -> "Action: C."
    TEMPLATES: names -> Template

A NavCoT prompt is `example + query`, exactly as the released `PromptManager.get_prompt`:

    Input: Instruction: <example instruction> Observation: [A. stop, B. go forward to <...>, ...]. History: None.
    Output: Imagination: mirror. Filtered observation: B matches the imagination. Action: B.
    Input: Instruction: <instruction> Observation: [A. stop, B. turn left to <...>].
           History: Step 1. go forward to <...>.
    Output: <- the model continues here

Typos of the released code fixed in "navcot" (the "navcot-released" template keeps them,
for exact reproduction, together with the "navcot-released" direction style):
  1. the in-context examples' options lack the "to" the real options have
     ("go forward <a wall>" -> "go forward to <a wall>");
  2. the second example has a double space ("A. stop,  B.") and "a open door" ("an open door");
  3. the query's Observation is Python's repr of a list (`['A. stop', 'B. ...']`) while the
     examples use `[A. stop, B. ...]`; we render the query like the examples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from .options import Option


@dataclass(frozen=True)
class Template:
    name: str
    examples: tuple[str, str]  # (example for step 0, example for later steps); "" for none
    preamble: str = ""  # task description before the examples (zero-shot)
    output_prefix: str = ""  # text after "Output: " that the model continues from
    python_list_observation: bool = False  # the released code's repr() of the options list
    observation_last: bool = False  # History before Observation, so the options end the query


NAVCOT_EXAMPLES = (
    "Input: Instruction: walk towards the mirror, walk through the open door and stop. "
    "Observation: [A. stop, B. go forward to <a wall with a mirror>, C. turn left to <a bedroom with a bed>]. "
    "History: None.\n"
    "Output: Imagination: mirror. Filtered observation: B matches the imagination. Action: B.\n",
    "Input: Instruction: walk towards the mirror and walk through the open door. "
    "Observation: [A. stop, B. go forward to <a bedroom with a bed>, C. turn right to <an open door leading to a "
    "hallway>]. "
    "History: Step 1. go forward to <a wall with a mirror>.\n"
    "Output: Imagination: open door. Filtered observation: C matches the imagination. Action: C.\n",
)

# Verbatim from expectorlin/NavCoT finetune_src/utils/prompt_manager.py (typos included).
NAVCOT_RELEASED_EXAMPLES = (
    "Input: Instruction: walk towards the mirror, walk through the open door and stop. "
    "Observation: [A. stop, B. go forward <a wall with a mirror>, C. turn left <a bedroom with a bed>]. "
    "History: None.\n"
    "Output: Imagination: mirror. Filtered observation: B matches the imagination. Action: B.\n",
    "Input: Instruction: walk towards the mirror and walk through the open door. "
    "Observation: [A. stop,  B. go forward <a bedroom with a bed>, C. turn right <a open door leading to a hallway>]. "
    "History: Step 1. go forward <a wall with a mirror>.\n"
    "Output: Imagination: open door. Filtered observation: C matches the imagination. Action: C.\n",
)

# Direct Action Prediction: same inputs, the output is the action alone.
DAP_EXAMPLES = tuple(e.split("Output: ")[0] + "Output: Action: " + e.rsplit("Action: ", 1)[1] for e in NAVCOT_EXAMPLES)

# The zero-shot "original CoT" the paper ablates: no in-context example, free reasoning
# ("Let's think step by step") that must end with the action letter.
ZERO_SHOT_PREAMBLE = (
    "You are a navigation agent in a building. Read the instruction, the options you can take "
    "(a direction and what you would see there) and the steps taken so far, then choose one option. "
    "End your answer with 'Action: <letter>.'\n"
)

TEMPLATES: dict[str, Template] = {
    "navcot": Template("navcot", NAVCOT_EXAMPLES),
    "navcot-released": Template("navcot-released", NAVCOT_RELEASED_EXAMPLES, python_list_observation=True),
    "dap": Template("dap", DAP_EXAMPLES),
    "zero-shot-cot": Template("zero-shot-cot", ("", ""), ZERO_SHOT_PREAMBLE, "Let's think step by step."),
    # NavCoT's query without its one-shot example, for a backbone trained from scratch: the example prompts a
    # pretrained LLM in context, which such a backbone cannot read, and it doubles the sequence. On the
    # synthetic world (docs/results/synthetic-world.md) the example cost a 0.2 M backbone most of its
    # imagination at a CPU budget.
    "navcot-no-example": Template("navcot-no-example", ("", "")),
    "dap-no-example": Template("dap-no-example", ("", "")),
    # The query alone with its fields reordered (Instruction, History, Observation): the options end the query,
    # next to the answer that names one of them. A backbone trained from scratch finds the option that shows
    # the imagined word only across what lies between the two; with the history in between it does not learn
    # to in a CPU budget, with nothing in between it does (docs/results/synthetic-world.md).
    "navcot-observation-last": Template("navcot-observation-last", ("", ""), observation_last=True),
    "dap-observation-last": Template("dap-observation-last", ("", ""), observation_last=True),
}
# the template of build-sft's dap task (and of a dap rollout of its model) for a CoT --template
_DAP_TEMPLATE = {"navcot-no-example": "dap-no-example", "navcot-observation-last": "dap-observation-last"}


def dap_template(template: str) -> str:
    """The DAP template that goes with a CoT `template`: its example (or none), direct action output."""
    return _DAP_TEMPLATE.get(template, "dap")


def observation_text(options: Sequence[Option], python_list: bool = False) -> str:
    lines = [o.line() for o in options]
    if python_list:
        return str(lines)
    return "[" + ", ".join(lines) + "]"


def build_step_prompt(
    instruction: str,
    options: Sequence[Option],
    history: str,
    *,
    step: int,
    template: str = "navcot",
) -> str:
    """The full prompt for one decision; the model's text follows it directly."""
    try:
        tpl = TEMPLATES[template]
    except KeyError:
        raise ValueError(f"unknown prompt template {template!r} (choose from {', '.join(TEMPLATES)})") from None
    example = tpl.examples[0 if step == 0 else 1]
    obs = observation_text(options, tpl.python_list_observation)
    query = f"{step_input(instruction, obs, history, tpl.observation_last)}\nOutput: "
    return tpl.preamble + example + query + tpl.output_prefix


def step_input(instruction: str, observation: str, history: str, observation_last: bool = False) -> str:
    """The query's `Input: ...` line (without "Output:"): the CoT prompt's and the verifier prompts'."""
    if observation_last:
        return f"Input: Instruction: {instruction.strip()} History: {history}. Observation: {observation}."
    return f"Input: Instruction: {instruction.strip()} Observation: {observation}. History: {history}."


def filtered_text(letter: str) -> str:
    return f"Filtered observation: {letter} matches the imagination."


def imagination_text(label: str) -> str:
    label = " ".join(label.split()).rstrip(".")  # one line, no doubled full stop
    return f"Imagination: {label}."


def cot_target(label: str, letter: str) -> str:
    return f"{imagination_text(label)} {filtered_text(letter)} Action: {letter}."


def dap_target(letter: str) -> str:
    return f"Action: {letter}."


# ------------------------------------------------------------------ prompt settings
# The flags that change what a prompt says. build-sft records them beside its output, finetune
# carries them into its run card, and rollout refuses a finetuned model that was trained on
# prompts other than the ones it would be shown.
PROMPT_SETTINGS = ("template", "style", "history", "released_start_bug")


def prompt_settings(cfg) -> dict:
    """{template, style, history, released_start_bug} of a BuildSFTConfig or a resolved RolloutConfig, and
    with --observations images|both the observations and the image size (caption runs: as before)."""
    out = {k: getattr(cfg, k) for k in PROMPT_SETTINGS}
    if cfg.observations != "captions":
        out.update(observations=cfg.observations, image_size=cfg.image_size)
    return out


def prompt_mismatch(trained: dict, used: dict, tasks=()) -> str | None:
    """The first prompt setting in which `used` differs from what a model was `trained` on, as a hint; else None.

    The template is compared only where it applies: a dap rollout reads the dap template, which
    build-sft uses for its dap task (`dap_template` of --template: `dap` unless --template navcot-no-example).
    """
    for key in PROMPT_SETTINGS:
        if key not in trained:
            continue
        dap_used = used.get("template") == dap_template(trained.get("template", "navcot"))
        if key == "template" and dap_used and "dap" in (tasks or ("dap",)):
            continue
        if trained[key] != used.get(key):
            flag = "--" + key.replace("_", "-")
            show = (lambda v: "on" if v else "off") if isinstance(trained[key], bool) else str
            return f"{flag} {show(trained[key])} in training, {show(used.get(key))} here"
    seen, shown = trained.get("observations", "captions"), used.get("observations", "captions")
    if seen != shown:
        return f"--observations {seen} in training, {shown} here"
    if seen != "captions" and trained.get("image_size") != used.get("image_size"):
        return f"--image-size {trained.get('image_size')} in training, {used.get('image_size')} here"
    return None
