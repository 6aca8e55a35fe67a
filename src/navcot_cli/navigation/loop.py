"""The rollout loop over a split: batched, resumable, never random.

Load the episodes, then loop:
  1. fill the batch: episodes in flight step together; a finished one leaves and the next
     pending one joins at once (no batch waits for its slowest episode);
  2. for each episode in flight build the options and the prompt exactly as `build-sft`
     does (`agent.AgentSteps`: `text.options.build_options`, `text.prompts.build_step_prompt`, same
     history and reference view), force `A. stop` at the dataset's step limit (R2R 15, R4R 30, RxR 20);
  3. one backend call for all prompts; resolve each answer to one of the offered letters
     (`decision.decide`: parsed, constrained, scored, similarity, forced_stop, fallback_stop),
     never a random action;
  4. move; an episode that chose stop is appended, as a `records.RolloutEpisode` with all its
     `records.RolloutStep`s, to the work file `<out>.episodes.jsonl` (`records.RecordWriter`):
     a rerun skips the episodes already there.

At the end the predictions (`records.Prediction`, R2R submission format, split order) and the
reasoning file (one `RolloutStep` line per step) are written atomically from the work file, and
scored when the split has ground truth. Predictions to '-' go to standard output; then there is
no work file (the episodes stay in memory) and nothing resumes. `--shard i/n` takes episodes
i, i+n, ...; `launch.merge_rollouts` joins shards; `launch.run_rollout_launched` does both under
`accelerate launch --num_processes N`.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from dataclasses import asdict, dataclass
from pathlib import Path

from ..datasets import load_episodes
from ..env.graph import NavGraphs
from ..errors import NavcotError
from ..files.fingerprint import digest, normalise
from ..models.backends.openai_compat import ServerUnavailable
from ..progress import progress
from ..records import (
    Prediction,
    RecordWriter,
    RolloutEpisode,
    is_stdio,
    read_records,
    write_record_list,
    write_records,
)
from ..text.parser import is_parse_failure
from .agent import AgentSteps, EpisodeInFlight, step_batch
from .decision import TextSimilarity
from .rollout import RolloutConfig


@dataclass
class RolloutResult:
    episodes: int  # in this run's selection
    ran: int  # rolled out now (the rest were already in the work file)
    decisions: int
    seconds: float
    resolutions: dict
    parse_status: dict
    failures: dict  # parse status != ok -> resolution counts
    scores: dict | None
    predictions: str
    reasoning: str | None
    work_file: str | None  # None when the predictions went to standard output
    truncated_prompts: int = 0
    imaginations: dict | None = None  # text.imagination.imagination_distribution of the model's decisions
    selection: dict | None = None  # --samples: sampled decisions, and how often verification overruled the vote
    verifier: dict | None = None  # a separate verifier backend: what it is (`verifier_summary`)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["decisions_per_s"] = self.decisions / self.seconds if self.seconds else 0.0
        for key in ("selection", "verifier"):  # greedy, or verified by the agent: the summary stays what it was
            if d[key] is None:
                del d[key]
        return d


class _KeptInMemory:
    """The work file's stand-in when the predictions go to standard output: nothing to resume."""

    def __init__(self):
        self.done: set = set()
        self.records: list[RolloutEpisode] = []

    def write(self, rec: RolloutEpisode) -> None:
        self.records.append(rec)
        self.done.add(rec.instr_id)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


def work_path(out: Path) -> Path:
    return Path(str(out) + ".episodes.jsonl")


def split_episodes(data_dir: Path, cfg: RolloutConfig) -> list:
    return load_episodes(data_dir, cfg.dataset, cfg.split, version=cfg.version)


def select_episodes(data_dir: Path, cfg: RolloutConfig, eps: list | None = None) -> list[tuple[int, object]]:
    """(index in the split, episode) of the episodes this run takes: --subset, then --limit, then
    --shard. A shard is chosen by the index in the split, so an episode belongs to the same shard
    (and rank file) whatever --subset or --limit a run adds: a rerun resumes it there, never twice."""
    if eps is None:
        eps = split_episodes(data_dir, cfg)
    chosen = list(enumerate(eps))
    if cfg.subset is not None:
        from ..datasets.subsets import load_subset

        keep = load_subset(data_dir, cfg.subset, cfg.dataset, cfg.split).episodes_in(cfg.split, eps)
        chosen = [(k, e) for k, e in chosen if e.instr_id in keep]
    if cfg.limit is not None:
        chosen = chosen[: cfg.limit]
    i, n = cfg.shard
    return [(k, e) for k, e in chosen if k % n == i]


def _check_starts(graphs: NavGraphs, selected, cfg: RolloutConfig) -> None:
    for _, e in selected:
        try:
            graphs[e.scan].ix(e.start)
        except NavcotError as err:
            raise NavcotError(f"{cfg.dataset} {cfg.split}: instr_id {e.instr_id}: {err}") from None


