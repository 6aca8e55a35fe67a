"""`navcot report`: one self-contained HTML page showing what the agent did and why.

Reads a rollout's predictions (`records.Prediction`) and reasoning (`records.RolloutStep`,
one line per step; either may be '-', standard input), optionally landmarks
(`records.Landmarks`), the split's ground truth and the navigation graphs; writes

    OUT/report.html          summary metrics, summary charts, a sortable episode
                             table, and per episode a top-down map next to the
                             step-by-step chain (options, imagination, filtered
                             observation, action, did it leave the path)
                             and, for a visual rollout, each option's view image
                             (`report_views`)
    OUT/summary.json         the same numbers as data
    OUT/plots/*.png          every chart alone (episode maps: OUT/plots/episodes/)

Everything is checked before anything is written, so bad input gives one
`NavcotError` line and no half-written report. The page needs no network:
CSS and the sorting script are inline, images are base64 PNGs, and every piece
of text that came from a model or a data file is HTML-escaped.
"""

from __future__ import annotations

import random
import re
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from ..errors import NavcotError, where
from ..files.atomic import atomic_dir, write_json
from ..files.folders import folder_problem
from ..progress import progress
from ..records import Landmarks, RolloutStep, display, read_records
from .report_analysis import episode_row, summarize_rows
from .report_views import view_images


@dataclass(frozen=True)
class ReportConfig:
    split: str = "val_unseen"
    dataset: str = "r2r"
    episodes: tuple[str, ...] | None = None  # keep only these instr_ids
    sample: int | None = None  # or a random sample of this many
    seed: int = 0
    landmarks: Path | None = None  # extract-landmarks JSONL (optional)
    views: Path | None = None  # a visual rollout's folder of views (None: its run card's, else DATA/views)
    dpi: int = 90
    title: str = "navcot report"
    progress: bool = False  # rich progress bar on stderr
    overwrite: bool = False  # replace an earlier report folder at --out (never a folder of other files)


# --- reading and checking the inputs ---------------------------------------------------------


def _load_predictions(path: Path, episodes: dict, graphs, split: str) -> dict[str, tuple[int, list[str]]]:
    """instr_id -> (line, agent viewpoints as logged, turns in place repeating one), checked against the
    split and graphs.
    The scorer's reader parses and shape-checks the file; unlike `navcot score`, a report accepts a
    rollout that covers only part of the split."""
    from ..evaluation.scorer import check_prediction, load_predictions

    out: dict[str, tuple[int, list[str]]] = {}
    path = display(path)
    for p in load_predictions(path):
        ep = episodes.get(p.instr_id)
        if ep is None:
            raise NavcotError(
                f"{where(path, p.lineno, 'instr_id')}: {p.instr_id!r} is not an episode of {split} "
                "(wrong --split or --dataset?)"
            )
        check_prediction(p, ep, graphs, path, allow_teleport=True)  # a report shows teleports as they are
        out[p.instr_id] = (p.lineno, p.logged)
    if not out:
        raise NavcotError(f"{path}: no predictions")
    return out


def _load_reasoning(path, keep: set[str]) -> tuple[dict[str, list[tuple[int, RolloutStep]]], int]:
    """instr_id -> (line, step) sorted by step (only for `keep`), and how many lines were for other episodes."""
    steps: dict[str, dict[int, tuple[int, RolloutStep]]] = defaultdict(dict)
    other = 0
    for line, rec in read_records(path, RolloutStep):
        if rec.instr_id not in keep:
            other += 1
            continue
        seen = steps[rec.instr_id].get(rec.step)
        if seen is not None:
            raise NavcotError(
                f"{where(display(path), line, 'step')}: step {rec.step} of {rec.instr_id!r} repeats line {seen[0]}"
            )
        steps[rec.instr_id][rec.step] = (line, rec)
    return {iid: [d[k] for k in sorted(d)] for iid, d in steps.items()}, other


