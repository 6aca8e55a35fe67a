"""Score a predictions file against a split: validate every record, then the HAMT/DUET metrics.

Reads the standard R2R submission format (`records.Prediction`: a JSON list, or JSON lines, of
`{"instr_id", "trajectory": [[viewpoint, heading, elevation], ...]}`; '-' is standard input); a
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
from ..records import Prediction as PredictionRecord
from ..records import ScoreRow, display, read_record_list, unique_records, write_records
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


def load_predictions(path, records: list[tuple[int, PredictionRecord]] | None = None) -> list[Prediction]:
    """Read (or take) the prediction records (`records.Prediction` checks their shape); duplicates are an error."""
    lined = records if records is not None else read_record_list(path, PredictionRecord)
    return [Prediction(lineno, rec.instr_id, rec.logged) for lineno, rec in unique_records(lined, display(path))]


def check_prediction(
    pred: Prediction, ep: Episode, graphs: NavGraphs, path: Path, allow_teleport: bool, collapse: bool = True
) -> list[int]:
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
    if not allow_teleport and (jump := g.first_jump(viewpoints)) is not None:
        loc = f"{where(path, pred.lineno, 'trajectory')} (instr_id {pred.instr_id})"
        raise NavcotError(
            f"{loc}: moves from {jump[0]} to {jump[1]}, which are not adjacent (use --allow-teleport to accept)"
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
    for split in spec.instr_ids:
        out.update(spec.episodes_in(split, load_episodes(data_dir, config.dataset, split, **kw)))
    return out, f"{config.dataset} {spec.name} ({'+'.join(spec.instr_ids)})"


def score_predictions(predictions, data_dir: Path, config: ScoreConfig = ScoreConfig()) -> tuple[dict, list[dict]]:
    """(summary, per-episode rows) for a predictions file ('-': standard input) or a list of
    (line, `records.Prediction`); rates in percent.

    The summary has the metric means, `episodes` (how many were scored), and with
    `partial` also `of` (how many the split or subset has) and `scored` (its label).
    """
    if config.spl_convention not in SPL_CONVENTIONS:
        raise NavcotError(
            f"unknown SPL convention {config.spl_convention!r} (choose from {', '.join(SPL_CONVENTIONS)})"
        )
    data_dir = Path(data_dir)
    require(data_dir, "data folder")
    if isinstance(predictions, list):
        preds, predictions = load_predictions("<predictions>", predictions), "<predictions>"
    else:
        preds, predictions = load_predictions(predictions), display(predictions)
        if not preds:  # --partial would print a table of zeros for nothing
            raise NavcotError(f"{predictions}: holds no predictions (an empty list)")
    graphs = NavGraphs.from_data_dir(data_dir)
    episodes, label = load_reference(data_dir, config)
    if episodes and not any(e.has_ground_truth for e in episodes.values()):
        raise NavcotError(f"{label} has no ground-truth paths to score against")
    for p in preds:
        if p.instr_id not in episodes:
            raise NavcotError(
                f"{where(predictions, p.lineno, 'instr_id')}: unknown instr_id {p.instr_id!r} for {label}"
            )
    predicted = {p.instr_id for p in preds}
    missing = [] if config.partial else [i for i in episodes if i not in predicted]
    if missing:
        shown = ", ".join(missing[:3]) + (", ..." if len(missing) > 3 else "")
        raise NavcotError(
            f"{predictions}: {len(missing)} of {len(episodes)} episodes of {label} have no prediction "
            f"({shown}); --partial scores only those the file holds"
        )

    # Check every trajectory first, then score each scan's episodes in one batch.
    by_scan: dict[str, list[int]] = {}
    pred_idx, ref_idx, goal_idx = [], [], []
    for k, p in enumerate(preds):
        ep = episodes[p.instr_id]
        g = graphs[ep.scan]
        pred_idx.append(
            check_prediction(p, ep, graphs, predictions, config.allow_teleport, collapse=config.collapse_turns)
        )
        ref_idx.append([g.ix(v) for v in ep.path])
        goal_idx.append([g.ix(v) for v in ep.goals] if ep.goals else None)
        by_scan.setdefault(ep.scan, []).append(k)
    scores: list = [None] * len(preds)
    for scan, ks in by_scan.items():
        batch = score_batch(
            graphs[scan].distances,
            [pred_idx[k] for k in ks],
            [ref_idx[k] for k in ks],
            [goal_idx[k] for k in ks],
            spl_convention=config.spl_convention,
        )
        for k, s in zip(ks, batch):
            scores[k] = s
    rows = [
        ScoreRow(p.instr_id, **{k: getattr(s, k) * (1 if k in ("tl", "ne") else 100.0) for k in METRIC_KEYS}).to_json()
        for p, s in zip(preds, scores)
    ]  # `records.ScoreRow`s, as the --per-episode file holds them
    summary = summarize(scores)
    if config.partial:
        summary.update(of=len(episodes), scored=label)
    return summary, rows


def run_score(predictions: Path, data_dir: Path, config: ScoreConfig, per_episode: Path | None = None) -> dict:
    """Score and, when asked, write one `records.ScoreRow` line per episode (atomically, only after all
    checks pass; '-': standard output)."""
    summary, rows = score_predictions(predictions, data_dir, config)
    if per_episode is not None:
        write_records(per_episode, (ScoreRow.from_json(r) for r in rows))
    return summary
