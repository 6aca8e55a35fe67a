"""The `navcot` command line: a thin skin over the stage modules.

Each command module under `navcot_cli.cli` only parses options and calls one
plain function from a stage module; heavy imports happen inside those calls so
`navcot --help` stays fast, and a command's module is imported only when that
command is looked up (`COMMAND_MODULES`), so `navcot score` starts without the
other commands and their options. A `NavcotError` becomes `Error: ...` on stderr and
exit code 1, and so do usage errors (exit 2) and the operating system's refusals
(a directory where a file is expected, an unwritable --out, bytes that are not text);
set NAVCOT_DEBUG=1 to see the traceback instead.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Iterable

import typer
import typer.main
from typer.core import TyperGroup

from ..errors import NavcotError
from ..files import locks
from .config_file import add_config_option, given_options


def _click_context():
    """The running command's click context (None outside one)."""
    try:  # typer >= 0.2x vendors its own click
        from typer._click.globals import get_current_context
    except ImportError:  # pragma: no cover
        from click import get_current_context
    return get_current_context(silent=True)


def _given_options() -> dict | None:
    ctx = _click_context()
    return given_options(ctx) if ctx is not None else None


# files/ names the running stage, releases its locks at its end, and writes what it was given into run cards
locks.set_context_lookup(_click_context, _given_options)

# The module under navcot_cli.cli that registers each command, in the order a run goes through them
# (`navcot --help` lists them so). A module is imported when its command is looked up: `navcot score`
# imports cli/score.py and its options only; `navcot --help` and an unknown name import them all.
COMMAND_MODULES = {
    "data": "data",
    "schema": "schema",
    "caption": "caption",
    "extract-landmarks": "extract_landmarks",
    "label-imagination": "label_imagination",
    "label": "label_imagination",
    "build-sft": "build_sft",
    "init-model": "init_model",
    "finetune": "finetune",
    "export": "export",
    "rollout": "rollout",
    "merge-rollouts": "rollout",
    "score": "score",
    "report": "report",
}
PIPELINE = tuple(COMMAND_MODULES)


def load_commands(names: Iterable[str] = PIPELINE) -> bool:
    """Import the modules that register these commands on `app`; True if one was not imported before."""
    modules = dict.fromkeys(f"{__name__}.{COMMAND_MODULES[name]}" for name in names)
    new = [m for m in modules if m not in sys.modules]
    for module in new:
        importlib.import_module(module)
    return bool(new)


class WrappedHelp(TyperGroup):
    """A group whose help lists its commands in rich's panel at any width."""

    def format_help(self, ctx, formatter) -> None:
        """Rich's panel wraps the commands' help (click's plain list, below 140 columns, cuts it)."""
        from typer import rich_utils

        rich_utils.rich_format_help(obj=self, ctx=ctx, markup_mode="rich")


class PipelineOrder(WrappedHelp):
    """The `navcot` group: commands listed in pipeline order, each one's module imported on first lookup."""

    def get_command(self, ctx, cmd_name: str):
        if load_commands([cmd_name] if cmd_name in COMMAND_MODULES else PIPELINE):  # unknown: all, for "Did you mean"
            self._add_registered()
        command = super().get_command(ctx, cmd_name)
        if command is not None:
            add_config_option(command)
        return command

    def list_commands(self, ctx) -> list[str]:
        if load_commands():
            self._add_registered()
        names = list(self.commands)
        rank = {n: i for i, n in enumerate(PIPELINE)}
        return sorted(names, key=lambda n: (rank.get(n, len(PIPELINE)), names.index(n)))

    def _add_registered(self) -> None:
        # typer builds a group once, from the commands registered then: build the ones imported since
        self.commands.update(typer.main.get_command(app).commands)


