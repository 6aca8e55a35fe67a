"""R2R: `R2R/R2R_{split}.json`, one entry per path with three instructions."""

from __future__ import annotations

from pathlib import Path

from ..errors import NavcotError, where
from ..jsonl import load_json
from .episodes import Episode, check_unique, checked_heading, checked_path

R2R_FIELDS = ("scan", "path_id", "path", "heading", "instructions")


def expand_r2r_entries(entries: list, source: Path, dataset: str = "r2r") -> list[Episode]:
    """Turn R2R-format path entries into one Episode per instruction (instr_id = f"{path_id}_{j}")."""
    if not isinstance(entries, list):
        raise NavcotError(f"{source}: expected a JSON list of R2R entries")
    out = []
    for i, item in enumerate(entries, 1):
        if not isinstance(item, dict):
            raise NavcotError(f"{where(source, i)}: entry {i} is not a JSON object")
        for f in R2R_FIELDS:
            if f not in item:
                raise NavcotError(f"{where(source, i, f)} is missing (entry {i})")
        if not isinstance(item["scan"], str) or not item["scan"]:
            raise NavcotError(f"{where(source, i, 'scan')} must be a scan id")
        path, heading = checked_path(item["path"], source, i), checked_heading(item["heading"], source, i)
        if not isinstance(item["instructions"], list) or not all(isinstance(t, str) for t in item["instructions"]):
            raise NavcotError(f"{where(source, i, 'instructions')} must be a list of texts")
        extras = {k: v for k, v in item.items() if k not in R2R_FIELDS}
        for j, instr in enumerate(item["instructions"]):
            out.append(
                Episode(
                    instr_id=f"{item['path_id']}_{j}",
                    scan=item["scan"],
                    path=path,
                    heading=heading,
                    instruction=instr,
                    dataset=dataset,
                    path_id=item["path_id"],
                    extras=extras,
                )
            )
    check_unique(out, source)
    return out


def load_r2r(data_dir: Path, split: str) -> list[Episode]:
    path = Path(data_dir) / "R2R" / f"R2R_{split}.json"
    if not path.exists():
        raise NavcotError(f"R2R split {split!r} not found: {path}")
    return expand_r2r_entries(load_json(path), path)
