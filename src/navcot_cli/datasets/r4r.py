"""R4R: Room-for-Room paths built by joining R2R paths (google-research `r4r/`).

The rules (data/notes/R4R_RULES.md): for every ordered pair (first, second) of
entries of one R2R split in the same scan, including first == second, join them
when the shortest distance from first's end to second's start is <= 3 m. The
new path is first[:-1] + shortest_path(first end, second start) + second[1:],
its instructions all concatenations a + b. `load_r4r` reads `file` when given
(the CLI's `--r4r FILE`), else a generated `R4R/R4R_{split}.json` under the data
folder (where `navcot data make-r4r --out` should put it), else generates the
split in memory from `R2R/R2R_{split}.json`.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

from ..env.graph import NavGraphs
from ..errors import NavcotError
from ..files.atomic import atomic_open
from ..files.reads import load_json
from .episodes import Episode
from .r2r import expand_r2r_entries

DEFAULT_THRESHOLD = 3.0

# Counts from r4r/README.md (threshold 3 m, no heading filter).
DOCUMENTED_COUNTS = {"train": (25930, 233613), "val_seen": (115, 1035), "val_unseen": (5018, 45162)}


def _heading_ok(graph, first: dict, second: dict, threshold: float) -> bool:
    # Optional filter from r4r_generate_data.py: second's start heading close to
    # the direction of first's last step (atan2(y, x) as r4r writes it).
    a, b = graph.position(first["path"][-2]), graph.position(first["path"][-1])
    direction = math.atan2(b[1] - a[1], b[0] - a[0]) % (2 * math.pi)
    return abs(second["heading"] - direction) <= threshold


def generate_r4r(
    r2r_entries: list[dict],
    graphs: NavGraphs,
    distance_threshold: float = DEFAULT_THRESHOLD,
    heading_threshold: float | None = None,
) -> list[dict]:
    """R4R entries (R2R format plus r4r's extra fields) from one R2R split's entries."""
    by_scan: dict[str, list[dict]] = defaultdict(list)
    for e in r2r_entries:
        by_scan[e["scan"]].append(e)
    out: list[dict] = []
    for scan in sorted(by_scan):  # r4r iterates scans in sorted order
        entries = by_scan[scan]
        g = graphs[scan]
        d = g.distances
        for first in entries:
            end = g.ix(first["path"][-1])
            for second in entries:
                gap = float(d[end, g.ix(second["path"][0])])
                if gap > distance_threshold:
                    continue
                if heading_threshold is not None and not _heading_ok(g, first, second, heading_threshold):
                    continue
                path = first["path"][:-1] + g.shortest_path(first["path"][-1], second["path"][0]) + second["path"][1:]
                out.append(
                    {
                        "path_id": len(out),
                        "scan": scan,
                        "heading": first["heading"],
                        "path": path,
                        "distance": first["distance"] + gap + second["distance"],
                        "instructions": [a + b for a in first["instructions"] for b in second["instructions"]],
                        "first_path_id": first["path_id"],
                        "second_path_id": second["path_id"],
                        "shortest_path": g.shortest_path(first["path"][0], second["path"][-1]),
                        "shortest_path_distance": g.distance(first["path"][0], second["path"][-1]),
                    }
                )
    return out


def make_r4r_split(data_dir: Path, split: str, distance_threshold: float = DEFAULT_THRESHOLD) -> list[dict]:
    src = Path(data_dir) / "R2R" / f"R2R_{split}.json"
    entries = load_json(src)
    if not isinstance(entries, list):
        raise NavcotError(f"{src}: expected a JSON list of R2R entries")
    for i, e in enumerate(entries, 1):
        for f in ("scan", "path_id", "path", "heading", "instructions", "distance"):
            if f not in e:
                raise NavcotError(f"{src}:{i}: field '{f}' is missing (R4R needs it)")
        if len(e["path"]) < 2:
            raise NavcotError(f"{src}:{i}: R4R needs ground-truth paths (split {split!r} has none)")
    return generate_r4r(entries, NavGraphs.from_data_dir(data_dir), distance_threshold)


def write_r4r(data_dir: Path, split: str, out: Path) -> dict:
    """Generate one split and write it as r4r does (indent=2, sort_keys); return counts."""
    entries = make_r4r_split(data_dir, split)
    import json

    with atomic_open(out) as f:
        json.dump(entries, f, indent=2, sort_keys=True)
    return {"split": split, "paths": len(entries), "instructions": sum(len(e["instructions"]) for e in entries)}


def r4r_file(data_dir: Path, split: str) -> Path:
    return Path(data_dir) / "R4R" / f"R4R_{split}.json"


def load_r4r(data_dir: Path, split: str, file: Path | None = None) -> list[Episode]:
    if file is not None:
        path = Path(file)
        if not path.is_file():
            raise NavcotError(f"R4R file not found: {path}")
        entries = load_json(path)
    else:
        path = r4r_file(data_dir, split)
        entries = load_json(path) if path.exists() else make_r4r_split(data_dir, split)
    return expand_r2r_entries(entries, path, dataset="r4r")


__all__ = ["generate_r4r", "load_r4r", "make_r4r_split", "r4r_file", "write_r4r", "DOCUMENTED_COUNTS"]
