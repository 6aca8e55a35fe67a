"""Write docs/cli.md: every navcot command's `--help`, as the command line prints it at 100 columns.

    python docs/make_cli_md.py          # (make docs) rewrite docs/cli.md
    python docs/make_cli_md.py --check  # exit 1 when docs/cli.md is not what the commands print now

tests/cli/test_cli_help.py runs the check, so a changed option or a new command fails until the page is
regenerated (sqlite-utils' pattern).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

PAGE = Path(__file__).with_name("cli.md")
WIDTH = "100"


def command_paths() -> list[tuple[str, ...]]:
    """Every command and group under `navcot`, in the order `navcot --help` lists them."""
    import typer.main

    from navcot_cli.cli import app, load_commands

    load_commands()
    root = typer.main.get_command(app)

    def walk(group, prefix):
        ctx = None
        for name in group.list_commands(ctx):
            cmd = group.get_command(ctx, name)
            yield prefix + (name,)
            if hasattr(cmd, "commands"):
                yield from walk(cmd, prefix + (name,))

    return [(), *walk(root, ())]


def help_text(path: tuple[str, ...]) -> str:
    env = {**os.environ, "COLUMNS": WIDTH, "NO_COLOR": "1", "TERM": "dumb"}
    env.pop("TERMINAL_WIDTH", None)
    out = subprocess.run(
        [sys.executable, "-m", "navcot_cli", *path, "--help"], env=env, capture_output=True, text=True, check=True
    )
    return "\n".join(line.rstrip() for line in out.stdout.splitlines()).strip("\n")


def render() -> str:
    parts = [
        "# navcot command reference\n",
        "Generated from each command's `--help` by `python docs/make_cli_md.py` (`make docs`); do not edit by hand.\n",
    ]
    paths = command_paths()
    parts += [f"- [`navcot {' '.join(p)}`](#{'-'.join(('navcot',) + p)})" for p in paths if p]
    parts.append("")
    for p in paths:
        name = " ".join(("navcot",) + p)
        parts += [f'<a id="{"-".join(("navcot",) + p)}"></a>', f"## `{name}`\n", "```", help_text(p), "```\n"]
    return "\n".join(parts)


def main() -> int:
    text = render()
    if "--check" in sys.argv[1:]:
        if not PAGE.exists() or PAGE.read_text() != text:
            print(f"{PAGE}: stale; run python docs/make_cli_md.py (make docs)", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text)
    print(f"wrote {PAGE} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
