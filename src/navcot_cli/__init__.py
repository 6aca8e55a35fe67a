"""navcot: NavCoT-style LLM navigation agents, from captions to scores, without a simulator."""

__version__ = "0.1.0"
