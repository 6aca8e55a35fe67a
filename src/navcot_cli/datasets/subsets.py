"""Published evaluation subsets, by name: which episodes of which splits a paper scored.

LLM navigators are often evaluated on a fixed slice of a split because every
episode costs API calls. A subset is a JSON file under the data folder (the id
lists are not ours to ship):

    {"description": ..., "paths": [{"path_id", "scan", "r2r_split", "instr_ids": [...]}, ...]}

(the layout of `notes/mapgpt_72_scenes_path_ids.json`), or a plain JSON list of
instr_ids of one split. `--subset NAME` looks the name up in SUBSETS; anything
else is read as a file path.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import NavcotError, where
from ..files.reads import load_json


@dataclass(frozen=True)
class Subset:
    name: str
    dataset: str
    files: tuple[str, ...]  # where it may sit under the data folder, first found wins
    about: str


SUBSETS = {
    "mapgpt72": Subset(
        "mapgpt72",
        "r2r",
        ("subsets/mapgpt_72_scenes_path_ids.json", "notes/mapgpt_72_scenes_path_ids.json"),
        "NavGPT/MapGPT's 72-scene R2R set: one path per scan (61 train scans, 11 val_unseen), 216 instructions",
    ),
}


@dataclass(frozen=True)
class SubsetSpec:
    name: str
    dataset: str
    source: Path
    instr_ids: dict[str, list[str]]  # split -> instr_ids, in file order

    @property
    def size(self) -> int:
        return sum(len(v) for v in self.instr_ids.values())

    def episodes_in(self, split: str, episodes) -> dict:
        """instr_id -> episode of the subset's ids in `split` (file order), each checked to be in `episodes`."""
        by_id = {e.instr_id: e for e in episodes}
        for x in self.instr_ids.get(split, []):
            if x not in by_id:
                raise NavcotError(
                    f"{self.source}: instr_id {x!r} of subset {self.name} is not in {self.dataset} {split}"
                )
        return {x: by_id[x] for x in self.instr_ids.get(split, [])}


def _subset_file(data_dir: Path, name: str) -> tuple[str, str | None, Path]:
    known = SUBSETS.get(name)
    if known is None:
        path = Path(name)
        if path.suffix != ".json" and not path.exists():
            raise NavcotError(f"unknown subset {name!r} (choose from {', '.join(SUBSETS)}, or give a .json file)")
        if not path.is_file():
            raise NavcotError(f"subset file not found: {path}")
        return path.stem, None, path
    for rel in known.files:
        if (Path(data_dir) / rel).is_file():
            return known.name, known.dataset, Path(data_dir) / rel
    raise NavcotError(f"subset {name} ({known.about}) not found: put its id file at {Path(data_dir) / known.files[0]}")


def load_subset(data_dir: Path, name: str, dataset: str, split: str | None = None) -> SubsetSpec:
    """The subset's instr_ids per split. A plain id list needs `split`; the paths layout names its splits."""
    label, subset_dataset, path = _subset_file(data_dir, name)
    if subset_dataset is not None and subset_dataset != dataset:
        raise NavcotError(f"subset {name} is a {subset_dataset} subset, not {dataset} (use --dataset {subset_dataset})")
    raw = load_json(path)
    by_split: dict[str, list[str]] = {}
    if isinstance(raw, list):
        if split is None:
            raise NavcotError(f"{path}: a plain list of instr_ids needs --split to say which split it is from")
        for i, x in enumerate(raw, 1):
            if not isinstance(x, (str, int)) or isinstance(x, bool):
                raise NavcotError(f"{where(path, i)}: expected an instr_id string, got {type(x).__name__}")
        by_split[split] = [str(x) for x in raw]
    elif isinstance(raw, dict) and isinstance(raw.get("paths"), list):
        for i, p in enumerate(raw["paths"], 1):
            if not isinstance(p, dict):
                raise NavcotError(f"{where(path, i)}: each of 'paths' must be an object")
            for f in ("r2r_split", "instr_ids"):
                if f not in p:
                    raise NavcotError(f"{where(path, i, f)} is missing (paths entry {i})")
            if not isinstance(p["instr_ids"], list) or not isinstance(p["r2r_split"], str):
                raise NavcotError(f"{where(path, i, 'instr_ids')}: expected a list of instr_ids and a split name")
            if split is not None and p["r2r_split"] != split:
                continue  # --split narrows a multi-split subset to one split
            by_split.setdefault(str(p["r2r_split"]), []).extend(str(x) for x in p["instr_ids"])
        if not by_split:
            raise NavcotError(f"{path}: subset {label} has no episodes in split {split!r}")
    else:
        raise NavcotError(f"{path}: expected a JSON list of instr_ids or an object with 'paths'")
    seen: set[str] = set()
    for ids in by_split.values():
        for x in ids:
            if x in seen:
                raise NavcotError(f"{path}: instr_id {x!r} is listed twice")
            seen.add(x)
    return SubsetSpec(label, dataset, path, by_split)
