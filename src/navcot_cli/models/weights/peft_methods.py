"""What gets trained: `bias`, `adapter`, `lora` or `full` (how a trained run is saved and loaded back: `trained_runs`).

- bias: LLaMA-Adapter V2 / LLaMA2-Accessory `llama_peft` "normBias" tuning, the paper's LLaMA-2
  setting: every linear layer of every decoder block (q, k, v, o, gate, up, down) gets a trainable
  bias, and the RMSNorm weights (two per block and the final one) are unfrozen; everything else is
  frozen. Other families the same way: every Linear / Conv1D but the output head, every norm.
  Llama's linear layers have *no* bias, so we add zero-initialised ones (the model's output is
  unchanged at step 0). peft 0.22 has no such method: its `bias="all"|"lora_only"` option only
  unfreezes biases that already exist (none in Llama) and comes attached to LoRA weights. On the
  LLaMA-2-7B architecture this is 32 x (4x4096 + 2x11008 + 4096 + 2x4096) + 4096 = 1,626,112
  trainable parameters, the paper's "1.6 M".
- adapter: LLaMA-Adapter, peft's `AdaptionPromptConfig` (learnable prompts with zero-init gates in
  the top `adapter_layers` layers); only the model types peft implements it for
  (`adapter_families`). Paper sizes adapter_len 10, adapter_layers 30 -> on LLaMA-7B
  30 x (10 x 4096 + 1) = 1,228,830 trainable, the paper's "1.2 M".
- lora: peft LoRA on the attention projections (`lora_targets`: found among the model's own linears).
"""

from __future__ import annotations

from dataclasses import dataclass

from ...errors import NavcotError

METHODS = ("bias", "adapter", "lora", "full")


@dataclass(frozen=True)
class MethodConfig:
    method: str = "bias"
    adapter_len: int = 10  # paper / LLaMA-Adapter
    adapter_layers: int = 30  # capped at the model's depth
    lora_r: int = 8
    lora_alpha: int = 16
    lora_dropout: float = 0.05


# ---------------------------------------------------------------- which layers


def _linear_types():
    import torch
    from transformers.pytorch_utils import Conv1D  # GPT-2's transposed linear

    return (torch.nn.Linear, Conv1D)


def _is_norm(mod) -> bool:
    return "norm" in type(mod).__name__.lower()  # RMSNorm, LayerNorm, Gemma2RMSNorm, ...


def block_linears(model) -> list[tuple[str, object]]:
    """The model's own linear layers inside the transformer (every Linear / Conv1D but the output head)."""
    head = model.get_output_embeddings() if hasattr(model, "get_output_embeddings") else None
    types = _linear_types()
    return [(n, m) for n, m in model.named_modules() if isinstance(m, types) and m is not head]


def lora_targets(model) -> list[str]:
    """LoRA's target module names: the usual attention projections where the model has them, else its
    own attention linears (GPT-2 c_attn/c_proj, GPT-NeoX query_key_value/dense, Phi-3 qkv_proj/o_proj),
    else every block linear."""
    names = {n.rsplit(".", 1)[-1] for n, _ in block_linears(model)}
    usual = [t for t in ("q_proj", "k_proj", "v_proj", "o_proj") if t in names]
    if len(usual) == 4:
        return usual
    attn = sorted(
        {n.rsplit(".", 1)[-1] for n, _ in block_linears(model) if any(k in n.lower() for k in ("attn", "attention"))}
    )
    return attn or sorted(names)


def adapter_families() -> tuple[str, ...]:
    """The model types peft's adaption prompt (LLaMA-Adapter) supports."""
    from peft.tuners.adaption_prompt.config import TRANSFORMERS_MODEL_CONFIG

    return tuple(sorted(TRANSFORMERS_MODEL_CONFIG))


def check_method(method: str, model_type: str, source: str = "--model") -> None:
    """One line for a method this model family cannot take (call it before tokenizing any data)."""
    if method not in METHODS:
        raise NavcotError(f"--method {method!r}: expected one of {', '.join(METHODS)}")
    if method == "adapter" and model_type not in adapter_families():
        raise NavcotError(
            f"{source}: --method adapter (peft's adaption prompt) supports the model types "
            f"{', '.join(adapter_families())}, not {model_type}; use --method bias, lora or full"
        )


# ---------------------------------------------------------------- bias tuning


def add_biases(model) -> int:
    """Give every block linear layer without one a zero bias (in place); return how many were added."""
    import torch

    n = 0
    for _, mod in block_linears(model):
        if mod.bias is None:
            w = mod.weight
            out = w.shape[1] if type(mod).__name__ == "Conv1D" else w.shape[0]  # Conv1D stores (in, out)
            mod.bias = torch.nn.Parameter(torch.zeros(out, device=w.device, dtype=w.dtype))
            n += 1
    return n


def apply_bias_tuning(model):
    """Trainable: every block linear's bias (zero-initialised where it had none) and every norm's
    parameters; on Llama exactly LLaMA-Adapter V2's normBias set."""
    add_biases(model)
    for p in model.parameters():
        p.requires_grad_(False)
    for _, mod in block_linears(model):
        mod.bias.requires_grad_(True)
    for mod in model.modules():
        if _is_norm(mod):
            for p in mod.parameters(recurse=False):
                p.requires_grad_(True)
    return model


# ---------------------------------------------------------------- dispatch


def apply_method(model, cfg: MethodConfig):
    """Return the model prepared for training with `cfg.method` (trainable flags set)."""
    check_method(cfg.method, getattr(model.config, "model_type", "?"))
    if cfg.method == "full":
        for p in model.parameters():
            p.requires_grad_(True)
        return model
    if cfg.method == "bias":
        return apply_bias_tuning(model)
    from peft import AdaptionPromptConfig, LoraConfig, get_peft_model

    if cfg.method == "adapter":
        layers = min(cfg.adapter_layers, model.config.num_hidden_layers)
        pcfg = AdaptionPromptConfig(task_type="CAUSAL_LM", adapter_len=cfg.adapter_len, adapter_layers=layers)
    else:
        pcfg = LoraConfig(
            task_type="CAUSAL_LM",
            r=cfg.lora_r,
            lora_alpha=cfg.lora_alpha,
            lora_dropout=cfg.lora_dropout,
            target_modules=lora_targets(model),
            fan_in_fan_out=any(type(m).__name__ == "Conv1D" for _, m in block_linears(model)),
        )
    return get_peft_model(model, pcfg)


def trainable_state(model) -> dict:
    """The trainable tensors by name (what a checkpoint must hold)."""
    return {n: p.detach().cpu().clone() for n, p in model.named_parameters() if p.requires_grad}


def load_trainable_state(model, state: dict, source: str) -> None:
    """Copy `state` into the model's trainable parameters; every trainable name must be present."""
    import torch

    params = dict(model.named_parameters())
    missing = [n for n, p in params.items() if p.requires_grad and n not in state]
    if missing:
        raise NavcotError(f"{source}: no tensor for trainable parameter '{missing[0]}' (different method or model?)")
    with torch.no_grad():
        for n, t in state.items():
            if n in params:
                if params[n].shape != t.shape:
                    raise NavcotError(
                        f"{source}: tensor '{n}' has shape {tuple(t.shape)}, model wants {tuple(params[n].shape)}"
                    )
                params[n].copy_(t.to(params[n].dtype))
