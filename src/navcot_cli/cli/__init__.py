"""The `navcot` command line: a thin skin over the stage modules.

Each command module under `navcot_cli.cli` only parses options and calls one
plain function from a stage module; heavy imports happen inside those calls so
`navcot --help` stays fast. A `NavcotError` becomes `Error: ...` on stderr and
exit code 1; set NAVCOT_DEBUG=1 to see the traceback instead.
"""

from __future__ import annotations

import os
import sys

import typer

from ..errors import NavcotError

app = typer.Typer(
    name="navcot",
    help=(
        "Build, train and evaluate NavCoT-style LLM navigation agents on the Matterport3D "
        "navigation graphs, without the simulator. Stages pass JSONL files between them:\n\n"
        "caption -> extract-landmarks -> label-imagination -> build-sft -> finetune -> rollout -> score"
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)

data_app = typer.Typer(help="Data helpers: check a data folder, generate R4R, import captions.", no_args_is_help=True)
app.add_typer(data_app, name="data")

# Command modules register themselves on import; each owns one stage's options.
for _name in ("score", "data", "text", "labelling", "finetune", "rollout", "report"):
    try:
        __import__(f"{__name__}.{_name}")
    except ModuleNotFoundError as e:  # a stage not built yet
        if e.name != f"{__name__}.{_name}":
            raise


def main() -> None:
    # Standalone mode lets click handle usage errors, --help and typer.Exit; our own
    # user errors come through as NavcotError and become one line on stderr.
    try:
        app()
    except NavcotError as e:
        if os.environ.get("NAVCOT_DEBUG"):
            raise
        print(f"Error: {e}", file=sys.stderr)
        sys.exit(1)
