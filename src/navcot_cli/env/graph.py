"""Matterport3D navigation graphs from `connectivity/{scan}_connectivity.json`.

Nodes are the included viewpoints; an edge joins two included viewpoints when
either lists the other as `unobstructed` (the simulator's and networkx's
undirected reading); its weight is the 3-D distance between the camera
positions (pose[3], pose[7], pose[11]). All-pairs shortest distances and
predecessors come from one scipy Dijkstra call per scan, on first use, and
stay cached: the largest scan has 348 viewpoints, so the cache for all 90
scans is about 20 MB (dense float64 distances + int32 predecessors over 1.7 M
cells) and takes about 0.4 s to build (plus 0.2 s to read the JSON).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import NavcotError


@dataclass
class ScanGraph:
    scan: str
    ids: list[str]  # included viewpoint ids, in file order
    positions: np.ndarray  # (N, 3) camera positions, metres, z up
    neighbors: list[list[int]]  # adjacency lists (indices into ids)
    heights: np.ndarray  # (N,) camera height above the floor
    index: dict[str, int] = field(init=False)

    def __post_init__(self):
        self.index = {vp: i for i, vp in enumerate(self.ids)}

    # --- validation -------------------------------------------------------
    def ix(self, viewpoint: str) -> int:
        try:
            return self.index[viewpoint]
        except KeyError:
            raise NavcotError(f"unknown viewpoint {viewpoint!r} in scan {self.scan}") from None

    def __contains__(self, viewpoint: str) -> bool:
        return viewpoint in self.index

    # --- all-pairs shortest paths (computed once per scan) ---------------
    @cached_property
    def _apsp(self) -> tuple[np.ndarray, np.ndarray]:
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra

        n = len(self.ids)
        rows, cols, w = [], [], []
        for i, nbrs in enumerate(self.neighbors):
            for j in nbrs:
                rows.append(i)
                cols.append(j)
                w.append(float(np.linalg.norm(self.positions[i] - self.positions[j])))
        adj = csr_matrix((w, (rows, cols)), shape=(n, n))
        dist, pred = dijkstra(adj, directed=False, return_predecessors=True)
        return dist, pred.astype(np.int32)

    @property
    def distances(self) -> np.ndarray:
        """(N, N) shortest-path distances in metres (inf if disconnected)."""
        return self._apsp[0]

    def distance(self, a: str, b: str) -> float:
        return float(self._apsp[0][self.ix(a), self.ix(b)])

    def shortest_path(self, a: str, b: str) -> list[str]:
        """Viewpoints from a to b inclusive, along the shortest path."""
        ia, ib = self.ix(a), self.ix(b)
        dist, pred = self._apsp
        if not np.isfinite(dist[ia, ib]):
            raise NavcotError(f"no path from {a} to {b} in scan {self.scan}")
        out = [ib]
        while out[-1] != ia:
            out.append(int(pred[ia, out[-1]]))
        return [self.ids[i] for i in reversed(out)]

    def edge_length(self, a: str, b: str) -> float:
        return float(np.linalg.norm(self.positions[self.ix(a)] - self.positions[self.ix(b)]))

    def path_length(self, path: list[str]) -> float:
        """Sum of straight-line step lengths (the TL definition)."""
        if len(path) < 2:
            return 0.0
        p = self.positions[[self.ix(v) for v in path]]
        return float(np.linalg.norm(p[1:] - p[:-1], axis=1).sum())

    def position(self, viewpoint: str) -> np.ndarray:
        return self.positions[self.ix(viewpoint)]

    def adjacent(self, viewpoint: str) -> list[str]:
        return [self.ids[j] for j in self.neighbors[self.ix(viewpoint)]]


def load_scan_graph(path: Path, scan: str) -> ScanGraph:
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except json.JSONDecodeError as e:
        raise NavcotError(f"{path}:{e.lineno}: not valid JSON ({e.msg})") from None
    keep = [i for i, item in enumerate(data) if item.get("included")]
    new = {old: k for k, old in enumerate(keep)}
    ids = [data[i]["image_id"] for i in keep]
    pos = np.array([[data[i]["pose"][3], data[i]["pose"][7], data[i]["pose"][11]] for i in keep], dtype=np.float64)
    heights = np.array([data[i].get("height", 0.0) for i in keep], dtype=np.float64)
    nbr_sets: list[set[int]] = [set() for _ in keep]
    for i in keep:
        for j, conn in enumerate(data[i]["unobstructed"]):
            if conn and j in new and j != i:
                nbr_sets[new[i]].add(new[j])
                nbr_sets[new[j]].add(new[i])  # undirected, as networkx.Graph reads it
    # Keep neighbours in file order: the simulator iterates them that way.
    neighbors = [sorted(s) for s in nbr_sets]
    return ScanGraph(scan=scan, ids=ids, positions=pos, neighbors=neighbors, heights=heights)


class NavGraphs:
    """Lazy per-scan graphs from a connectivity folder."""

    def __init__(self, connectivity_dir: str | Path):
        self.dir = Path(connectivity_dir)
        if not self.dir.is_dir():
            raise NavcotError(f"connectivity folder not found: {self.dir} (set --data-dir or $NAVCOT_DATA)")
        self._graphs: dict[str, ScanGraph] = {}

    @classmethod
    def from_data_dir(cls, data_dir: str | Path) -> "NavGraphs":
        return cls(Path(data_dir) / "connectivity")

    def scans(self) -> list[str]:
        return sorted(p.name[: -len("_connectivity.json")] for p in self.dir.glob("*_connectivity.json"))

    def __getitem__(self, scan: str) -> ScanGraph:
        g = self._graphs.get(scan)
        if g is None:
            path = self.dir / f"{scan}_connectivity.json"
            if not path.exists():
                raise NavcotError(f"unknown scan {scan!r}: {path} not found")
            g = self._graphs[scan] = load_scan_graph(path, scan)
        return g
