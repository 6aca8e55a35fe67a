"""`navcot data ...`: check a data folder, generate R4R, write oracle predictions."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import data_app
from .options import DataDir, Dataset, Json, R4RFile, ReverieVersion


@data_app.command("check")
def check(
    data_dir: DataDir = None,
    split: Annotated[
        Optional[list[str]], typer.Option("--split", help="A split that must be usable (repeatable), e.g. val_unseen.")
    ] = None,
    dataset: Dataset = "r2r",
    deep: Annotated[bool, typer.Option("--deep", help="Read every caption file to count captioned views.")] = False,
    json_out: Json = False,
) -> None:
    """Show what a data folder holds and whether it is valid.

    Reads connectivity/, R2R/, R4R/, RxR/, REVERIE/ and captions/ of the data folder.

    Writes a table (or JSON with --json) of scans, splits with episode counts, and caption coverage. Exits 1 when connectivity is missing, a split references unknown scans or viewpoints, or a split named with --split cannot be loaded.

    Example: navcot data check --data-dir ../shared/data --split val_unseen
    """
    from ..datadir import resolve_data_dir
    from ..datasets.datacheck import check_data

    report = check_data(resolve_data_dir(data_dir), [(dataset, s) for s in split or []], deep_captions=deep)
    if json_out:
        typer.echo(json.dumps({"rows": [r.__dict__ for r in report.rows], "failed": report.failed}))
    else:
        from rich.console import Console
        from rich.table import Table

        table = Table(title="data check")
        for col in ("what", "status", "detail"):
            table.add_column(col)
        colors = {"ok": "green", "missing": "red", "invalid": "red", "info": "cyan"}
        for r in report.rows:
            table.add_row(r.what, f"[{colors.get(r.status, 'white')}]{r.status}[/]", r.detail)
        Console().print(table)
    if report.failed:
        from ..errors import NavcotError

        more = f" (+{len(report.failed) - 1} more)" if len(report.failed) > 1 else ""
        raise NavcotError(f"data check failed: {report.failed[0]}{more}")


@data_app.command("make-r4r")
def make_r4r(
    split: Annotated[str, typer.Option("--split", help="R2R split to join: train, val_seen or val_unseen.")],
    out: Annotated[Path, typer.Option("--out", help="Output JSON file (r4r format: indent 2, sorted keys).")],
    data_dir: DataDir = None,
) -> None:
    """Generate R4R from R2R (google-research r4r rules: join paths whose gap is <= 3 m).

    Reads R2R/R2R_{split}.json and connectivity/ of the data folder.

    Writes OUT atomically (r4r's format: indent 2, sorted keys); val_seen gives 115 paths / 1,035 instructions. Put it at DATA/R4R/R4R_{split}.json and --dataset r4r reads it instead of generating in memory.

    Example: navcot data make-r4r --split val_seen --out R4R_val_seen.json
    """
    from ..datadir import resolve_data_dir
    from ..datasets.r4r import write_r4r

    counts = write_r4r(resolve_data_dir(data_dir), split, out)
    typer.echo(f"{out}: {counts['paths']} paths, {counts['instructions']} instructions (R4R {split})")


@data_app.command("oracle")
def oracle(
    split: Annotated[str, typer.Option("--split", help="Split with ground truth, e.g. val_unseen.")],
    out: Annotated[Path, typer.Option("--out", help="Predictions file to write (R2R submission JSON).")],
    dataset: Dataset = "r2r",
    data_dir: DataDir = None,
    follow_reference: Annotated[
        bool, typer.Option("--follow-reference", help="Walk the annotated path instead of the shortest path to the "
                           "nearest goal (every metric perfect, R4R and RxR included).")
    ] = False,
    turns: Annotated[bool, typer.Option("--turns", help="Log a turn in place before each move, like simulator logs.")] = False,
    version: ReverieVersion = None,
    r4r: R4RFile = None,
) -> None:
    """Write oracle predictions for a split: the shortest path to the nearest goal, or the annotated path.

    Reads the split's episodes and connectivity/ of the data folder.

    Writes OUT as [{instr_id, trajectory: [[vp, heading, elevation], ...]}]. Scoring the shortest-path oracle gives SR 100, SPL 100 on R2R (nDTW about 63 on R4R, whose paths are not shortest by design); --follow-reference gives 100 on every metric: a check of the scorer and the data.

    Example: navcot data oracle --split val_unseen --out oracle.json && navcot score oracle.json --split val_unseen
    """
    from ..datadir import resolve_data_dir
    from ..navigation.oracle import OracleConfig, write_oracle

    cfg = OracleConfig(dataset=dataset, split=split, turns=turns, follow_reference=follow_reference, version=version,
                       r4r_file=r4r)
    n = write_oracle(resolve_data_dir(data_dir), out, cfg)
    typer.echo(f"{out}: {n} oracle trajectories ({dataset} {split})")
