"""Shared fixtures. Real-data tests read ../shared/data (or $NAVCOT_DATA) and skip when absent."""

from __future__ import annotations

import sys
from typing import NamedTuple
from pathlib import Path

import pytest

from navcot_cli.datadir import find_data_dir

REPO = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).parent / "fixtures"


REAL_DATA = find_data_dir(REPO)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if REAL_DATA is None:
        pytest.skip("real R2R data not found: set NAVCOT_DATA or place it at ../shared/data")
    return REAL_DATA


@pytest.fixture(scope="session")
def graphs(data_dir):
    from navcot_cli.env import NavGraphs

    return NavGraphs.from_data_dir(data_dir)


class CliResult(NamedTuple):
    code: int
    out: str
    err: str


@pytest.fixture()
def navcot(capsys, monkeypatch):
    """`navcot ARGS` in-process through the real `main()` (its error handling included)."""
    monkeypatch.setenv("COLUMNS", "200")
    monkeypatch.delenv("NAVCOT_DEBUG", raising=False)

    def run(*args) -> CliResult:
        from navcot_cli.cli import main

        capsys.readouterr()
        monkeypatch.setattr(sys, "argv", ["navcot", *map(str, args)])
        code = 0
        try:
            main()
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        out = capsys.readouterr()
        return CliResult(code, out.out, out.err)

    return run
