"""RxR guide annotations, English only: `RxR/rxr_{split}_guide.jsonl.gz`.

Each line is one instruction `{instruction_id, path_id, scan, path, heading,
instruction, language, ...}`; NavCoT and its peers evaluate the English
subset (language en-IN or en-US). instr_id is the instruction_id as a string.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import NavcotError, where
from ..records import RxREntry, read_records
from .episodes import Episode

ENGLISH = ("en-IN", "en-US")


def load_rxr(data_dir: Path, split: str, languages: tuple[str, ...] = ENGLISH) -> list[Episode]:
    path = Path(data_dir) / "RxR" / f"rxr_{split}_guide.jsonl.gz"
    if not path.exists():
        raise NavcotError(f"RxR split {split!r} not found: {path} (download the guide files from Google Cloud)")
    out = []
    seen: set[str] = set()
    for lineno, rec in read_records(path, RxREntry):
        if rec.language not in languages:
            continue
        instr_id = str(rec.instruction_id)
        if instr_id in seen:
            raise NavcotError(f"{where(path, lineno, 'instruction_id')}: duplicate {instr_id}")
        seen.add(instr_id)
        out.append(
            Episode(
                instr_id=instr_id,
                scan=rec.scan,
                path=list(rec.path),
                heading=float(rec.heading),
                instruction=rec.instruction,
                dataset="rxr",
                path_id=rec.path_id,
                extras={**rec.extras, "language": rec.language},
            )
        )
    return out
