"""The shortest-path oracle: an agent that walks the shortest path to the goal.

Writes the standard R2R submission format. With `turns=True` it also logs a
turn in place before each move (the viewpoint repeats with the old heading),
the way simulator logs look, to exercise the scorer's collapsing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..datasets import load_episodes
from ..env.geometry import heading_elevation
from ..env.graph import NavGraphs
from ..errors import NavcotError
from ..jsonl import write_json


@dataclass(frozen=True)
class OracleConfig:
    dataset: str = "r2r"
    split: str = "val_unseen"
    turns: bool = False


def oracle_predictions(data_dir: Path, config: OracleConfig = OracleConfig()) -> list[dict]:
    graphs = NavGraphs.from_data_dir(data_dir)
    out = []
    for ep in load_episodes(data_dir, config.dataset, config.split):
        if not ep.has_ground_truth and not ep.goals:
            raise NavcotError(f"{config.dataset} {config.split} has no goals: the oracle needs ground-truth paths")
        g = graphs[ep.scan]
        start = ep.path[0]
        goal = min(ep.goal_viewpoints, key=lambda v: g.distance(start, v))  # nearest goal (REVERIE has several)
        path = g.shortest_path(start, goal)
        heading = ep.heading
        traj = [[start, heading, 0.0]]
        for a, b in zip(path[:-1], path[1:]):
            new_heading, elevation, _ = heading_elevation(g, a, b)
            if config.turns:
                traj.append([a, new_heading, 0.0])  # turn in place first
            traj.append([b, new_heading, elevation])
            heading = new_heading
        out.append({"instr_id": ep.instr_id, "trajectory": traj})
    return out


def write_oracle(data_dir: Path, out: Path, config: OracleConfig = OracleConfig()) -> int:
    preds = oracle_predictions(Path(data_dir), config)
    write_json(out, preds)
    return len(preds)