def select_episodes(ids: list[str], cfg: ReportConfig, source: Path) -> list[str]:
    """The instr_ids to show, in the predictions' order; sampling is seeded and order-independent."""
    if cfg.episodes is not None and cfg.sample is not None:
        raise NavcotError("give --episodes or --sample, not both")
    if cfg.episodes is not None:
        known = set(ids)
        missing = [e for e in cfg.episodes if e not in known]
        if missing:
            raise NavcotError(f"--episodes: {missing[0]!r} is not in {source}")
        wanted = set(cfg.episodes)
        return [i for i in ids if i in wanted]
    if cfg.sample is not None:
        if cfg.sample < 1:
            raise NavcotError(f"--sample must be at least 1, got {cfg.sample}")
        # Sample from the sorted ids so the choice does not depend on the file's order.
        chosen = set(random.Random(cfg.seed).sample(sorted(ids), min(cfg.sample, len(ids))))
        return [i for i in ids if i in chosen]
    return list(ids)


# --- the stage ------------------------------------------------------------------------------


def _charts(summary: dict, dpi: int, cfg_landmarks: bool) -> list[tuple[str, bytes, str]]:
    from .report_plots import binned_chart, rate_by_step_chart

    src = summary["imagination_match_source"]
    return [
        (
            "by_gt_length",
            binned_chart(
                "Success and nDTW by ground-truth path length", "ground-truth path length", summary["by_gt_length"], dpi
            ),
            "SR (fraction of episodes stopping within 3 m of the goal) and mean nDTW, by ground-truth path length.",
        ),
        (
            "by_moves",
            binned_chart("Success and nDTW by number of agent moves", "agent moves", summary["by_moves"], dpi),
            "SR and mean nDTW by how many moves the agent made before stopping.",
        ),
        (
            "imagination_by_step",
            rate_by_step_chart(
                "Imagination matched " + ("a landmark" if cfg_landmarks else "the instruction"),
                "fraction of steps",
                summary["imagination_by_step"],
                [("success", "successful episodes"), ("failure", "failed episodes")],
                dpi,
            ),
            f"Per step index: how often the imagination matched {src} (steps whose imagination is empty or 'stop' not "
            "counted).",
        ),
        (
            "fo_disagree_by_step",
            rate_by_step_chart(
                "Filtered observation vs action",
                "fraction of steps",
                summary["fo_disagree_by_step"],
                [("disagree", "filtered obs. names another option"), ("left_gt", "action left the ground-truth path")],
                dpi,
            ),
            "Per step index: where the option named by the filtered observation is not the action taken, "
            "next to how often the action left the ground-truth path.",
        ),
    ]


def build_report(predictions: Path, reasoning: Path, out_dir: Path, data_dir: Path, cfg: ReportConfig) -> dict:
    """Check the inputs, then write OUT/report.html, OUT/summary.json and OUT/plots/. Returns the summary."""
    from .report_html import render_page

    if not 30 <= cfg.dpi <= 600:
        raise NavcotError(f"--dpi must be between 30 and 600, got {cfg.dpi}")
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    _check_output(predictions, reasoning, out_dir, cfg)
    got = _read_inputs(predictions, reasoning, data_dir, cfg)

    # Scores and per-step analysis for every chosen episode (nothing written yet).
    eps = got.episodes
    rows = [
        episode_row(eps[i], got.graphs[eps[i].scan], got.preds[i][1], got.steps.get(i, []), got.landmarks.get(i, []))
        for i in got.chosen
    ]
    source = "a landmark of the instruction" if cfg.landmarks else "a phrase of the instruction (no landmarks file)"
    summary = summarize_rows(rows, source)
    summary["reasoning_lines_for_other_episodes"] = got.other
    shown = view_images(predictions, rows, data_dir, cfg.views)  # a visual rollout's thumbnails, checked now
    t_analysis = time.perf_counter() - t0

    maps = _episode_maps(rows, got.graphs, cfg)
    charts = _charts(summary, cfg.dpi, bool(cfg.landmarks))
    t_plots = time.perf_counter() - t0 - t_analysis

    inputs = _inputs_shown(predictions, reasoning, cfg, len(rows), len(got.preds))
    if shown is not None:
        inputs["views"] = f"{shown.views.name} ({shown.observations}, --image-size {shown.image_size})"
        summary["view_images"] = len(shown.urls)
    page = render_page(cfg.title, inputs, summary, charts, rows, maps, shown.urls if shown else None)
    _write_folder(out_dir, cfg.overwrite, rows, maps, charts, {**summary, "inputs": inputs}, page)
    summary["seconds"] = {
        "analysis": round(t_analysis, 3),
        "plots": round(t_plots, 3),
        "total": round(time.perf_counter() - t0, 3),
    }
    summary["html_bytes"] = len(page.encode("utf-8"))
    summary["report"] = str(out_dir / "report.html")
    return summary


