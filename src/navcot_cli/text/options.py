"""Vision-to-text: navigable candidates -> lettered options, and the action history.

API (used by build-sft and rollout)::

    opts = build_options(graph, state, captions, style="navcot", reference_view=None)
        -> list[Option]; opts[0] is `A. stop`, then one option per navigable candidate.
    direction_phrase(agent_view, cand_view, style="navcot") -> "turn left" | ...
    reference_view_for_step(state, step, released_start_bug=False) -> int
    history_text(chosen, mode="last") -> "None" | "Step 1. go forward to <...>. Step 2. ..."

Direction rule (NavCoT's released `get_direction`, made discrete). Both views are
indices 12*row + column (row 0/1/2 = elevation -30/0/+30 deg, column k = heading 30k deg):
  * the candidate's view row is above the horizon row (row 2)  -> "go up"
  * the candidate's view row is below it (row 0)               -> "go down"
  * else d = (candidate column - agent column) mod 12:
      d == 0 -> "go forward";  d in 1..3 -> "turn right";  d in 9..11 -> "turn left";
      d in 4..8 (a change of +-4..+-8 columns) -> "go back"   (MapGPT style: "turn around").
The released code compares float headings (so "go forward" almost never fires) and the
candidate's *absolute* elevation with 0 (`absolute_elevation - 0`) -- hence rows are judged
against the horizon, not the agent's current pitch. Its thresholds (|rel| <= pi/2 right/left,
pi/2 < |rel| < 3pi/2 back) become the column bands above.

Reference heading: at step 0 the agent faces the episode's start heading (snapped to 30 deg,
as the simulator does); after a move it faces along the view of the candidate it moved to.
The released code starts from heading 0 instead of the start heading (its `previous_angle`
is initialised to 0 and only updated after the first move); `released_start_bug=True`
reproduces that.

Option text: f"{phrase} to <{caption}>" (`--observations images|both`: `text.observations`).
Candidates are listed in ascending view index (then heading), a deterministic order close to
HAMT's (which lists neighbours in the order the 36 views first see them).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..env.geometry import AgentState, Candidate, candidates
from ..records.view_markers import view_marker

# style -> phrases for (up, down, forward, right, left, back)
STYLES: dict[str, dict[str, str]] = {
    # NavCoT's wording (and the paper's figures)
    "navcot": {
        "up": "go up",
        "down": "go down",
        "forward": "go forward",
        "right": "turn right",
        "left": "turn left",
        "back": "go back",
    },
    # MapGPT's wording: "turn around" for the back sector
    "mapgpt": {
        "up": "go up",
        "down": "go down",
        "forward": "go forward",
        "right": "turn right",
        "left": "turn left",
        "back": "turn around",
    },
    # The released code byte for byte: get_direction returns "... to" and the caller adds
    # " to " again, giving "turn left to to <...>". Only for exact reproduction.
    "navcot-released": {
        "up": "go up to",
        "down": "go down to",
        "forward": "go forward to",
        "right": "turn right to",
        "left": "turn left to",
        "back": "go back to",
    },
}


@dataclass(frozen=True)
class Option:
    letter: str  # "A", "B", ...
    text: str  # "stop" or "turn left to <a hallway with a door>"
    viewpoint: str | None = None  # None for stop
    view_index: int | None = None  # the candidate's view (pointId); None for stop
    direction: str | None = None  # the phrase alone, e.g. "turn left"
    caption: str | None = None
    image: tuple[str, str, int] | None = None  # --observations images|both: the view shown (scan, viewpoint, view)

    @property
    def is_stop(self) -> bool:
        return self.viewpoint is None

    def line(self) -> str:
        """The option in the Observation list; `text` (what the History repeats) less the image's marker."""
        if self.image is None:
            return f"{self.letter}. {self.text}"
        # images: "B. turn left to <|view:...|>"; both: "B. turn left to <caption> <|view:...|>"
        return f"{self.letter}. {self.text}{' ' if self.caption is not None else ' to '}{view_marker(*self.image)}"


def letter(i: int) -> str:
    """0 -> A, 1 -> B ... 25 -> Z (R2R viewpoints have at most ~15 neighbours)."""
    if not 0 <= i < 26:
        raise ValueError(f"option index {i} has no letter (more than 26 options)")
    return chr(65 + i)


def direction_key(agent_view: int, cand_view: int) -> str:
    row = cand_view // 12
    if row == 2:
        return "up"
    if row == 0:
        return "down"
    d = (cand_view % 12 - agent_view % 12) % 12
    if d == 0:
        return "forward"
    if d <= 3:
        return "right"
    if d >= 9:
        return "left"
    return "back"


def direction_phrase(agent_view: int, cand_view: int, style: str = "navcot") -> str:
    try:
        phrases = STYLES[style]
    except KeyError:
        raise ValueError(f"unknown direction style {style!r} (choose from {', '.join(STYLES)})") from None
    return phrases[direction_key(agent_view, cand_view)]


def reference_view_for_step(state: AgentState, step: int, released_start_bug: bool = False) -> int:
    """The view whose column the direction phrases are measured from."""
    if step == 0 and released_start_bug:
        return 12  # heading 0, horizon
    return state.view_index


def sorted_candidates(cands: Sequence[Candidate]) -> list[Candidate]:
    return sorted(cands, key=lambda c: (c.view_index, c.heading, c.viewpoint))


def options_from_candidates(
    cands: Sequence[Candidate],
    captions,
    scan: str,
    viewpoint: str,
    reference_view: int,
    style: str = "navcot",
    observations: str = "captions",
) -> list[Option]:
    """`A. stop` then one option per candidate (already in display order).

    A candidate's caption (and with `observations` images|both its image) is that of the view *from the
    agent's viewpoint* that looks at it (released code: key "{scan}_{current_vp}_{ix}"), not a view of
    the candidate's own panorama. With images alone no caption is read (`captions` may be None).
    """
    out = [Option(letter="A", text="stop")]
    for i, c in enumerate(cands, 1):
        phrase = direction_phrase(reference_view, c.view_index, style)
        cap = captions.caption(scan, viewpoint, c.view_index) if observations != "images" else None
        out.append(
            Option(
                letter=letter(i),
                text=f"{phrase} to <{cap}>" if cap is not None else phrase,
                viewpoint=c.viewpoint,
                view_index=c.view_index,
                direction=phrase,
                caption=cap,
                image=(scan, viewpoint, c.view_index) if observations != "captions" else None,
            )
        )
    return out


def build_options(
    graph,
    state: AgentState,
    captions,
    style: str = "navcot",
    reference_view: int | None = None,
    observations: str = "captions",
) -> list[Option]:
    """Options an agent standing in `state` reads (captions: a CaptionStore)."""
    ref = state.view_index if reference_view is None else reference_view
    return options_from_candidates(
        sorted_candidates(candidates(graph, state)), captions, state.scan, state.viewpoint, ref, style, observations
    )


def history_text(chosen: Sequence[str], mode: str = "last") -> str:
    """The History field from the texts of the options taken so far (oldest first).

    mode "last" (the released code): only the previous step, "Step t. <text>";
    mode "full": every step, "Step 1. <text>. Step 2. <text>". The template adds the final ".".
    """
    if not chosen:
        return "None"
    if mode == "last":
        return f"Step {len(chosen)}. {chosen[-1]}"
    if mode == "full":
        return ". ".join(f"Step {i}. {t}" for i, t in enumerate(chosen, 1))
    raise ValueError(f"unknown history mode {mode!r} (last or full)")
