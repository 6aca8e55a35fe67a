"""Where the R2R-family data lives: --data-dir, else $NAVCOT_DATA, else ./data.

The layout is the official downloads' layout (connectivity/, R2R/, REVERIE/, captions/...).
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import NavcotError


def resolve_data_dir(data_dir: str | os.PathLike | None = None) -> Path:
    if data_dir is not None:
        return Path(data_dir)
    env = os.environ.get("NAVCOT_DATA")
    return Path(env) if env else Path("data")


def require(path: Path, what: str) -> Path:
    """Return `path` if it exists, else a clear error saying what was expected there."""
    if not path.exists():
        raise NavcotError(f"{what} not found: {path} (set --data-dir or $NAVCOT_DATA)")
    return path


def find_data_dir(repo: Path, extra: tuple[Path, ...] = (), need: tuple[str, ...] = ("connectivity",)) -> Path | None:
    """A data folder for tests, benchmarks and the demo, or None.

    $NAVCOT_DATA when set (and only it), else `shared/data` beside the checkout (CI lays it out so)
    or one level up, else any of `extra`; the first that has every subfolder in `need`.
    """
    env = os.environ.get("NAVCOT_DATA")
    if env:  # named: that folder or nothing (NAVCOT_DATA=/nonexistent runs tests as a clone without data would)
        return Path(env) if all((Path(env) / n).is_dir() for n in need) else None
    cands = [repo.parent / "shared" / "data", repo.parent.parent / "shared" / "data"]
    return next((c for c in [*cands, *extra] if all((c / n).is_dir() for n in need)), None)
