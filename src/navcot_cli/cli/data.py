"""`navcot data ...`: every data-folder helper in one place.

check (what a data folder holds) -> synthetic (a world without real data) -> make-r4r ->
import-captions -> oracle / random-walk (the yardsticks' predictions); validate (a file against
a record format, see `navcot schema`).
"""

from __future__ import annotations

import json

import typer

from . import data_app
from .options import DataDir, Dataset, DatasetName, Seed, Split
from .options_data import (
    CaptionSource,
    CaptionsOut,
    Deep,
    FileToCheck,
    FollowReference,
    GroundTruthSplit,
    R2RSplit,
    R4RFile,
    R4ROut,
    RecordFormatOption,
    RequiredSplits,
    ReverieVersion,
    SourceFormat,
    SourceScans,
    TrainPaths,
    Turns,
    UnseenScans,
    ValPaths,
    WalkSteps,
    WorldOut,
    WorldScans,
    WorldViews,
)
from .options_outputs import Json, OutPredictions, OverwriteFile, OverwriteFolder


@data_app.command("check")
def check(
    data_dir: DataDir = None,
    split: RequiredSplits = None,
    dataset: Dataset = DatasetName.r2r,
    deep: Deep = False,
    json_out: Json = False,
) -> None:
    """Show what a data folder holds and whether it is valid.

    Reads connectivity/, R2R/, R4R/, RxR/, REVERIE/ and captions/ of the data folder.

    Writes a table (or JSON with --json) of scans, splits with episode counts, and caption coverage.
    Exits 1 when connectivity is missing, a split references unknown scans or viewpoints, or a split
    named with --split cannot be loaded.

    Example: navcot data check --data-dir ../shared/data --split val_unseen
    """
    from ..datadir import resolve_data_dir
    from ..datasets.datacheck import check_data

    report = check_data(resolve_data_dir(data_dir), [(dataset.value, s) for s in split or []], deep_captions=deep)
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


@data_app.command("synthetic")
def synthetic(
    out: WorldOut,
    scans: WorldScans = 6,
    unseen_scans: UnseenScans = 2,
    train_paths: TrainPaths = 40,
    val_paths: ValPaths = 10,
    seed: Seed = 0,
    views: WorldViews = False,
    overwrite: OverwriteFolder = False,
) -> None:
    """Generate a small synthetic world in the official data layout (no real data needed).

    Writes OUT/connectivity/, OUT/R2R/R2R_{train,val_seen,val_unseen,test}.json and
    OUT/captions/langnav/ (captions naming each neighbour's room and object), so every navcot
    stage runs on it with --data-dir OUT; with --views also OUT/views/ (the images those captions
    describe, in the layout --views of build-sft and rollout reads).

    Example: navcot data synthetic --out /tmp/synth && navcot data check --data-dir /tmp/synth
    """
    from ..datasets.synthetic import make_synthetic_world
    from ..errors import NavcotError
    from ..files.atomic import atomic_dir
    from ..files.guard import check_outputs

    if unseen_scans >= scans:
        raise NavcotError(f"--unseen-scans {unseen_scans}: must be fewer than --scans {scans} (train needs a scan)")
    check_outputs(folders=[out], overwrite=overwrite)
    with atomic_dir(out, overwrite=overwrite) as tmp:  # built beside, swapped in whole: a kill leaves no half world
        stats = make_synthetic_world(
            tmp,
            scans=scans,
            unseen_scans=unseen_scans,
            train_paths=train_paths,
            val_paths=val_paths,
            seed=seed,
            views=views,
        )
    typer.echo(json.dumps(stats))


@data_app.command("make-r4r")
def make_r4r(
    split: R2RSplit,
    out: R4ROut,
    data_dir: DataDir = None,
    overwrite: OverwriteFile = False,
) -> None:
    """Generate R4R from R2R (google-research r4r rules: join paths whose gap is <= 3 m).

    Reads R2R/R2R_{split}.json and connectivity/ of the data folder.

    Writes OUT atomically (r4r's format: indent 2, sorted keys); val_seen gives 115 paths / 1,035
    instructions. Put it at DATA/R4R/R4R_{split}.json and --dataset r4r reads it instead of
    generating in memory.

    Example: navcot data make-r4r --split val_seen --out R4R_val_seen.json
    """
    from ..datadir import resolve_data_dir
    from ..datasets.r4r import write_r4r
    from ..files.guard import check_outputs

    dd = resolve_data_dir(data_dir)
    check_outputs(
        files=[out], inputs=[dd / "R2R" / f"R2R_{split}.json"], data_dir=dd, overwrite=overwrite, replaces=[out]
    )
    counts = write_r4r(dd, split, out)
    typer.echo(f"{out}: {counts['paths']} paths, {counts['instructions']} instructions (R4R {split})")


