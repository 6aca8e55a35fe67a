"""`navcot build-sft` and `navcot data import-captions`: the text world's commands."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app, data_app
from .options import DataDir, Dataset, Json, Quiet, Seed, Split


@app.command("build-sft")
def build_sft_cmd(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output JSONL of {id, instr_id, step, task, prompt, completion}.")],
    split: Split = "train",
    dataset: Dataset = "r2r",
    data_dir: DataDir = None,
    tasks: Annotated[str, typer.Option("--tasks", help="Comma list of cot, fi, vif, ap, dap (e.g. 'fi,vif,ap').")] = "cot",
    labels: Annotated[
        Optional[Path], typer.Option("--labels", help="Imagination labels JSONL {instr_id, step, label} (label-imagination).")
    ] = None,
    captions: Annotated[
        str, typer.Option("--captions", help="Captions: a captions JSONL, 'langnav', 'navgpt' or 'navcot:DIR'.")
    ] = "langnav",
    template: Annotated[
        str, typer.Option("--template", help="Prompt for cot/fi/vif/ap: navcot, navcot-released, zero-shot-cot.")
    ] = "navcot",
    style: Annotated[str, typer.Option("--style", help="Direction wording: navcot, mapgpt ('turn around'), navcot-released.")] = "navcot",
    history: Annotated[str, typer.Option("--history", help="History field: last (released code) or full.")] = "last",
    released_start_bug: Annotated[
        bool, typer.Option("--released-start-bug", help="Measure step-0 directions from heading 0, as the released code.")
    ] = False,
    extra_episodes: Annotated[
        Optional[Path], typer.Option("--extra-episodes", help="More episodes in R2R format (augmentation data).")
    ] = None,
    n_paths: Annotated[Optional[int], typer.Option("--n-paths", help="Low-resource: keep N trajectories (all their instructions).")] = None,
    n_scans: Annotated[Optional[int], typer.Option("--n-scans", help="Low-resource: draw the trajectories from M scans.")] = None,
    seed: Seed = 0,
    tokenizer: Annotated[
        Optional[Path], typer.Option("--tokenizer", help="Local tokenizer folder: also report prompt lengths in tokens.")
    ] = None,
    hf_dataset: Annotated[Optional[Path], typer.Option("--hf-dataset", help="Also save a `datasets` dataset in DIR.")] = None,
    json_out: Json = False,
    quiet: Quiet = False,
) -> None:
    """Write instruction-following (SFT) data from a split's expert paths.

    Teacher forcing: at each step the agent stands on the next viewpoint
    of the expert path, facing the way it came; the target is the option
    leading to the following viewpoint, `A. stop` at the last one.

    Reads the split's episodes (and --extra-episodes), connectivity/, the
    captions and, for cot/fi/vif/ap, the imagination labels.

    Writes --out, one JSON line per step and task:
    {id, instr_id, step, task, prompt, completion}; with --hf-dataset also
    a `datasets` folder. Prints counts and prompt lengths (a table, or one
    JSON object with --json).

    Example: navcot build-sft --split train --tasks cot
    --labels labels.jsonl --out sft.jsonl
    """
    from ..datadir import resolve_data_dir
    from ..training.build_sft import BuildSFTConfig, build_sft

    cfg = BuildSFTConfig(
        dataset=dataset,
        split=split,
        tasks=tuple(t.strip() for t in tasks.split(",") if t.strip()),
        captions=captions,
        labels=labels,
        template=template,
        style=style,
        history=history,
        released_start_bug=released_start_bug,
        extra_episodes=extra_episodes,
        n_paths=n_paths,
        n_scans=n_scans,
        seed=seed,
        tokenizer=tokenizer,
        quiet=quiet or json_out,
    )
    stats = build_sft(resolve_data_dir(data_dir), out, cfg, hf_dataset=hf_dataset)
    if json_out:
        typer.echo(json.dumps(stats))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"build-sft {dataset} {split}: {stats['episodes']} episodes, {stats['steps']} steps -> {stats['out']}")
    for col in ("task", "samples", "prompt chars min/p50/p95/max"):
        table.add_column(col, justify="right")
    pc = stats["prompt_chars"]
    fmt = lambda c: f"{c.get('min')}/{c.get('p50')}/{c.get('p95')}/{c.get('max')}"  # noqa: E731
    for task, n in stats["per_task"].items():
        table.add_row(task, str(n), fmt(stats["prompt_chars_per_task"][task]))
    table.add_row("all", str(stats["samples"]), fmt(pc))
    Console().print(table)
    if "prompt_tokens" in stats:
        pt = stats["prompt_tokens"]
        Console().print(f"prompt tokens min/p50/p95/max: {pt['min']}/{pt['p50']}/{pt['p95']}/{pt['max']} (mean {pt['mean']})")
    Console(stderr=True).print(f"wall time {stats['wall_s']} s")


@data_app.command("import-captions")
def import_captions_cmd(
    fmt: Annotated[str, typer.Option("--format", help="Source format: langnav, navcot, navgpt, jsonl.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Canonical captions JSONL {scan, viewpoint, view, caption}.")],
    source: Annotated[
        Optional[Path],
        typer.Option("--source", help="The format's folder (file for jsonl). Default for langnav/navgpt: the data folder's copy."),
    ] = None,
    data_dir: DataDir = None,
    scans: Annotated[Optional[str], typer.Option("--scans", help="Comma list of scans (default: all in the source).")] = None,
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
    from ..text.captions import import_captions

    dd = None
    if source is None and fmt in ("langnav", "navgpt"):
        from ..datadir import resolve_data_dir

        dd = resolve_data_dir(data_dir)
    scan_list = [s.strip() for s in scans.split(",") if s.strip()] if scans else None
    stats = import_captions(source or "", fmt, out, data_dir=dd, scans=scan_list)
    if json_out:
        typer.echo(json.dumps(stats))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"captions -> {stats['out']}")
    for col in ("scans", "viewpoints", "views", "incomplete viewpoints"):
        table.add_column(col, justify="right")
    table.add_row(*(str(stats[k]) for k in ("scans", "viewpoints", "views", "incomplete_viewpoints")))
    Console().print(table)
