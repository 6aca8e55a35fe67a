"""navcot package."""
