"""REVERIE v1/v2: `REVERIE/{v1,v2}/REVERIE_{split}.json` plus `REVERIE/BBox.tar.gz`.

An entry `{id, scan, path, heading, objId, instructions}` gives one episode per
instruction, instr_id = f"{id}_{j}" (HAMT/DUET). Success is reaching any
viewpoint from which the target object is visible: a viewpoint counts when its
BBox file `{scan}_{vp}.json` lists objId with a non-empty `visible_pos`
(DUET `reverie/data_utils.py::load_obj2vps`). The tar is read in place, never
extracted, and its object -> viewpoints index is cached per process.

Versions (`version=`, the CLI's `--version`): v1 is the original release (val_seen
1,423 / val_unseen 3,521 / test 6,292 instructions, the counts of the REVERIE
paper; no train split here), v2 the revised one (train 10,290, val_seen 1,384,
val_unseen 3,433, test 6,144); the default is v2.
"""

from __future__ import annotations

import tarfile
from functools import lru_cache
from pathlib import Path

from ..errors import NavcotError
from ..files.reads import load_json, parse_json
from ..records import REVERIEEntry
from .episodes import Episode

VERSIONS = ("v1", "v2")
DEFAULT_VERSION = "v2"


def reverie_file(data_dir: Path, split: str, version: str | None = None) -> Path:
    version = version or DEFAULT_VERSION
    if version not in VERSIONS:
        raise NavcotError(f"unknown REVERIE version {version!r} (choose from {', '.join(VERSIONS)})")
    if "/" in split:
        raise NavcotError(
            f"REVERIE split {split!r}: name the version with --version, "
            f"e.g. --split {split.rpartition('/')[2]} --version {split.partition('/')[0]}"
        )
    return Path(data_dir) / "REVERIE" / version / f"REVERIE_{split}.json"


@lru_cache(maxsize=4)
def object_viewpoints(bbox_tar: Path) -> dict[str, frozenset[str]]:
    """{f"{scan}_{objId}": viewpoints where the object is visible} from the BBox tar."""
    if not bbox_tar.exists():
        raise NavcotError(f"REVERIE object boxes not found: {bbox_tar}")
    index: dict[str, set[str]] = {}
    try:
        with tarfile.open(bbox_tar, "r:*") as tar:
            for member in tar:
                if not member.isfile() or not member.name.endswith(".json"):
                    continue
                scan = Path(member.name).stem.split("_")[0]
                f = tar.extractfile(member)
                data = parse_json(f.read().decode("utf-8", errors="replace"), f"{bbox_tar}:{member.name}")
                for vp, objects in data.items():
                    for obj_id, info in objects.items():
                        if info.get("visible_pos"):
                            index.setdefault(f"{scan}_{obj_id}", set()).add(vp)
    except (tarfile.TarError, EOFError, OSError) as e:
        raise NavcotError(f"{bbox_tar}: cannot read the tar archive ({e})") from None
    return {k: frozenset(v) for k, v in index.items()}


def load_reverie(data_dir: Path, split: str, version: str | None = None) -> list[Episode]:
    path = reverie_file(data_dir, split, version)
    if not path.exists():
        others = [
            v for v in VERSIONS if v != (version or DEFAULT_VERSION) and reverie_file(data_dir, split, v).exists()
        ]
        hint = f" (--version {others[0]} has it)" if others else ""
        raise NavcotError(f"REVERIE {version or DEFAULT_VERSION} split {split!r} not found: {path}{hint}")
    entries = load_json(path)
    if not isinstance(entries, list):
        raise NavcotError(f"{path}: expected a JSON list of REVERIE entries")
    obj2vps = None
    out = []
    for i, item in enumerate(entries, 1):
        e = REVERIEEntry.from_json(item, path, i)
        goals = None
        if e.objId is not None:  # test splits have no target
            if obj2vps is None:
                obj2vps = object_viewpoints(Path(data_dir) / "REVERIE" / "BBox.tar.gz")
            key = f"{e.scan}_{e.objId}"
            if key not in obj2vps:
                raise NavcotError(f"{path}:{i}: field 'objId': object {key} is visible from no viewpoint in BBox")
            goals = sorted(obj2vps[key])
        extras = {**e.extras, **({"objId": e.objId} if e.objId is not None else {})}
        for j, instr in enumerate(e.instructions):
            out.append(
                Episode(
                    instr_id=f"{e.id}_{j}",
                    scan=e.scan,
                    path=list(e.path),
                    heading=float(e.heading),
                    instruction=instr,
                    dataset="reverie",
                    path_id=e.extras.get("path_id", e.id),
                    extras={**extras, "version": version or DEFAULT_VERSION},
                    goals=goals,
                )
            )
    return out
