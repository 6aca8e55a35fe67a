"""Matterport3D navigation graphs from `connectivity/{scan}_connectivity.json`.

Nodes are the included viewpoints; an edge joins two included viewpoints when
either lists the other as `unobstructed` (the simulator's and networkx's
undirected reading); its weight is the 3-D distance between the camera
positions (pose[3], pose[7], pose[11]). All-pairs shortest distances come
from a numpy Floyd-Warshall per scan on first use (one vectorised (N, N)
update per viewpoint: 0.03 s for the 11 val_unseen scans, 0.5 s for all 90,
and no scipy import, which alone costs 0.3 s); the predecessors that
`shortest_path` follows come from one scipy Dijkstra call per scan, only when a
path is asked for. Both stay cached: the largest scan has 348 viewpoints, so
all 90 scans take about 20 MB (float64 distances + int32 predecessors).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from itertools import pairwise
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
    def _edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, 3-D lengths) of every directed edge."""
        rows = np.array([i for i, nbrs in enumerate(self.neighbors) for _ in nbrs], dtype=np.intp)
        cols = np.array([j for nbrs in self.neighbors for j in nbrs], dtype=np.intp)
        return rows, cols, np.linalg.norm(self.positions[rows] - self.positions[cols], axis=1)

    @cached_property
    def distances(self) -> np.ndarray:
        """(N, N) shortest-path distances in metres (inf if disconnected)."""
        n = len(self.ids)
        rows, cols, w = self._edges()
        dist = np.full((n, n), np.inf)
        dist[rows, cols] = w
        np.fill_diagonal(dist, 0.0)
        for k in range(n):  # Floyd-Warshall: paths through viewpoint k
            np.minimum(dist, dist[:, k, None] + dist[None, k, :], out=dist)
        return dist

    @cached_property
    def _predecessors(self) -> np.ndarray:
        try:
            from scipy.sparse import csr_matrix
            from scipy.sparse.csgraph import dijkstra
        except ImportError:  # the GPU machine has no scipy (bench/gpu_check.py builds a synthetic world there)
            return self._predecessors_from_distances()
        n = len(self.ids)
        rows, cols, w = self._edges()
        _, pred = dijkstra(csr_matrix((w, (rows, cols)), shape=(n, n)), directed=False, return_predecessors=True)
        return pred.astype(np.int32)

    def _predecessors_from_distances(self) -> np.ndarray:
        """scipy's predecessor matrix from the numpy distances: pred[i, j] is a viewpoint before j on a
        shortest path from i (-9999: none). Paths are as short as scipy's; among equal ones it may pick another."""
        n = len(self.ids)
        rows, cols, w = self._edges()
        dist = self.distances
        pred = np.full((n, n), -9999, dtype=np.int32)
        for k, j, wk in zip(np.concatenate([rows, cols]), np.concatenate([cols, rows]), np.concatenate([w, w])):
            hit = (pred[:, j] < 0) & np.isfinite(dist[:, j]) & np.isclose(dist[:, k] + wk, dist[:, j])
            pred[hit, j] = k
        pred[np.arange(n), np.arange(n)] = -9999
        return pred

    def distance(self, a: str, b: str) -> float:
        return float(self.distances[self.ix(a), self.ix(b)])

    def shortest_path(self, a: str, b: str) -> list[str]:
        """Viewpoints from a to b inclusive, along the shortest path."""
        ia, ib = self.ix(a), self.ix(b)
        pred = self._predecessors
        if ia != ib and pred[ia, ib] < 0:  # scipy marks unreachable nodes -9999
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

    def first_jump(self, viewpoints) -> tuple[str, str] | None:
        """The first step (a, b) of a walk between viewpoints that are not neighbours (a turn in place,
        a == b, is no step), or None: the one rule score, data check and the oracle apply to paths.
        (Unknown viewpoints are another error, their callers' own: no step to or from one is a jump.)"""
        nbrs, ix = self.neighbors, self.index
        for a, b in pairwise(viewpoints):
            i, j = ix.get(a), ix.get(b)
            if a != b and i is not None and j is not None and j not in nbrs[i]:
                return a, b
        return None


def load_scan_graph(path: Path, scan: str) -> ScanGraph:
    from ..files.reads import parse_json

    with open(path, encoding="utf-8") as f:
        data = parse_json(f.read(), path)
    keep = [i for i, item in enumerate(data) if item.get("included")]
    ids = [data[i]["image_id"] for i in keep]
    pos = np.array([[data[i]["pose"][3], data[i]["pose"][7], data[i]["pose"][11]] for i in keep], dtype=np.float64)
    heights = np.array([data[i].get("height", 0.0) for i in keep], dtype=np.float64)
    try:
        unob = np.array([data[i]["unobstructed"] for i in keep], dtype=bool)[:, keep]  # (N, N) among included
    except (ValueError, IndexError):
        raise NavcotError(f"{path}: field 'unobstructed' must list {len(data)} booleans in every entry") from None
    adj = unob | unob.T  # undirected, as networkx.Graph reads it
    np.fill_diagonal(adj, False)
    # Keep neighbours in file order: the simulator iterates them that way.
    neighbors = [np.flatnonzero(row).tolist() for row in adj]
    return ScanGraph(scan=scan, ids=ids, positions=pos, neighbors=neighbors, heights=heights)


class NavGraphs:
    """Lazy per-scan graphs from a connectivity folder."""

    def __init__(self, connectivity_dir: str | Path):
        self.dir = Path(connectivity_dir)
        if not self.dir.is_dir():
            raise NavcotError(f"connectivity folder not found: {self.dir} (set --data-dir or $NAVCOT_DATA)")
        self._graphs: dict[str, ScanGraph] = {}

    @classmethod
    def from_data_dir(cls, data_dir: str | Path) -> NavGraphs:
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