app = typer.Typer(
    cls=PipelineOrder,
    name="navcot",
    help=(
        "Build, train and evaluate NavCoT-style LLM navigation agents on the Matterport3D "
        "navigation graphs, without the simulator. Stages pass JSONL files between them:\n\n"
        "caption -> extract-landmarks -> label-imagination -> build-sft -> finetune -> rollout -> score -> report"
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)

# Registered here, not in cli/data.py, so `navcot` is a group before any command module is imported.
data_app = typer.Typer(
    cls=WrappedHelp,
    help="Data helpers: check a data folder, make a synthetic one, generate R4R, import captions, baselines.",
    no_args_is_help=True,
)
app.add_typer(data_app, name="data")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _os_error(e: OSError) -> str:
    """`path: reason` for what the operating system refused (no traceback: it is the user's file)."""
    import errno as errnos

    reason = e.strerror or _one_line(e) or type(e).__name__
    if isinstance(e, IsADirectoryError):
        reason = "is a directory, expected a file"
    elif isinstance(e, NotADirectoryError):
        reason = "a part of this path is a file, not a folder"
    elif e.errno in (errnos.EACCES, errnos.EPERM):
        reason = "permission denied"
    elif e.errno in (errnos.ENOSPC, errnos.EFBIG, errnos.EDQUOT):
        reason = f"{reason} (the disk is full or a size limit was reached: free some space and run it again)"
    where = e.filename if e.filename is not None else ""
    if e.filename2 is not None:
        where = f"{where} -> {e.filename2}"
    return f"{where}: {reason}" if where else reason


# Narrower than this, rich's option panels cut long option names, the dry-run key list and URLs with "…"
# (tests/cli/test_cli_help.py checks every command at this width and at 80).
RICH_HELP_MIN_WIDTH = 140


def _choose_help_layout() -> None:
    """Help in rich's panels on a wide terminal, else in click's plain layout, which wraps every word."""
    from rich.console import Console

    forced = os.environ.get("TERMINAL_WIDTH", "")  # what typer's own console honours
    width = Console(width=int(forced) if forced.isdigit() else None).width
    app.rich_markup_mode = "rich" if width >= RICH_HELP_MIN_WIDTH else None


def main(argv: list[str] | None = None) -> None:
    """Run the CLI; every error the user can cause ends as one `Error: ...` line on stderr."""
    _choose_help_layout()
    try:  # typer >= 0.2x vendors its own click
        from typer._click import exceptions as cx
    except ImportError:  # pragma: no cover
        from click import exceptions as cx

    debug = bool(os.environ.get("NAVCOT_DEBUG"))
    try:
        code = app(args=argv, prog_name="navcot", standalone_mode=False)
    except cx.NoArgsIsHelpError as e:
        print(e.ctx.get_help())
        sys.exit(0)
    except cx.ClickException as e:  # usage errors: unknown option, bad choice, out of range
        if debug:
            raise
        ctx = getattr(e, "ctx", None)
        hint = f" (see {ctx.command_path} --help)" if isinstance(e, cx.UsageError) and ctx is not None else ""
        msg = _one_line(e.format_message()).replace("Value error, ", "")
        print(f"Error: {msg}{hint}", file=sys.stderr)
        sys.exit(e.exit_code)
    except typer.Abort:
        print("Error: aborted", file=sys.stderr)
        sys.exit(130)
    except NavcotError as e:
        if debug:
            raise
        print(f"Error: {_one_line(e)}", file=sys.stderr)
        sys.exit(1)
    except BrokenPipeError:  # `navcot ... | head`
        sys.stderr.close()
        sys.exit(1)
    except (OSError, EOFError) as e:
        if debug:
            raise
        msg = _os_error(e) if isinstance(e, OSError) else f"unexpected end of file ({e})"
        print(f"Error: {_one_line(msg)} (NAVCOT_DEBUG=1 shows where)", file=sys.stderr)
        sys.exit(1)
    except UnicodeDecodeError as e:
        if debug:
            raise
        print(f"Error: a file is not UTF-8 text ({_one_line(e)}) (NAVCOT_DEBUG=1 shows which)", file=sys.stderr)
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)