def run_rollout(
    data_dir: Path,
    out: Path,
    cfg: RolloutConfig,
    backend,
    reasoning: Path | None = None,
    verifier=None,
) -> RolloutResult:
    """Roll out the selected episodes with `backend`; write predictions (+ reasoning); score if possible.
    `verifier`: the backend --select verify asks TFV and MEV of (None: `backend` itself)."""
    from ..text.captions import CaptionStore

    cfg = cfg.resolved()
    if verifier is not None and cfg.select != "verify":
        raise NavcotError("--verifier-model/--verifier-adapter (the backend TFV and MEV ask) needs --select verify")
    data_dir, out = Path(data_dir), Path(out)
    graphs = NavGraphs.from_data_dir(data_dir)
    split = split_episodes(data_dir, cfg)
    selected = select_episodes(data_dir, cfg, split)
    if not selected:
        raise NavcotError(f"{cfg.dataset} {cfg.split}: no episodes selected")
    _check_starts(graphs, selected, cfg)  # an unknown scan or start fails here, before any model loads
    if cfg.observations != "captions":  # every view an agent could be shown, before anything loads or is written
        check_shown_views(graphs, selected, cfg.views or data_dir / "views")
    settings = cfg.settings(backend, split, data_dir, verifier, graphs)  # the graphs loaded above, not again
    fp = digest(normalise(settings))  # each episode record carries it: merge-rollouts joins one run's shards only

    wpath = work_path(out)
    if is_stdio(out):  # predictions to stdout: no work file, nothing resumed
        writer = _KeptInMemory()
    else:
        writer = RecordWriter(
            wpath, RolloutEpisode, key=lambda rec: rec.instr_id, settings=settings, overwrite=cfg.overwrite
        )
    with writer:
        captions = CaptionStore.open(cfg.captions, data_dir=data_dir) if cfg.observations != "images" else None
        builder = AgentSteps(graphs, captions, cfg)
        similarity = TextSimilarity(cfg.sim_model) if cfg.mode == "llm-clip" else None
        pending = deque((k, e) for k, e in selected if e.instr_id not in writer.done)
        ran, decisions, t0 = len(pending), 0, time.perf_counter()
        active: list[EpisodeInFlight] = []
        finished = len(selected) - len(pending)
        with progress(len(pending), "rollout", cfg.quiet) as advance:
            batch = cfg.batch_size or _suggested_batch(backend, cfg)
            while pending or active:
                while pending and len(active) < batch:  # finished episodes leave, new ones join
                    active.append(builder.start(*pending.popleft()))
                try:
                    decisions += step_batch(builder, backend, active, cfg, similarity, verifier)
                except ServerUnavailable as e:  # what is in the work file stays; a rerun goes on from there
                    raise ServerUnavailable(
                        f"{e}; {finished} of {len(selected)} episodes are finished and kept in "
                        f"{wpath}: rerun the same command to resume"
                    ) from None
                for r in [r for r in active if r.done]:
                    writer.write(RolloutEpisode(r.ep.instr_id, r.index, tuple(r.trajectory), tuple(r.steps), fp))
                    finished += 1
                    advance()
                active = [r for r in active if not r.done]
        seconds = time.perf_counter() - t0

    wanted = {e.instr_id for _, e in selected}
    done = writer.records if is_stdio(out) else [rec for _, rec in read_records(wpath, RolloutEpisode)]
    return finish_rollout(
        data_dir,
        cfg,
        selected,
        [rec for rec in done if rec.instr_id in wanted],
        out,
        reasoning,
        ran=ran,
        decisions=decisions,
        seconds=seconds,
        work_file=None if is_stdio(out) else str(wpath),
        truncated_prompts=getattr(backend, "truncated", 0),
        verifier=verifier_summary(verifier),
    )


def verifier_summary(verifier) -> dict | None:
    """What a separate verifier backend is, for the rollout's summary: its name, the model and adapter it was
    built from (a server's: the served model) and its settings as the run card holds them (`verifier`)."""
    if verifier is None:
        return None
    from ..files.fingerprint import settings_of

    out: dict = {"name": getattr(verifier, "name", type(verifier).__name__)}
    spec = getattr(verifier, "spec", None)  # a models.spec.LazyBackend
    if spec is not None and spec.kind == "hf":
        out.update(model=str(spec.model), adapter=str(spec.adapter) if spec.adapter else None)
    elif spec is not None:
        out.update(served_model=verifier.settings.get("model"), base_url=spec.base_url)
    out["settings"] = normalise(settings_of(verifier))
    return out


def check_shown_views(graphs, selected, views) -> None:
    """Every option view of every viewpoint of the selected episodes' scans is in the folder of views."""
    from ..env.geometry import option_views
    from ..env.views import check_views

    check_views(views, option_views(graphs, {e.scan for _, e in selected}))


def _suggested_batch(backend, cfg: RolloutConfig) -> int:
    """Episodes in flight: what the backend's memory budget allows (hf), else 64."""
    load = getattr(backend, "load", None)  # a LazyBackend: the budget needs the loaded model
    suggest = getattr(load() if callable(load) else backend, "suggested_batch", None)
    return suggest(max_new_tokens=cfg.max_new_tokens) if suggest else 64


