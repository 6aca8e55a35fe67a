"""Every command documents itself, and the CLI starts without the heavy libraries."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import typer.main

from navcot_cli.cli import app, load_commands


def _leaf_commands(group, prefix=()):
    for name, cmd in sorted(group.commands.items()):
        if hasattr(cmd, "commands"):  # a group (typer vendors its own click)
            yield from _leaf_commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


def test_every_command_has_help_with_an_example():
    load_commands()  # typer builds the group from the commands registered so far
    root = typer.main.get_command(app)
    leaves = list(_leaf_commands(root))
    names = {" ".join(p) for p, _ in leaves}
    # the stages of the method are all there
    for expected in (
        "score",
        "build-sft",
        "extract-landmarks",
        "label-imagination",
        "label",
        "caption",
        "report",
        "data check",
        "data make-r4r",
        "data import-captions",
    ):
        assert expected in names, f"missing command: navcot {expected}"
    for path, cmd in leaves:
        text = cmd.help or ""
        assert len(text.strip()) > 40, f"navcot {' '.join(path)} has no real help"
        assert "Example" in text, f"navcot {' '.join(path)} --help gives no example"


def test_help_does_not_import_torch():
    code = (
        "import sys; from navcot_cli.cli import load_commands; load_commands(); "
        "bad = [m for m in ('torch', 'transformers', 'peft', 'open_clip') if m in sys.modules]; "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_unknown_command_is_a_usage_error_not_a_traceback():
    out = subprocess.run([sys.executable, "-m", "navcot_cli.cli", "no-such-command"], capture_output=True, text=True)
    assert out.returncode != 0
    assert "Traceback" not in out.stderr


def test_help_cuts_nothing_at_80_columns(navcot, monkeypatch):
    """Issue 20: at 80 columns rich's option panels cut option names ("--only-candidate-vi…"), the dry-run key
    list ("parameters_tota…") and the --base-url example ("http://127.0.0.1:800…"); below
    RICH_HELP_MIN_WIDTH a command's help is click's plain layout, which wraps every word whole."""
    from navcot_cli.cli import RICH_HELP_MIN_WIDTH

    root = typer.main.get_command(app)
    for width in (80, RICH_HELP_MIN_WIDTH):
        monkeypatch.setenv("COLUMNS", str(width))
        monkeypatch.delenv("TERMINAL_WIDTH", raising=False)
        for path, _ in _leaf_commands(root):
            r = navcot(*path, "--help")
            assert r.code == 0 and "…" not in r.out, f"navcot {' '.join(path)} --help at {width} columns:\n{r.out}"
    monkeypatch.setenv("COLUMNS", "80")
    assert "parameters_total," in navcot("finetune", "--help").out
    assert "http://127.0.0.1:8000/v1" in navcot("rollout", "--help").out
    assert "--only-candidate-views" in navcot("caption", "--help").out


def test_cli_reference_is_every_command_as_it_prints_now():
    """docs/cli.md is generated from --help (docs/make_cli_md.py): a changed option, a new or a renamed command
    fails here until `make docs` is run."""
    spec = importlib.util.spec_from_file_location("make_cli_md", Path(__file__).parents[2] / "docs" / "make_cli_md.py")
    page = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(page)
    load_commands()
    for path, _ in _leaf_commands(typer.main.get_command(app)):
        assert f"## `navcot {' '.join(path)}`" in page.PAGE.read_text(), f"docs/cli.md lacks navcot {' '.join(path)}"
    assert page.PAGE.read_text() == page.render(), "docs/cli.md is stale: run `make docs`"
