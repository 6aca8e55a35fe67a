"""The agent's steps: an episode in flight, its options and prompt exactly as `build-sft` makes them,
the decision recorded and the move made; `step_batch` advances a batch of episodes by one decision."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..env.geometry import AgentState, move_to, start_state
from ..env.graph import NavGraphs
from ..records import RolloutStep, StepOption
from .decision import NO_PARSE, Decision, decide
from .rollout import RolloutConfig


@dataclass
class EpisodeInFlight:
    index: int
    ep: object
    state: AgentState
    trajectory: list = field(default_factory=list)
    chosen: list = field(default_factory=list)  # option texts taken (the History field)
    steps: list = field(default_factory=list)
    done: bool = False


class AgentSteps:
    """One agent step of an episode in flight: its options and prompt, exactly as build-sft makes
    them (the text world's functions), then the decision recorded and the move made."""

    def __init__(self, graphs: NavGraphs, captions, cfg: RolloutConfig):
        self.graphs, self.captions, self.cfg = graphs, captions, cfg
        self.landmarks: dict[str, list[str]] = {}  # --select verify --landmarks: what MEV masks
        if cfg.landmarks is not None:
            from ..records import Landmarks, read_records

            self.landmarks = {r.instr_id: list(r.landmarks) for _, r in read_records(cfg.landmarks, Landmarks)}

    def start(self, index: int, ep) -> EpisodeInFlight:
        st = start_state(ep.scan, ep.path[0], ep.heading)
        return EpisodeInFlight(index, ep, st, trajectory=[(st.viewpoint, st.heading, st.elevation)])

    def options(self, r: EpisodeInFlight):
        from ..text.options import build_options, reference_view_for_step

        ref = reference_view_for_step(r.state, len(r.steps), self.cfg.released_start_bug)
        graph, obs = self.graphs[r.ep.scan], self.cfg.observations
        return build_options(graph, r.state, self.captions, style=self.cfg.style, reference_view=ref, observations=obs)

    def prompt(self, r: EpisodeInFlight, options) -> str:
        from ..text.options import history_text
        from ..text.prompts import build_step_prompt

        return build_step_prompt(
            r.ep.instruction,
            options,
            history_text(r.chosen, self.cfg.history),
            step=len(r.steps),
            template=self.cfg.template,
        )

    def apply(self, r: EpisodeInFlight, options, prompt: str | None, d: Decision) -> None:
        """Record the step and move (or stop)."""
        opt = next(o for o in options if o.letter == d.action)
        r.steps.append(
            RolloutStep(
                instr_id=r.ep.instr_id,
                step=len(r.steps),
                viewpoint=r.state.viewpoint,
                options=tuple(StepOption(o.letter, o.viewpoint, o.text) for o in options),
                prompt=prompt,
                raw_output=d.raw_output,
                parsed=d.parsed,
                action=d.action,
                action_viewpoint=opt.viewpoint,
                resolution=d.resolution,
                samples=d.samples,
                selection=d.selection,
            )
        )
        if opt.is_stop:
            r.done = True
            return
        cand = _candidate(self.graphs[r.ep.scan], r.state, opt.viewpoint)
        r.state = move_to(r.state, cand)
        r.chosen.append(opt.text)
        r.trajectory.append((r.state.viewpoint, cand.heading, cand.elevation))


def _candidate(graph, state, viewpoint):
    from ..env.geometry import candidates

    return next(c for c in candidates(graph, state) if c.viewpoint == viewpoint)


def step_batch(
    builder: AgentSteps, backend, running: list[EpisodeInFlight], cfg: RolloutConfig, similarity=None, verifier=None
) -> int:
    """Advance every episode in `running` by one decision; return how many model decisions. `verifier`: the
    backend --select verify asks (None: `backend`)."""
    asked, opts_l, prompts = [], [], []
    for r in running:
        opts = builder.options(r)
        if len(r.steps) >= cfg.max_moves:  # the step limit: stop, no model call
            builder.apply(r, opts, None, Decision("", NO_PARSE, "A", "forced_stop"))
            continue
        asked.append(r)
        opts_l.append(opts)
        prompts.append(builder.prompt(r, opts))
    if not asked:
        return 0
    if cfg.sampled:
        from ..text.options import history_text
        from ..text.prompts import TEMPLATES
        from .sampled import decide_sampled

        names = [(r.ep.instr_id, len(r.steps)) for r in asked]
        last = TEMPLATES[cfg.template].observation_last
        contexts = [(r.ep.instruction, history_text(r.chosen, cfg.history), last) for r in asked]
        ds = decide_sampled(backend, prompts, opts_l, names, cfg, contexts, builder.landmarks, verifier)
    else:
        ds = decide(backend, prompts, opts_l, cfg.mode, cfg.max_new_tokens, similarity)
    for r, opts, p, d in zip(asked, opts_l, prompts, ds):
        builder.apply(r, opts, p, d)
    return len(asked)
