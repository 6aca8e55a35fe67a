"""Navigation: the never-random CoT rollout over the graphs, and the baselines (oracle, random walk)."""