def finish_rollout(
    data_dir: Path,
    cfg: RolloutConfig,
    selected: list[tuple[int, object]],
    records: list[RolloutEpisode],
    out: Path,
    reasoning: Path | None,
    *,
    ran: int,
    decisions: int,
    seconds: float,
    work_file: str | None,
    truncated_prompts: int,
    verifier: dict | None = None,
) -> RolloutResult:
    """The end of a rollout (one process, or rank 0 of a launch): the predictions and reasoning of
    `records` (the selected episodes') written, scored when the split has ground truth, summed up."""
    stats = write_outputs(records, out, reasoning)
    scores = None
    if all(e.has_ground_truth for _, e in selected):
        preds = [(k, rec.prediction()) for k, rec in enumerate(sorted(records, key=lambda r: r.index), 1)]
        scores = score_subset(data_dir, cfg, preds, full=cfg.limit is None and cfg.shard[1] == 1)
    return RolloutResult(
        episodes=len(selected),
        ran=ran,
        decisions=decisions,
        seconds=seconds,
        scores=scores,
        predictions=str(out),
        reasoning=str(reasoning) if reasoning else None,
        work_file=work_file,
        truncated_prompts=truncated_prompts,
        verifier=verifier,
        **stats,
    )


def write_outputs(records: list[RolloutEpisode], out: Path, reasoning: Path | None) -> dict:
    """Predictions (split order) and reasoning from episode records; counts of resolutions."""
    seen: dict[str, int] = {}
    for rec in records:
        if rec.instr_id in seen:
            raise NavcotError(f"instr_id {rec.instr_id!r} appears twice in the rollout records")
        seen[rec.instr_id] = rec.index
    records = sorted(records, key=lambda r: r.index)
    write_record_list(out, (r.prediction() for r in records))
    if reasoning is not None:
        write_records(reasoning, (s for r in records for s in r.steps))
    res, status, fail = Counter(), Counter(), Counter()
    for r in records:
        for s in r.steps:
            res[s.resolution] += 1
            st = s.parsed.status
            status[st] += 1
            if is_parse_failure(st):
                fail[f"{st} -> {s.resolution}"] += 1
    from ..text.imagination import imagination_distribution

    asked = [s for r in records for s in r.steps if s.resolution != "forced_stop"]  # the model's own decisions
    sampled = [s for s in asked if s.selection is not None]
    # every sampled chain is a model answer: the chosen one's parse alone hides chains that did not parse
    chains = Counter(c.parsed.status for s in sampled for c in s.samples or ())
    return {
        "resolutions": dict(res),
        "parse_status": dict(status),
        "failures": dict(fail),
        "imaginations": imagination_distribution(s.parsed.imagination for s in asked),
        "selection": {
            "sampled": len(sampled),
            "overruled": sum(s.selection.overruled for s in sampled),
            "chain_parse_status": dict(chains),
        }
        if sampled
        else None,
    }


PARSE_WARN_FRACTION = 0.5  # more than this share of the model's answers unparsed: say so


def parse_warning(parse_status: dict, adapter=None, api: str | None = None) -> str | None:
    """One line when most of the model's answers did not parse (a base model without its --adapter, a
    --mode or --template it was not trained on): the run still ends 0, its actions came from scoring
    the letters after "Action:", not from the model's reasoning. `parse_status` counts every answer: a
    step's, or with --samples every sampled chain's (`selection.chain_parse_status`). `api`: a server's
    (None: a local model); "chat" put the prompts in a chat template a base or navcot-finetuned model never saw."""
    asked = sum(n for st, n in parse_status.items() if st != "not_asked")
    failed = {st: n for st, n in parse_status.items() if is_parse_failure(st)}
    if not asked or sum(failed.values()) <= PARSE_WARN_FRACTION * asked:
        return None
    n = sum(failed.values())
    kinds = ", ".join(f"{st} {k}" for st, k in sorted(failed.items(), key=lambda kv: -kv[1]))
    if api == "chat":
        hint = "--api chat wraps each prompt in the server's chat template: a base or navcot-finetuned model "
        hint += "continues text, so serve it with --api completions (chat is for instruction-tuned models); with "
        hint += "images, which need chat, serve it with a chat template that writes the prompt as it is"
    elif api is not None:
        hint = "does the server serve the finetuned model (navcot export), not its base?"
    elif adapter is None:
        hint = "is --model a base model that needs its --adapter?"
    else:
        hint = "were --mode, --template and the prompt flags those it was trained with?"
    return (
        f"{n} of {asked} model answers ({100 * n / asked:.0f}%) did not parse ({kinds}): their actions come "
        f"from scoring the offered letters, not from the model's reasoning; {hint}"
    )


def score_subset(data_dir: Path, cfg: RolloutConfig, predictions: list[tuple[int, Prediction]], full: bool) -> dict:
    """The scorer's summary, against the split or --subset; with --limit/--shard over those episodes only."""
    from ..evaluation.scorer import ScoreConfig, score_predictions

    score_cfg = ScoreConfig(
        dataset=cfg.dataset, split=cfg.split, partial=not full, subset=cfg.subset, version=cfg.version
    )
    summary, _ = score_predictions(predictions, data_dir, score_cfg)
    return summary
