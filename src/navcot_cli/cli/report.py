"""`navcot report`: an HTML page of what the agent did and why."""

from __future__ import annotations

import json
from types import SimpleNamespace

from . import app
from .options import DataDir, Dataset, DatasetName, Predictions, Seed, Split
from .options_data import Episodes, ReasoningIn, ReportLandmarks, ReportViews, Sample
from .options_outputs import Dpi, Json, OverwriteFolder, Quiet, ReportOut, Title
from .tables import print_metrics

# What `--json` prints of the report's summary.json.
JSON_KEYS = (
    "report",
    "episodes",
    "metrics",
    "steps",
    "parse_failures",
    "imagination_match_rate",
    "imaginations",
    "fo_action_disagreements",
    "fo_action_checked",
    "fo_disagree_fo_right",
    "fo_disagree_action_right",
    "left_gt_episodes",
    "seconds",
    "html_bytes",
)


@app.command("report")
def report(
    predictions: Predictions,
    reasoning: ReasoningIn,
    out: ReportOut,
    split: Split = "val_unseen",
    dataset: Dataset = DatasetName.r2r,
    data_dir: DataDir = None,
    landmarks: ReportLandmarks = None,
    views: ReportViews = None,
    episodes: Episodes = None,
    sample: Sample = None,
    seed: Seed = 0,
    title: Title = "navcot report",
    dpi: Dpi = 90,
    overwrite: OverwriteFolder = False,
    json_out: Json = False,
    quiet: Quiet = False,
) -> None:
    """Write a self-contained HTML report of a rollout: summary metrics and charts, a sortable
    table of episodes, and per episode a top-down map of the navigation graph (ground truth,
    agent, start, goal) next to the step-by-step reasoning (options, imagination, filtered
    observation, action, and whether the action left the ground-truth path; a visual rollout's options
    with their view images, inline).

    Reads: PREDICTIONS (R2R submission JSON), --reasoning (rollout JSONL), the split's
    ground truth and connectivity from the data folder, optionally --landmarks; for a visual rollout
    (--observations images|both) the views its run card names (or --views).
    Writes: OUT/report.html (no network needed: CSS, script and images inline),
    OUT/summary.json, OUT/plots/*.png and OUT/plots/episodes/<instr_id>.png.

    Example: navcot report runs/val_unseen.json --reasoning runs/val_unseen.steps.jsonl --split val_unseen
    --out runs/report --sample 50 --seed 0
    """
    options = SimpleNamespace(**locals())  # the parsed options by name, for the plain functions below
    from ..datadir import resolve_data_dir
    from ..evaluation.report import build_report
    from ..files.guard import check_inputs, check_outputs

    cfg = report_config(options)
    data = resolve_data_dir(data_dir)
    check_inputs(files=[predictions, reasoning, landmarks], folders=[views])
    check_outputs(
        files=[out / "report.html", out / "summary.json"],
        folders=[out],
        inputs=[predictions, reasoning, landmarks, views],
        data_dir=data,
        overwrite=overwrite,
    )
    print_report_summary(build_report(predictions, reasoning, out, data, cfg), json_out)


def report_config(o: SimpleNamespace):
    """The report stage's `ReportConfig` from the options."""
    from ..evaluation.report import ReportConfig

    return ReportConfig(
        split=o.split,
        dataset=o.dataset.value,
        episodes=tuple(e.strip() for e in o.episodes.split(",") if e.strip()) if o.episodes is not None else None,
        sample=o.sample,
        seed=o.seed,
        landmarks=o.landmarks,
        views=o.views,
        title=o.title,
        dpi=o.dpi,
        progress=not o.quiet and not o.json_out,
        overwrite=o.overwrite,
    )


def print_report_summary(summary: dict, json_out: bool) -> None:
    """What the page shows at its top: one JSON object (--json), or the metrics table and a few lines."""
    if json_out:
        print(json.dumps({k: summary[k] for k in JSON_KEYS}))
        return
    print_metrics(f"navcot report: {summary['episodes']} episodes -> {summary['report']}", [(None, summary["metrics"])])
    rate = summary["imagination_match_rate"]
    print(
        f"steps {summary['steps']}, parse failures {summary['parse_failures']}, "
        f"imagination matched {'-' if rate is None else f'{100 * rate:.1f}%'}, "
        f"filtered obs != action {summary['fo_action_disagreements']}/{summary['fo_action_checked']}, "
        f"{summary['seconds']['total']:.1f} s"
    )
    from ..text.imagination import describe

    print(f"imaginations: {describe(summary['imaginations'])}")
