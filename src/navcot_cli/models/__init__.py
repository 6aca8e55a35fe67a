"""Text-generation backends behind one small protocol, chosen by name.

    from navcot_cli.models import get_backend
    lm = get_backend("hf", model_path="/models/llama")     # or "openai", "fake"
    lm.generate(["Instruction: ..."], max_new_tokens=64, stop=["\\n\\n"])[0].text
    lm.generate([step_prompt], 64, letters=[["A", "B", "C"]])   # a NavCoT step: constrained, ends at `Action: X`
    lm.pick_letter([text_ending_in_action], [["A", "B", "C"]])

Backends are imported lazily so `navcot --help` never imports torch.
"""

from .base import BACKENDS, Backend, get_backend, register

__all__ = ["BACKENDS", "Backend", "get_backend", "register"]
