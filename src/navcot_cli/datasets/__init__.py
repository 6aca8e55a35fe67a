"""Loaders for R2R, R4R, RxR (English) and REVERIE into one Episode record."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from ..errors import NavcotError
from .episodes import Episode
from .r2r import load_r2r

# name -> loader(data_dir, split); other datasets add themselves below.
LOADERS: dict[str, Callable[[Path, str], list[Episode]]] = {"r2r": load_r2r}

try:  # datasets built in their own modules
    from .r4r import load_r4r

    LOADERS["r4r"] = load_r4r
except ImportError:
    pass
try:
    from .rxr import load_rxr

    LOADERS["rxr"] = load_rxr
except ImportError:
    pass
try:
    from .reverie import load_reverie

    LOADERS["reverie"] = load_reverie
except ImportError:
    pass


def load_episodes(data_dir: str | Path, dataset: str, split: str) -> list[Episode]:
    loader = LOADERS.get(dataset.lower())
    if loader is None:
        raise NavcotError(f"unknown dataset {dataset!r} (choose from {', '.join(sorted(LOADERS))})")
    return loader(Path(data_dir), split)


__all__ = ["Episode", "load_episodes", "LOADERS"]
