"""RxR guide annotations, English only: `RxR/rxr_{split}_guide.jsonl.gz`.

Each line is one instruction `{instruction_id, path_id, scan, path, heading,
instruction, language, ...}`; NavCoT and its peers evaluate the English
subset (language en-IN or en-US). instr_id is the instruction_id as a string.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import NavcotError, where
from ..jsonl import read_jsonl
from .episodes import Episode, checked_heading

ENGLISH = ("en-IN", "en-US")
RXR_FIELDS = ("instruction_id", "scan", "path", "heading", "instruction", "language")


def load_rxr(data_dir: Path, split: str, languages: tuple[str, ...] = ENGLISH) -> list[Episode]:
    path = Path(data_dir) / "RxR" / f"rxr_{split}_guide.jsonl.gz"
    if not path.exists():
        raise NavcotError(f"RxR split {split!r} not found: {path} (download the guide files from Google Cloud)")
    out = []
    seen: set[str] = set()
    for lineno, rec in read_jsonl(path, required=RXR_FIELDS):
        if rec["language"] not in languages:
            continue
        if not isinstance(rec["path"], list) or not rec["path"]:
            raise NavcotError(f"{where(path, lineno, 'path')} must be a non-empty list of viewpoints")
        instr_id = str(rec["instruction_id"])
        if instr_id in seen:
            raise NavcotError(f"{where(path, lineno, 'instruction_id')}: duplicate {instr_id}")
        seen.add(instr_id)
        extras = {k: v for k, v in rec.items() if k not in RXR_FIELDS and k not in ("path_id",)}
        extras["language"] = rec["language"]
        out.append(
            Episode(
                instr_id=instr_id,
                scan=rec["scan"],
                path=list(rec["path"]),
                heading=checked_heading(rec["heading"], path, lineno),
                instruction=rec["instruction"],
                dataset="rxr",
                path_id=rec.get("path_id"),
                extras=extras,
            )
        )
    return out
