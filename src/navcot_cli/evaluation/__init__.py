"""Evaluation: navigation metrics (HAMT/DUET definitions) and the prediction-file scorer."""

from .metrics import METRIC_KEYS, EpisodeScores, score_episode, summarize

__all__ = ["METRIC_KEYS", "EpisodeScores", "score_episode", "summarize"]
