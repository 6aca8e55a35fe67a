"""`navcot score`: metrics of a predictions file on a split."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from .tables import print_metrics
from .options import Dataset, DataDir, Json, Split


@app.command("score")
def score(
    predictions: Annotated[Path, typer.Argument(help="Predictions: JSON list or JSON lines of {instr_id, trajectory}.")],
    split: Split,
    dataset: Dataset = "r2r",
    data_dir: DataDir = None,
    json_out: Json = False,
    per_episode: Annotated[
        Optional[Path], typer.Option("--per-episode", help="Also write one JSON line per episode to this file.")
    ] = None,
    spl_convention: Annotated[
        str,
        typer.Option(
            "--spl-convention",
            help="hamt: L = ground-truth path length, max(TL, L, 0.01) (HAMT/DUET, NavCoT); "
            "anderson: L = shortest start-goal distance (Matterport3DSimulator eval.py).",
        ),
    ] = "hamt",
    allow_teleport: Annotated[
        bool, typer.Option("--allow-teleport", help="Accept moves between non-adjacent viewpoints.")
    ] = False,
) -> None:
    """Score navigation predictions with TL, NE, OSR, SR, SPL, CLS, nDTW, SDTW (HAMT/DUET definitions).

    Reads PREDICTIONS (R2R submission format; plain viewpoint lists and per-step viewpoint lists also work; a viewpoint repeated by turns in place counts once), the split's episodes and connectivity/ from the data folder.

    Writes the metrics to stdout: a table, or with --json one object with keys tl ne osr sr spl cls ndtw sdtw episodes (rates in percent). --per-episode also writes a JSONL file with instr_id and the same keys.

    Success: final viewpoint < 3 m from the goal (REVERIE: stopping at a viewpoint that sees the target object).

    Example: navcot score preds.json --split val_unseen --dataset r2r --json
    """
    from ..datadir import resolve_data_dir
    from ..evaluation.scorer import ScoreConfig, run_score

    cfg = ScoreConfig(dataset=dataset, split=split, allow_teleport=allow_teleport, spl_convention=spl_convention)
    summary = run_score(predictions, resolve_data_dir(data_dir), cfg, per_episode)
    if json_out:
        typer.echo(json.dumps(summary))
        return
    print_metrics(f"{dataset} {split}: {summary['episodes']} episodes", [(None, summary)])