def _check_output(predictions: Path, reasoning: Path, out_dir: Path, cfg: ReportConfig) -> None:
    """The inputs' names and the report folder, before any input is read."""
    if str(predictions) == "-" and str(reasoning) == "-":
        raise NavcotError("--predictions and --reasoning cannot both be '-' (standard input)")
    if out_dir.exists() and not out_dir.is_dir():
        raise NavcotError(f"--out {out_dir} is a file; give a folder for the report")
    why = folder_problem(out_dir, cfg.overwrite)
    if why:  # before the inputs are read
        raise NavcotError(why)


class _Inputs(NamedTuple):
    episodes: dict  # instr_id -> the split's Episode
    graphs: object  # NavGraphs
    preds: dict[str, tuple[int, list[str]]]  # instr_id -> (line, agent viewpoints as logged)
    chosen: list[str]  # the instr_ids shown, in the predictions' order
    steps: dict[str, list[RolloutStep]]  # instr_id -> its reasoning steps, sorted
    other: int  # reasoning lines of episodes not shown
    landmarks: dict[str, list[str]]  # instr_id -> landmarks ({} without a landmarks file)


def _read_inputs(predictions: Path, reasoning: Path, data_dir: Path, cfg: ReportConfig) -> _Inputs:
    """Every input read and checked against the split and the graphs: one NavcotError line otherwise."""
    from ..datasets import load_episodes
    from ..env import NavGraphs

    episodes = {e.instr_id: e for e in load_episodes(data_dir, cfg.dataset, cfg.split)}
    graphs = NavGraphs.from_data_dir(data_dir)
    preds = _load_predictions(predictions, episodes, graphs, f"{cfg.dataset} {cfg.split}")
    chosen = select_episodes(list(preds), cfg, predictions)
    if not chosen:
        raise NavcotError("no episodes selected (--episodes is empty)")
    for iid in chosen:
        if not episodes[iid].has_ground_truth:
            raise NavcotError(
                f"{where(predictions, preds[iid][0], 'instr_id')}: {iid!r} has no ground-truth path "
                f"in split {cfg.split!r}; a report needs one"
            )
    lined_steps, other = _load_reasoning(reasoning, set(chosen))
    landmarks = (
        {r.instr_id: list(r.landmarks) for _, r in read_records(cfg.landmarks, Landmarks)} if cfg.landmarks else {}
    )
    if cfg.landmarks and not any(iid in landmarks for iid in chosen):  # another split's: matched nothing
        raise NavcotError(
            f"--landmarks {display(cfg.landmarks)}: names none of the {len(chosen)} episodes shown "
            f"({'it is empty' if not landmarks else 'of another split?'}); give the `navcot extract-landmarks` "
            f"output of {cfg.dataset} {cfg.split}, or leave it out"
        )
    if other and not lined_steps:
        raise NavcotError(
            f"{display(reasoning)}: none of its {other} lines is of an episode of {display(predictions)} shown "
            "here: the reasoning of another rollout?"
        )
    for iid in chosen:  # a step recorded on a viewpoint outside the scan means the files do not belong together
        for line, rec in lined_steps.get(iid, []):
            if rec.viewpoint not in graphs[episodes[iid].scan]:
                raise NavcotError(
                    f"{where(display(reasoning), line, 'viewpoint')}: {rec.viewpoint!r} ({iid!r} step "
                    f"{rec.step}) is not in scan {episodes[iid].scan}"
                )
        _check_steps_follow(lined_steps.get(iid, []), preds[iid], iid, reasoning, predictions)
    steps = {iid: [rec for _, rec in got] for iid, got in lined_steps.items()}
    return _Inputs(episodes, graphs, preds, chosen, steps, other, landmarks)


