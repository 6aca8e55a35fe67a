"""Option types shared by every command (typer `Annotated` aliases)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal, Optional

import typer

DataDir = Annotated[
    Optional[Path],
    typer.Option("--data-dir", help="Data folder (connectivity/, R2R/, ...). Default: $NAVCOT_DATA, else ./data."),
]
Split = Annotated[str, typer.Option("--split", help="Dataset split, e.g. train, val_seen, val_unseen, test.")]
Dataset = Annotated[str, typer.Option("--dataset", help="r2r, r4r, rxr or reverie.")]
Json = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout instead of a table.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars.")]
Seed = Annotated[int, typer.Option("--seed", help="Random seed.")]
ReverieVersion = Annotated[
    Optional[Literal["v1", "v2"]],
    typer.Option("--version", help="REVERIE only: v1 (the original release, the REVERIE paper's counts) or v2 "
                 "(revised, has train). Default v2.", show_default=False),
]
R4RFile = Annotated[
    Optional[Path],
    typer.Option("--r4r", help="R4R only: read this R4R file (as `navcot data make-r4r` writes it) instead of "
                 "R4R/R4R_{split}.json under the data folder (generated in memory when that is absent too)."),
]
Overwrite = Annotated[bool, typer.Option(
    "--overwrite", help="Start the output again. Without it a rerun resumes, and refuses an output made with "
                        "other settings (it names the first that differs; the settings are in OUT.run.json).")]
