"""Score a predictions file against a split: validate every record, then the HAMT/DUET metrics.

Reads the standard R2R submission format (a JSON list, or JSON lines, of
`{"instr_id", "trajectory": [[viewpoint, heading, elevation], ...]}`); a
trajectory may also be a plain list of viewpoints, or DUET's list of per-step
viewpoint lists. A viewpoint repeated by turns in place stays in the list, one
DTW row per repeat as HAMT and google-research r4r count it (`metrics.py` says
what that changes: only nDTW/SDTW); `collapse_turns=True` scores the collapsed
path instead.

The episodes scored against are a split, a published subset of one or more
splits (`subset`, see `datasets/subsets.py`), and with `partial=True` only those
the file holds (a rollout's `--limit` or `--shard`); the summary then says how
many of the split or subset that is.

Every problem is one `NavcotError` naming the file, line (list item number
for a JSON list) and record, raised before anything is written.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..datadir import require
from ..datasets import load_episodes
from ..datasets.episodes import Episode
from ..env.graph import NavGraphs
from ..errors import NavcotError, where
from ..jsonl import read_json_or_jsonl, write_jsonl
from .metrics import METRIC_KEYS, SPL_CONVENTIONS, score_batch, summarize


@dataclass(frozen=True)
class ScoreConfig:
    dataset: str = "r2r"
    split: str | None = "val_unseen"  # with a subset: None (all its splits) or one of them
    allow_teleport: bool = False  # accept jumps between non-adjacent viewpoints (TL then uses graph distance)
    spl_convention: str = "hamt"  # "hamt" (HAMT/DUET) or "anderson" (Matterport3DSimulator eval.py)
    partial: bool = False  # score only the predicted episodes (a rollout's --limit or --shard)
    collapse_turns: bool = False  # drop repeated viewpoints before scoring (nDTW/SDTW change, nothing else)
    subset: str | None = None  # a published subset by name (datasets.subsets.SUBSETS) or a subset file
    version: str | None = None  # REVERIE v1/v2 (default v2)
    r4r_file: Path | None = None  # an R4R file instead of R4R/R4R_{split}.json under the data folder


@dataclass
class Prediction:
    lineno: int
    instr_id: str
    logged: list[str]  # every viewpoint as the file lists it, turns in place repeating one

    @property
    def viewpoints(self) -> list[str]:
        """The path with consecutive repeats collapsed (the moves the agent made)."""
        return collapse_turns(self.logged)


def collapse_turns(viewpoints: list[str]) -> list[str]:
    return [v for i, v in enumerate(viewpoints) if i == 0 or v != viewpoints[i - 1]]


_NUMBER = (float, int)  # exact types: JSON numbers decode to these (and bool is excluded)


def _steps_to_viewpoints(traj) -> list[str]:
    """Flatten any accepted trajectory form into the visited viewpoints (ValueError says what is wrong)."""
    if not isinstance(traj, list):
        raise ValueError(f"trajectory must be a list, got {type(traj).__name__}")
    if not traj:
        raise ValueError("trajectory is empty (it must at least contain the start viewpoint)")
    out: list[str] = []
    for k, step in enumerate(traj):
        kind = type(step)
        if kind is list and len(step) == 3 and type(step[0]) is str and type(step[1]) in _NUMBER \
                and type(step[2]) in _NUMBER:
            out.append(step[0])  # [viewpoint, heading, elevation]: the common case, checked first
        elif kind is str:  # plain viewpoint list
            out.append(step)
        elif kind in (list, tuple) and step and all(type(x) is str for x in step):  # per-step viewpoint list (DUET)
            out.extend(step)
        elif kind in (list, tuple) and step and type(step[0]) is str:
            raise ValueError(f"step {k} must be [viewpoint, heading, elevation] or a list of viewpoints")
        else:
            raise ValueError(f"step {k} is not a viewpoint id, [viewpoint, heading, elevation] or viewpoint list")
    return out


def load_predictions(path: Path) -> list[Prediction]:
    """Parse and shape-check a predictions file; duplicates are an error."""
    preds: list[Prediction] = []
    first_line: dict[str, int] = {}
    for lineno, rec in read_json_or_jsonl(path):
        if not isinstance(rec, dict):
            raise NavcotError(f"{where(path, lineno)}: expected an object with instr_id and trajectory, got {type(rec).__name__}")
        for field in ("instr_id", "trajectory"):
            if field not in rec:
                raise NavcotError(f"{where(path, lineno, field)} is missing")
        instr_id = rec["instr_id"]
        if not isinstance(instr_id, (str, int)) or isinstance(instr_id, bool):
            raise NavcotError(f"{where(path, lineno, 'instr_id')} must be a string")
        instr_id = str(instr_id)
        if instr_id in first_line:
            raise NavcotError(
                f"{where(path, lineno, 'instr_id')}: duplicate instr_id {instr_id!r} (first at line {first_line[instr_id]})"
            )
        first_line[instr_id] = lineno
        try:
            viewpoints = _steps_to_viewpoints(rec["trajectory"])
        except ValueError as e:
            raise NavcotError(f"{where(path, lineno, 'trajectory')} (instr_id {instr_id}): {e}") from None
        preds.append(Prediction(lineno, instr_id, viewpoints))
    return preds


def check_prediction(pred: Prediction, ep: Episode, graphs: NavGraphs, path: Path, allow_teleport: bool,
                     collapse: bool = True) -> list[int]:
    """The trajectory's viewpoint indices (turns in place kept unless `collapse`), after checking
    its viewpoints, its start and (unless allowed) its moves."""
    g = graphs[ep.scan]
    viewpoints = pred.viewpoints if collapse else pred.logged
    idx = [g.index.get(vp) for vp in viewpoints]
    if None in idx or viewpoints[0] != ep.path[0]:
        loc = f"{where(path, pred.lineno, 'trajectory')} (instr_id {pred.instr_id})"
        if None in idx:
            raise NavcotError(f"{loc}: unknown viewpoint {viewpoints[idx.index(None)]!r} in scan {ep.scan}")
        raise NavcotError(f"{loc}: starts at {viewpoints[0]}, but the episode starts at {ep.path[0]}")
    if not allow_teleport:
        nbrs = g.neighbors
        for a, b in zip(idx[:-1], idx[1:]):
            if a != b and b not in nbrs[a]:
                loc = f"{where(path, pred.lineno, 'trajectory')} (instr_id {pred.instr_id})"
                raise NavcotError(
                    f"{loc}: moves from {g.ids[a]} to {g.ids[b]}, which are not adjacent (use --allow-teleport to accept)"
                )
    return idx


def load_reference(data_dir: Path, config: ScoreConfig) -> tuple[dict[str, Episode], str]:
    """The episodes to score against, by instr_id, and a label saying what they are."""
    from ..datasets.subsets import load_subset

    kw = {"version": config.version, "file": config.r4r_file}
    if config.subset is None:
        if config.split is None:
            raise NavcotError("name a split (--split) or a published subset (--subset)")
        episodes = load_episodes(data_dir, config.dataset, config.split, **kw)
        return {e.instr_id: e for e in episodes}, f"{config.dataset} {config.split}"
    spec = load_subset(data_dir, config.subset, config.dataset, config.split)
    out: dict[str, Episode] = {}
    for split, ids in spec.instr_ids.items():
        by_id = {e.instr_id: e for e in load_episodes(data_dir, config.dataset, split, **kw)}
        for x in ids:
            if x not in by_id:
                raise NavcotError(f"{spec.source}: instr_id {x!r} of subset {spec.name} is not in {config.dataset} {split}")
            out[x] = by_id[x]
    return out, f"{config.dataset} {spec.name} ({'+'.join(spec.instr_ids)})"


def score_predictions(predictions: Path, data_dir: Path, config: ScoreConfig = ScoreConfig()) -> tuple[dict, list[dict]]:
    """(summary, per-episode rows) for a predictions file; rates in percent.

    The summary has the metric means, `episodes` (how many were scored), and with
    `partial` also `of` (how many the split or subset has) and `scored` (its label).
    """
    if config.spl_convention not in SPL_CONVENTIONS:
        raise NavcotError(f"unknown SPL convention {config.spl_convention!r} (choose from {', '.join(SPL_CONVENTIONS)})")
    predictions, data_dir = Path(predictions), Path(data_dir)
    require(data_dir, "data folder")
    graphs = NavGraphs.from_data_dir(data_dir)
    preds = load_predictions(predictions)
    episodes, label = load_reference(data_dir, config)
    if episodes and not any(e.has_ground_truth for e in episodes.values()):
        raise NavcotError(f"{label} has no ground-truth paths to score against")
    for p in preds:
        if p.instr_id not in episodes:
            raise NavcotError(f"{where(predictions, p.lineno, 'instr_id')}: unknown instr_id {p.instr_id!r} for {label}")
    predicted = {p.instr_id for p in preds}
    missing = [] if config.partial else [i for i in episodes if i not in predicted]
    if missing:
        shown = ", ".join(missing[:3]) + (", ..." if len(missing) > 3 else "")
        raise NavcotError(f"{predictions}: {len(missing)} of {len(episodes)} episodes of {label} have no prediction "
                          f"({shown}); --partial scores only those the file holds")

    # Check every trajectory first, then score each scan's episodes in one batch.
    by_scan: dict[str, list[int]] = {}
    pred_idx, ref_idx, goal_idx = [], [], []
    for k, p in enumerate(preds):
        ep = episodes[p.instr_id]
        g = graphs[ep.scan]
        pred_idx.append(check_prediction(p, ep, graphs, predictions, config.allow_teleport, collapse=config.collapse_turns))
        ref_idx.append([g.ix(v) for v in ep.path])
        goal_idx.append([g.ix(v) for v in ep.goals] if ep.goals else None)
        by_scan.setdefault(ep.scan, []).append(k)
    scores: list = [None] * len(preds)
    for scan, ks in by_scan.items():
        batch = score_batch(graphs[scan].distances, [pred_idx[k] for k in ks], [ref_idx[k] for k in ks],
                            [goal_idx[k] for k in ks], spl_convention=config.spl_convention)
        for k, s in zip(ks, batch):
            scores[k] = s
    rows = []
    for p, s in zip(preds, scores):
        row = {"instr_id": p.instr_id}
        for k in METRIC_KEYS:
            v = getattr(s, k)
            row[k] = v if k in ("tl", "ne") else 100.0 * v
        rows.append(row)
    summary = summarize(scores)
    if config.partial:
        summary.update(of=len(episodes), scored=label)
    return summary, rows


def run_score(predictions: Path, data_dir: Path, config: ScoreConfig, per_episode: Path | None = None) -> dict:
    """Score and, when asked, write one JSON line per episode (atomically, only after all checks pass)."""
    summary, rows = score_predictions(predictions, data_dir, config)
    if per_episode is not None:
        write_jsonl(per_episode, rows)
    return summary