def _check_steps_follow(lined: list, pred: tuple[int, list[str]], iid: str, reasoning, predictions) -> None:
    """Step k stands where the trajectory is after k moves and leads where it goes next: steps of another
    rollout of the same episodes (same scan, other moves) otherwise mix into the report."""
    pred_line, logged = pred
    at = [v for i, v in enumerate(logged) if i == 0 or v != logged[i - 1]]  # a turn in place repeats one
    have = {rec.step for _, rec in lined}
    missing = [k for k in range(len(at) - 1) if k not in have]  # every move was a decision with its step
    if missing:  # a file cut short (at a line's end, so every line reads): its statistics would be of a part
        raise NavcotError(
            f"{display(reasoning)}: {iid!r} has no step {missing[0]} ({len(missing)} of its {len(at) - 1} moves "
            f"have none; its trajectory: {where(display(predictions), pred_line)}): a reasoning file cut short, "
            "or of another rollout?"
        )
    for line, rec in lined:
        here = at[rec.step] if rec.step < len(at) else None
        ahead = at[rec.step + 1] if rec.step + 1 < len(at) else None
        moved = rec.action_viewpoint is not None and rec.action_viewpoint != rec.viewpoint
        if here != rec.viewpoint or (moved and ahead != rec.action_viewpoint):
            where_pred = f"{where(display(predictions), pred_line)}"
            raise NavcotError(
                f"{where(display(reasoning), line, 'viewpoint')}: {iid!r} step {rec.step} goes "
                f"{rec.viewpoint} -> {rec.action_viewpoint}, but its trajectory ({where_pred}) goes {here} -> "
                f"{ahead}: predictions and reasoning of two rollouts?"
            )


def _episode_maps(rows: list[dict], graphs, cfg: ReportConfig) -> list[bytes]:
    """Each row's top-down map as PNG bytes: one reusable figure per scan, episodes grouped by scan."""
    from .report_plots import ScanPlotter

    maps: list[bytes] = [b""] * len(rows)
    with progress(len(rows), "rendering episodes", quiet=not cfg.progress) as advance:
        by_scan: dict[str, list[int]] = defaultdict(list)
        for k, r in enumerate(rows):
            by_scan[r["scan"]].append(k)
        for scan in sorted(by_scan):
            plotter = ScanPlotter(graphs[scan], dpi=cfg.dpi)
            for k in by_scan[scan]:
                maps[k] = plotter.render(rows[k]["gt_path"], rows[k]["agent_path"])
                advance()
            plotter.close()
    return maps


def _inputs_shown(predictions: Path, reasoning: Path, cfg: ReportConfig, shown: int, predicted: int) -> dict:
    """What the report was made from, as its page and summary.json name it."""
    inputs = {
        "predictions": Path(display(predictions)).name,
        "reasoning": Path(display(reasoning)).name,
        "dataset": cfg.dataset,
        "split": cfg.split,
        "episodes": f"{shown} of {predicted} predicted",
    }
    if cfg.landmarks:
        inputs["landmarks"] = Path(cfg.landmarks).name
    if cfg.sample is not None:
        inputs["sample"] = f"{cfg.sample} (seed {cfg.seed})"
    return inputs


def _write_folder(out_dir: Path, overwrite: bool, rows, maps, charts, summary: dict, page: str) -> None:
    """OUT/plots/ (episode maps and charts), OUT/summary.json and OUT/report.html, built beside and swapped in."""
    with atomic_dir(out_dir, overwrite=overwrite) as tmp:  # built beside, swapped in whole
        plots = tmp / "plots"
        (plots / "episodes").mkdir(parents=True)
        for k, r in enumerate(rows):
            (plots / "episodes" / f"{_safe(r['instr_id'])}.png").write_bytes(maps[k])
        for name, png, _ in charts:
            (plots / f"{name}.png").write_bytes(png)
        table = [{k: v for k, v in r.items() if k not in ("chain", "instruction", "landmarks")} for r in rows]
        write_json(tmp / "summary.json", {**summary, "episodes_table": table}, indent=1)
        (tmp / "report.html").write_text(page, encoding="utf-8")


def _safe(instr_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", instr_id)
