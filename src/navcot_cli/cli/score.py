"""`navcot score`: metrics of a predictions file on a split or a published subset."""

from __future__ import annotations

import json
from types import SimpleNamespace

import typer

from . import app
from .options import DataDir, Dataset, DatasetName, Predictions, SplConvention
from .options_data import AllowTeleport, CollapseTurns, Partial, R4RFile, ReverieVersion, ScoreSplit, SplRule, Subset
from .options_outputs import Json, OverwriteFile, PerEpisode
from .tables import print_metrics


@app.command("score")
def score(
    predictions: Predictions,
    split: ScoreSplit = None,
    dataset: Dataset = DatasetName.r2r,
    subset: Subset = None,
    partial: Partial = False,
    collapse_turns: CollapseTurns = False,
    version: ReverieVersion = None,
    r4r: R4RFile = None,
    data_dir: DataDir = None,
    json_out: Json = False,
    per_episode: PerEpisode = None,
    overwrite: OverwriteFile = False,
    spl_convention: SplRule = SplConvention.hamt,
    allow_teleport: AllowTeleport = False,
) -> None:
    """Score navigation predictions with TL, NE, OSR, SR, SPL, CLS, nDTW, SDTW (HAMT/DUET definitions).

    Reads PREDICTIONS (R2R submission format; plain viewpoint lists and per-step viewpoint lists
    also work), the episodes of --split or --subset, and connectivity/ of the data folder. A
    viewpoint repeated by turns in place is one more DTW row, as in HAMT and google-research r4r (it
    changes nDTW and SDTW only); --collapse-turns counts it once.

    Writes the metrics to stdout: a table, or with --json one object with keys tl ne osr sr spl cls
    ndtw sdtw episodes (rates in percent; with --partial also `of`, the size of the split or subset,
    and `scored`). --per-episode also writes a JSONL file with instr_id and the same keys.

    Success: final viewpoint < 3 m from the annotated end (REVERIE: stopping at a viewpoint that
    sees the target object; NE is still measured to the annotated end).

    Example: navcot score preds.json --split val_unseen --json; navcot score mapgpt_preds.json --subset mapgpt72

    As a pipe: navcot data oracle --split val_unseen -o - | navcot score - --split val_unseen
    """
    options = SimpleNamespace(**locals())  # the parsed options by name, for the plain functions below
    from ..datadir import resolve_data_dir
    from ..evaluation.scorer import run_score
    from ..files.guard import check_inputs, check_outputs

    cfg = score_config(options)
    data = resolve_data_dir(data_dir)
    check_inputs(files=[predictions, r4r])
    check_outputs(
        files=[per_episode],
        inputs=[predictions, r4r],
        data_dir=data,
        flag="--per-episode",
        overwrite=overwrite,
        replaces=[per_episode],
    )
    print_scores(options, run_score(predictions, data, cfg, per_episode))


def score_config(o: SimpleNamespace):
    """The scorer's `ScoreConfig`; a split or a subset must be named."""
    from ..errors import NavcotError
    from ..evaluation.scorer import ScoreConfig

    if o.split is None and o.subset is None:
        raise NavcotError("name a split (--split val_unseen) or a published subset (--subset mapgpt72)")
    return ScoreConfig(
        dataset=o.dataset.value,
        split=o.split,
        allow_teleport=o.allow_teleport,
        spl_convention=o.spl_convention.value,
        partial=o.partial,
        collapse_turns=o.collapse_turns,
        subset=o.subset,
        version=o.version,
        r4r_file=o.r4r,
    )


def print_scores(o: SimpleNamespace, summary: dict) -> None:
    """The metrics: one JSON object (--json) or a table, on stderr when --per-episode went to stdout."""
    err = str(o.per_episode) == "-"
    if o.json_out:
        typer.echo(json.dumps(summary), err=err)
        return
    what = summary.get("scored") or (f"{o.dataset.value} {o.subset}" if o.subset else f"{o.dataset.value} {o.split}")
    count = (
        f"{summary['episodes']} of {summary['of']} episodes (--partial)"
        if o.partial
        else f"{summary['episodes']} episodes"
    )
    turns = ", turns collapsed" if o.collapse_turns else ""
    print_metrics(f"{what}: {count}{turns}", [(None, summary)], err=err)