@data_app.command("import-captions")
def import_captions_cmd(
    fmt: SourceFormat,
    out: CaptionsOut,
    source: CaptionSource = None,
    data_dir: DataDir = None,
    scans: SourceScans = None,
    overwrite: OverwriteFile = False,
    json_out: Json = False,
) -> None:
    """Convert per-view captions to the canonical captions JSONL.

    Reads LangNav's captions/langnav/{scan}.json (global_cap per view),
    NavCoT's {scan}/{vp}/{scan}_{vp}.json ("{scan}_{vp}_{ix}" -> caption)
    or NavGPT's navgpt/observations_list/{scan}.json (8 sectors x
    down/middle/top, mapped to the 36 views).

    Writes --out atomically, one line per view:
    {scan, viewpoint, view, caption}. Prints counts (a table, or JSON with
    --json).

    Example: navcot data import-captions --format langnav --out caps.jsonl
    """
    from ..files.guard import check_outputs
    from ..text.captions import import_captions
    from .options import split_list

    dd = None
    if data_dir is not None or (source is None and fmt.value in ("langnav", "navgpt")):  # scans checked against it
        from ..datadir import resolve_data_dir

        dd = resolve_data_dir(data_dir)
    if source is None and fmt.value not in ("langnav", "navgpt"):
        from ..errors import NavcotError

        raise NavcotError(f"--format {fmt.value} needs --source (the {fmt.value} folder or file)")
    check_outputs(files=[out], inputs=[source] if source else [], data_dir=dd, overwrite=overwrite, replaces=[out])
    stats = import_captions(source or "", fmt.value, out, data_dir=dd, scans=list(split_list(scans)) or None)
    err = str(out) == "-"
    if json_out:
        typer.echo(json.dumps(stats), err=err)
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"captions -> {stats['out']}")
    for col in ("scans", "viewpoints", "views", "incomplete viewpoints"):
        table.add_column(col, justify="right")
    table.add_row(*(str(stats[k]) for k in ("scans", "viewpoints", "views", "incomplete_viewpoints")))
    Console(stderr=err).print(table)


@data_app.command("oracle")
def oracle(
    split: GroundTruthSplit,
    out: OutPredictions,
    dataset: Dataset = DatasetName.r2r,
    data_dir: DataDir = None,
    follow_reference: FollowReference = False,
    turns: Turns = False,
    version: ReverieVersion = None,
    r4r: R4RFile = None,
    overwrite: OverwriteFile = False,
) -> None:
    """Write oracle predictions for a split: the shortest path to the nearest goal, or the annotated path.

    Reads the split's episodes and connectivity/ of the data folder.

    Writes OUT as [{instr_id, trajectory: [[vp, heading, elevation], ...]}]. Scoring the
    shortest-path oracle gives SR 100, SPL 100 on R2R (nDTW about 63 on R4R, whose paths are not
    shortest by design); --follow-reference gives 100 on every metric: a check of the scorer and the
    data.

    Example: navcot data oracle --split val_unseen --out oracle.json && navcot score oracle.json --split val_unseen
    """
    from ..datadir import resolve_data_dir
    from ..files.guard import check_outputs
    from ..navigation.baselines import OracleConfig, write_oracle

    dd = resolve_data_dir(data_dir)
    check_outputs(files=[out], inputs=[r4r], data_dir=dd, overwrite=overwrite, replaces=[out])
    cfg = OracleConfig(
        dataset=dataset.value,
        split=split,
        turns=turns,
        follow_reference=follow_reference,
        version=version,
        r4r_file=r4r,
    )
    n = write_oracle(dd, out, cfg)
    typer.echo(f"{out}: {n} oracle trajectories ({dataset.value} {split})", err=str(out) == "-")


@data_app.command("random-walk")
def random_walk(
    split: Split,
    out: OutPredictions,
    dataset: Dataset = DatasetName.r2r,
    data_dir: DataDir = None,
    steps: WalkSteps = 5,
    seed: Seed = 0,
    version: ReverieVersion = None,
    overwrite: OverwriteFile = False,
) -> None:
    """Write the random-walk baseline's predictions (a yardstick for `navcot rollout`).

    Reads the split and connectivity/; writes OUT: each episode makes --steps moves to random
    neighbours (not straight back where it can), seeded by (seed, instr_id), then stops.

    Example: navcot data random-walk --split val_unseen --out random.json && navcot score random.json --split val_unseen
    """
    from ..datadir import resolve_data_dir
    from ..files.guard import check_outputs
    from ..navigation.baselines import write_random_walk

    dd = resolve_data_dir(data_dir)
    check_outputs(files=[out], data_dir=dd, overwrite=overwrite, replaces=[out])
    n = write_random_walk(dd, out, dataset.value, split, steps, seed, version)
    typer.echo(f"{n} episodes -> {out}", err=str(out) == "-")


@data_app.command("validate")
def validate_cmd(
    file: FileToCheck,
    fmt: RecordFormatOption,
    json_out: Json = False,
) -> None:
    """Check a file against a record format and report every bad line, not just the first.

    Reads FILE (JSON lines; r2r: a JSON list; predictions: either; run-card: one object).

    Writes one line per problem to stdout, `file:line: field 'x' problem`, then a count on
    stderr (or with --json one object {file, format, records, bad}); exits 1 if any line is bad.

    Example: navcot data validate my_captions.jsonl --format captions
    """
    from ..records import display, validate

    n, bad = validate(file, fmt)
    if json_out:
        typer.echo(json.dumps({"file": display(file), "format": fmt, "records": n, "bad": bad}))
    else:
        for line in bad:
            typer.echo(line)
        typer.echo(f"{display(file)}: {n} records, {len(bad)} bad ({fmt})", err=True)
    if bad:
        raise typer.Exit(1)
