"""What trains when `navcot finetune` tunes a vision-language model, and a finished VLM run loaded back.

The method (`peft_methods`: bias, lora or full) acts on the language model only. The vision tower (Qwen2-VL's
`visual`, LLaVA's and Gemma-3's `vision_tower`, Idefics3's `vision_model`) and the projector between the two
(Qwen's `visual.merger`, `multi_modal_projector`, Idefics3's `connector`) stay frozen, the usual recipe of
task tuning on a pretrained VLM: the language model learns the task, the encoder keeps its features.
`train_projector=True` makes the projector wholly trainable besides (with lora: peft's `modules_to_save`).

    bias:  every language-model linear gets a trainable bias (zero where it had none), every norm trains
    lora:  LoRA on the language model's attention projections (`peft_methods.lora_targets`, by full name)
    full:  every parameter outside the tower and the projector (embeddings and lm_head included)

The adapter method (peft's adaption prompt) knows no VLM family, so it is refused.
"""

from __future__ import annotations

from pathlib import Path

from ...errors import NavcotError
from .peft_methods import MethodConfig, block_linears, lora_targets

VISION_TOWERS = ("visual", "vision_tower", "vision_model")  # the encoder's module name in each family
PROJECTORS = ("visual.merger", "multi_modal_projector", "connector")  # vision features -> language embeddings
VISION_METHODS = ("bias", "lora", "full")


def _under(name: str, parts: tuple[str, ...]) -> bool:
    """Whether a parameter or module name lies inside a module named by one of `parts` ("a.b" for nested)."""
    dotted = f".{name}."
    return any(f".{p}." in dotted for p in parts)


def is_vision_part(name: str) -> bool:
    return _under(name, VISION_TOWERS + PROJECTORS)


def check_vision_method(method: str, source: str = "--model") -> None:
    if method not in VISION_METHODS:
        raise NavcotError(
            f"{source}: --method {method} is not offered for a vision-language model (peft's adaption prompt "
            f"knows no VLM family); use --method bias, lora or full"
        )


def apply_vision_method(model, cfg: MethodConfig, train_projector: bool = False):
    """The VLM prepared for training with `cfg.method` on its language model (trainable flags set)."""
    import torch

    check_vision_method(cfg.method)
    for p in model.parameters():
        p.requires_grad_(False)
    language = [(n, m) for n, m in block_linears(model) if not is_vision_part(n)]
    if cfg.method == "full":
        for n, p in model.named_parameters():
            p.requires_grad_(not is_vision_part(n))
    elif cfg.method == "bias":
        for _, mod in language:
            if mod.bias is None:
                w = mod.weight
                mod.bias = torch.nn.Parameter(torch.zeros(w.shape[0], device=w.device, dtype=w.dtype))
            mod.bias.requires_grad_(True)
        for n, mod in model.named_modules():
            if "norm" in type(mod).__name__.lower() and not is_vision_part(n):
                for p in mod.parameters(recurse=False):
                    p.requires_grad_(True)
    projectors = [n for n, _ in model.named_modules() if any(n == p or n.endswith("." + p) for p in PROJECTORS)]
    if cfg.method == "lora":
        from peft import LoraConfig, get_peft_model

        wanted = set(lora_targets(model))
        targets = [n for n, _ in language if n.rsplit(".", 1)[-1] in wanted]
        pcfg = LoraConfig(
            r=cfg.lora_r,
            lora_alpha=cfg.lora_alpha,
            lora_dropout=cfg.lora_dropout,
            target_modules=targets,
            modules_to_save=projectors if train_projector else None,
        )
        return get_peft_model(model, pcfg)
    if train_projector:
        for n, p in model.named_parameters():
            if _under(n, PROJECTORS):
                p.requires_grad_(True)
    return model


def load_vision_run(model, run: Path, dtype, device: str):
    """`model` (the base, loaded) with a `navcot finetune` VLM run's trained part: its lora merged in, its
    biases and norms loaded; a full run's own weights instead (the base is then not used)."""
    from .trained_runs import find_trained_dir, load_trained_into, read_method

    trained = find_trained_dir(run)
    saved = read_method(trained)
    cfg = MethodConfig(**{k: v for k, v in saved.items() if k in MethodConfig.__dataclass_fields__})
    check_vision_method(cfg.method, f"--adapter {run}")
    if cfg.method == "full":
        from transformers import AutoModelForImageTextToText

        return AutoModelForImageTextToText.from_pretrained(trained, dtype=dtype, device_map={"": device})
    if cfg.method == "lora":
        from peft import PeftModel

        return PeftModel.from_pretrained(model, trained).merge_and_unload()
    model = apply_vision_method(model, cfg, bool(saved.get("train_projector")))
    load_trained_into(model, trained, cfg)
    return model
