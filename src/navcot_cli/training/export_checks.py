"""What an export checks, text and VLM alike: the probe prompt, the config switches that give a family's
linear layers biases (bias tuning folded in), and the check that the saved folder loads back whole with the
run's logits."""

from __future__ import annotations

from pathlib import Path

from ..errors import NavcotError

PROBE = "Instruction: walk past the kitchen and stop at the door.\nAction:"
BIAS_SWITCHES = {
    "q_proj": "attention_bias",
    "k_proj": "attention_bias",
    "v_proj": "attention_bias",
    "o_proj": "attention_bias",
    "gate_proj": "mlp_bias",
    "up_proj": "mlp_bias",
    "down_proj": "mlp_bias",
}


def check_reloaded(folder: Path, loaded, info: dict, logits_of, reference) -> None:
    """An export loaded back (`info`: from_pretrained's loading info) holds every tensor, and `logits_of(model)`
    on the probe is the run's `reference` to 1e-4 (text and VLM exports alike)."""
    lost = sorted(info.get("unexpected_keys") or []) + sorted(info.get("missing_keys") or [])
    if lost:
        raise NavcotError(
            f"{folder}: {loaded.config.model_type} does not load '{lost[0]}' back "
            f"({len(lost)} tensors); this run cannot be exported to a standard model of this family"
        )
    diff = float((logits_of(loaded.eval()) - reference).abs().max())
    if diff > 1e-4 * max(1.0, float(reference.abs().max())):
        raise NavcotError(f"{folder}: the exported model's logits differ from the run's by {diff:.3g}")
