"""The vision-free part of the Matterport3D simulator: navigation graphs and agent geometry."""

from .graph import NavGraphs, ScanGraph
from .geometry import AgentState, Candidate, candidates, move_to, start_state

__all__ = ["NavGraphs", "ScanGraph", "AgentState", "Candidate", "candidates", "move_to", "start_state"]
