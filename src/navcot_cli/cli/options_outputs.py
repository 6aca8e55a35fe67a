"""Options of what a command writes and shows: --out/-o (every command that writes takes it), --json,
--quiet, --overwrite, and each command's own output files and folders."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

Json = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout instead of a table.")]


def _quiet_libraries(quiet: bool) -> bool:
    """--quiet hides the libraries' bars too (transformers' "Loading weights", the hub's downloads):
    through the hub's switch for what is imported later, and theirs for what already is."""
    if quiet:
        import os
        import sys

        os.environ["HF_HUB_DISABLE_PROGRESS_BARS"] = "1"
        if "huggingface_hub" in sys.modules:
            from huggingface_hub.utils import disable_progress_bars

            disable_progress_bars()
        if "transformers" in sys.modules:
            from transformers.utils import logging as hf_logging

            hf_logging.disable_progress_bar()
    return quiet


Quiet = Annotated[
    bool,
    typer.Option("--quiet", "-q", callback=_quiet_libraries, help="No progress bars (the libraries' own included)."),
]

Overwrite = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="Start the output again. Without it a rerun resumes, and refuses an output made with "
        "other settings (it names the first that differs; the settings are in OUT.run.json).",
    ),
]

OverwriteFolder = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="Replace the output folder when an earlier navcot command made it (it is rebuilt beside "
        "and swapped in; a folder holding files navcot did not write is never replaced).",
    ),
]

OverwriteFile = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="Replace a file at the output that this command did not write before (a file of your own, "
        "or another stage's output, as the settings card OUT.run.json beside it says); its own is replaced "
        "without it.",
    ),
]

OverwriteFileOrFolder = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="Replace an output file another stage wrote or navcot did not write (its own is replaced "
        "without it), and the output folder when an earlier run of this command made it (rebuilt beside "
        "and swapped in; a folder holding files navcot did not write is never replaced).",
    ),
]

# Outputs: every command that writes takes --out/-o.
OutFolder = Annotated[Path, typer.Option("--out", "-o", help="Output folder.")]
OutJsonl = Annotated[
    Path,
    typer.Option(
        "--out", "-o", help="Output JSONL (appended to and resumed if it exists; '-': standard output, never resumed)."
    ),
]
OutPredictions = Annotated[
    Path, typer.Option("--out", "-o", help="Predictions file to write (R2R submission JSON; '-': standard output).")
]

# Each command's own outputs.
RolloutOut = Annotated[
    Path | None,
    typer.Option("--out", "-o", help="Predictions file to write (R2R submission JSON); not needed with --dry-run."),
]
Reasoning = Annotated[
    Path | None,
    typer.Option("--reasoning", help="Also write one JSON line per step (options, raw output, parsed CoT, action)."),
]
MergedReasoning = Annotated[
    Path | None, typer.Option("--reasoning", help="Also write the merged per-step reasoning JSONL.")
]
SftOut = Annotated[
    Path,
    typer.Option(
        "--out",
        "-o",
        help="Output JSONL of {id, instr_id, step, task, prompt, completion, letters, action} (and OUT.run.json, "
        "its run card; '-': standard output, no card).",
    ),
]
HfDatasetOut = Annotated[
    Path | None,
    typer.Option(
        "--hf-dataset",
        help="Also save a `datasets` dataset in DIR (a new or empty folder, or one an earlier build-sft wrote, "
        "with --overwrite).",
    ),
]
RunOut = Annotated[Path | None, typer.Option("--out", "-o", help="Output run folder (not needed with --dry-run).")]
ReplaceRun = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="Replace an earlier run in --out: train beside it and swap the new run in at the end (a folder "
        "holding files navcot did not write is never replaced).",
    ),
]
ModelOut = Annotated[Path, typer.Option("--out", "-o", help="Output model folder (HF format).")]
ReportOut = Annotated[Path, typer.Option("--out", "-o", help="Folder for report.html, summary.json and plots/.")]
Title = Annotated[str, typer.Option("--title", help="Page title.")]
Dpi = Annotated[
    int,
    typer.Option(
        "--dpi",
        min=30,
        max=600,
        help="Resolution of the plots, 30-600 (90 keeps a full split's page small; 200+ for papers).",
    ),
]
PerEpisode = Annotated[
    Path | None,
    typer.Option(
        "--per-episode",
        help="Also write one JSON line per episode to this file ('-': standard output, then the summary goes to "
        "stderr).",
    ),
]
