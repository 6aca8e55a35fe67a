"""Agent geometry in Matterport3DSimulator's conventions, without the simulator.

Heading of B seen from A is atan2(dx, dy) (0 = +y, clockwise); elevation is
atan2(dz, |dxy|). The agent looks along one of 36 discretized views:
index = 12 * row + column, row 0/1/2 = elevation -30/0/+30 degrees, column k =
heading k * 30 degrees. Like the simulator in discretized mode, a new episode
snaps the start heading to the nearest 30 degrees (std::lround), and moving to
a candidate leaves the agent looking along the candidate's view.

A candidate's view (`view_index`, HAMT/DUET's `pointId`) is the view in which
the simulator would list it closest to the image centre: for each of the 36
views, neighbours inside the horizontal field of view (cos >= cos(40 deg), the
simulator's vfov*width/height/2 for 60 deg and 640x480) are scored by
sqrt(rel_heading^2 + rel_elevation^2), and the first view with the strictly
smallest score wins (views visited 0..35, as make_candidate does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .graph import ScanGraph

VIEW_RAD = math.radians(30)
COS_HALF_HFOV = math.cos(math.radians(60) * 640 / 480 / 2)


def wrap_pi(angle: float) -> float:
    """Map an angle to [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def heading_elevation(graph: ScanGraph, a: str, b: str) -> tuple[float, float, float]:
    """(absolute heading in [0, 2pi), elevation, distance) of viewpoint b seen from a."""
    d = graph.position(b) - graph.position(a)
    dxy = math.hypot(d[0], d[1])
    return math.atan2(d[0], d[1]) % (2 * math.pi), math.atan2(d[2], dxy), float(np.linalg.norm(d))


def snap_heading(heading: float) -> int:
    """The simulator's discretized heading column for a float heading."""
    h = math.fmod(heading, 2 * math.pi)
    if h < 0:
        h += 2 * math.pi
    step = int(math.floor(h / VIEW_RAD + 0.5))  # std::lround for non-negative values
    return 0 if step == 12 else step


def snap_row(elevation: float) -> int:
    if elevation < -VIEW_RAD / 2:
        return 0
    if elevation > VIEW_RAD / 2:
        return 2
    return 1


@dataclass(frozen=True)
class AgentState:
    scan: str
    viewpoint: str
    view_index: int  # 0..35

    @property
    def heading(self) -> float:
        return (self.view_index % 12) * VIEW_RAD

    @property
    def elevation(self) -> float:
        return (self.view_index // 12 - 1) * VIEW_RAD


@dataclass(frozen=True)
class Candidate:
    viewpoint: str
    view_index: int  # the discretized view that looks at it (pointId)
    heading: float  # absolute heading in [0, 2pi)
    elevation: float  # absolute elevation
    rel_heading: float  # relative to the agent's heading, in [-pi, pi)
    rel_elevation: float  # relative to the agent's elevation
    distance: float  # metres, 3-D


def start_state(scan: str, viewpoint: str, heading: float, elevation: float = 0.0) -> AgentState:
    """The simulator's newEpisode in discretized mode."""
    return AgentState(scan, viewpoint, 12 * snap_row(elevation) + snap_heading(heading))


def candidates(graph: ScanGraph, state: AgentState) -> list[Candidate]:
    """Navigable neighbours of the agent's viewpoint with their views, in graph order."""
    graph.ix(state.viewpoint)  # validates
    out = []
    for nb in graph.adjacent(state.viewpoint):
        h, e, dist = heading_elevation(graph, state.viewpoint, nb)
        best_ix, best = -1, math.inf
        target = (math.sin(h), math.cos(h))  # unit (x, y) towards nb
        for ix in range(36):
            vh = (ix % 12) * VIEW_RAD
            ve = (ix // 12 - 1) * VIEW_RAD
            cam = (math.sin(vh), math.cos(vh))
            cos_angle = target[0] * cam[0] + target[1] * cam[1]
            if cos_angle < COS_HALF_HFOV:
                continue
            rel_h = math.atan2(target[0] * cam[1] - target[1] * cam[0], cos_angle)
            score = math.hypot(rel_h, e - ve)
            if score < best:
                best_ix, best = ix, score
        out.append(
            Candidate(
                viewpoint=nb,
                view_index=best_ix,
                heading=h,
                elevation=e,
                rel_heading=wrap_pi(h - state.heading),
                rel_elevation=e - state.elevation,
                distance=dist,
            )
        )
    return out


def move_to(state: AgentState, cand: Candidate) -> AgentState:
    """After a move the agent looks along the candidate's view, as the simulator leaves it."""
    return AgentState(state.scan, cand.viewpoint, cand.view_index)


def option_views(graphs, scans):
    """(scan, viewpoint, view) of every option an agent can be shown in `scans`: each viewpoint's candidates
    (a candidate's view does not depend on where the agent faces)."""
    for scan in sorted(scans):
        g = graphs[scan]
        for vp in g.ids:
            yield from ((scan, vp, c.view_index) for c in candidates(g, AgentState(scan, vp, 12)))
