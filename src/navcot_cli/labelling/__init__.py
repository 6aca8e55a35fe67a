"""The stages NavCoT never released: caption views (BLIP), extract landmarks (LLM), label imagination (CLIP)."""
