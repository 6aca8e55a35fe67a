"""R2R: `R2R/R2R_{split}.json`, one entry per path with three instructions."""

from __future__ import annotations

from pathlib import Path

from ..errors import NavcotError
from ..records import R2REntry, read_json_document
from .episodes import Episode, check_unique


def expand_r2r_entries(entries: list, source: Path, dataset: str = "r2r") -> list[Episode]:
    """Turn R2R-format path entries (`records.R2REntry`, checked here; line = entry number) into
    one Episode per instruction (instr_id = f"{path_id}_{j}")."""
    if not isinstance(entries, list):
        raise NavcotError(f"{source}: expected a JSON list of R2R entries")
    out = []
    for i, item in enumerate(entries, 1):
        e = R2REntry.from_json(item, source, i)
        for j, instr in enumerate(e.instructions):
            out.append(
                Episode(
                    instr_id=f"{e.path_id}_{j}",
                    scan=e.scan,
                    path=list(e.path),
                    heading=float(e.heading),
                    instruction=instr,
                    dataset=dataset,
                    path_id=e.path_id,
                    extras=e.extras,
                )
            )
    check_unique(out, source)
    return out


def load_r2r(data_dir: Path, split: str) -> list[Episode]:
    path = Path(data_dir) / "R2R" / f"R2R_{split}.json"
    if not path.exists():
        raise NavcotError(f"R2R split {split!r} not found: {path}")
    return expand_r2r_entries(read_json_document(path), path)
