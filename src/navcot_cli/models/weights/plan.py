"""`--dry-run`: what a finetune or a rollout would take, from the model's config alone.

The model is built on torch's meta device (shapes, no weights), so a folder holding only
`config.json` -- or a hub id whose config is cached -- is enough: a 7B job is planned on a laptop.

finetune_plan keys: model, model_type, method, device, weights_dtype, parameters_total, trainable,
  trainable_fraction, weights_bytes (frozen weights in the training dtype + fp32 trainables),
  gradient_bytes, optimizer_bytes (AdamW: two fp32 moments), activation_bytes (an estimate per
  micro-batch: checkpointed layer inputs + one layer recomputed + the logits), total_bytes,
  global_batch, micro_batch, accumulation_steps, gradient_checkpointing, max_length, memory_bytes (the
  device's free memory, --memory-gb, or 80 GiB for a GPU this machine lacks), fits (the verdict:
  total_bytes against memory_bytes, and what to change when it does not fit); a vision-language model's
  plan counts what `finetune` trains there (the method on the language model, `vision_methods`) and says
  what stays frozen (frozen); the frozen tower's forward on the views is not in activation_bytes.
rollout_plan keys: model, model_type, device, weights_dtype (the same key as finetune's),
  parameters_total, weights_bytes, kv_bytes_per_token, tokens_per_row (the key/value cache one episode
  holds: prompt_tokens_assumed + max_new_tokens x (1 + lookahead), the new tokens and their drafts),
  tokens_per_row_is (that sum, spelled out), kv_bytes_per_row, prefix_cache_bytes, memory_bytes (the
  device's, or --memory-gb), batch (episodes in flight: what the rollout's `TransformersBackend.rows_per_call`
  gives, both sized by `memory.decode_rows`), kv_bytes_in_flight, decoding (our loop, or transformers'
  generate for a window the rows outgrow). A vision-language model's plan (`vision_plan`) adds the image
  tokens of the step's views to tokens_per_row (`image_size`: the views' --image-size; None: captions).
"""

from __future__ import annotations

from ...errors import NavcotError
from .memory import decode_budget, decode_rows, tokens_per_row
from .placement import BYTES, kv_bytes_per_token, pick_device, pick_dtype, sliding_window, text_config

GiB = 2**30


def _meta_model(spec: str):
    """(resolved folder, config, model on the meta device)."""
    import torch
    from transformers import AutoConfig, AutoModelForCausalLM, AutoModelForImageTextToText

    from .hub import resolve_model

    path = resolve_model(spec, "--model")
    if not (path / "config.json").exists():
        raise NavcotError(f"{spec}: no config.json (a model folder, or a folder holding just its config.json)")
    try:
        config = AutoConfig.from_pretrained(path)
        auto = AutoModelForImageTextToText if hasattr(config, "vision_config") else AutoModelForCausalLM
        with torch.device("meta"):
            model = auto.from_config(config)  # a VLM: its vision tower's weights counted too
    except (ValueError, KeyError, OSError) as e:
        raise NavcotError(
            f"{path / 'config.json'}: transformers cannot build a causal LM from it "
            f"({str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__})"
        ) from None
    return path, config, model


def _memory(dev: str, memory_gb: float | None) -> int:
    """The plan's device memory: --memory-gb, what the device has free, or 80 GiB for a GPU this machine lacks."""
    if memory_gb is not None:
        return int(memory_gb * GiB)
    import torch

    from .placement import free_memory_bytes

    return free_memory_bytes(dev) if (not dev.startswith("cuda") or torch.cuda.is_available()) else 80 * GiB


def _gib(n: float) -> str:
    return f"{n / GiB:.2f} GiB" if n >= GiB / 4 else f"{n / 2**20:.1f} MiB"


def fit_verdict(plan: dict) -> str:
    """`yes: ...` or `no: ...` with what to change, for a finetune plan's total_bytes against memory_bytes."""
    need, have = plan["total_bytes"], plan["memory_bytes"]
    if need <= have:
        return f"yes: {_gib(need)} of {_gib(have)}"
    tips = []
    if plan["micro_batch"] > 1:
        tips.append("a smaller --micro-batch")
    if not plan["gradient_checkpointing"]:
        tips.append("--grad-ckpt")
    if plan["method"] == "full":
        tips.append("--method lora or bias")
    if plan["weights_dtype"] == "float32" and plan["method"] != "full":
        tips.append("--precision bf16 on a GPU")
    return f"no: needs {_gib(need)}, {_gib(have)} available" + (f"; try {', '.join(tips)}" if tips else "")


def finetune_plan(
    model: str,
    method,
    device: str = "auto",
    precision: str = "auto",
    global_batch: int = 16,
    micro_batch: int = 4,
    max_length: int = 400,
    gradient_checkpointing: bool | None = None,
    memory_gb: float | None = None,
    train_projector: bool = False,
) -> dict:
    from .peft_methods import apply_method, check_method

    path, config, net = _meta_model(model)
    vision = hasattr(config, "vision_config")
    if vision:  # what finetune trains on a VLM: the method on its language model, the tower frozen
        from .vision_methods import apply_vision_method, check_vision_method

        check_vision_method(method.method, f"--model {model}")
        net = apply_vision_method(net, method, train_projector)
    else:
        check_method(method.method, config.model_type, f"--model {model}")
        net = apply_method(net, method)
    total = sum(p.numel() for p in net.parameters())
    trainable = sum(p.numel() for p in net.parameters() if p.requires_grad)
    dev = pick_device(device, check=False)  # a plan may be for a GPU this machine lacks
    cuda = dev.startswith("cuda")
    if precision == "auto":
        precision = "bf16" if cuda else "no"
    half = precision == "bf16" and method.method != "full"  # the frozen base in bf16 (finetune does the same)
    wbytes = 2 if half else 4
    gc = gradient_checkpointing if gradient_checkpointing is not None else cuda
    c = text_config(config)
    hidden, layers = c.hidden_size, c.num_hidden_layers
    inter = getattr(c, "intermediate_size", None) or 4 * hidden
    act_b = 2 if precision in ("bf16", "fp16") else 4
    tokens = micro_batch * max_length
    per_layer = tokens * (10 * hidden + 3 * inter) * act_b  # one layer's saved activations
    act = (layers * tokens * hidden * act_b + per_layer) if gc else layers * per_layer
    act += tokens * c.vocab_size * (act_b + 4 + 4)  # logits, their fp32 copy and its gradient
    weights = (total - trainable) * wbytes + trainable * 4
    plan = {
        "model": str(model),
        "model_type": config.model_type,
        "method": method.method,
        "device": dev,
        "weights_dtype": "bfloat16" if half else "float32",
        "parameters_total": total,
        "trainable": trainable,
        "trainable_fraction": trainable / total,
        "weights_bytes": weights,
        "gradient_bytes": trainable * 4,
        "optimizer_bytes": trainable * 8,
        "activation_bytes": act,
        "global_batch": global_batch,
        "micro_batch": micro_batch,
        "accumulation_steps": max(1, global_batch // max(1, micro_batch)),
        "gradient_checkpointing": bool(gc),
        "max_length": max_length,
    }
    if vision:  # max_length counts the records' image tokens (finetune refuses a longer record)
        plan["frozen"] = "the vision tower" + ("" if train_projector else " and the projector")
    plan["total_bytes"] = weights + plan["gradient_bytes"] + plan["optimizer_bytes"] + act
    plan["memory_bytes"] = _memory(dev, memory_gb)
    plan["fits"] = fit_verdict(plan)
    return plan


def rollout_plan(
    model: str,
    device: str = "auto",
    dtype: str = "auto",
    max_new_tokens: int = 64,
    prompt_tokens: int = 1024,
    lookahead: int = 8,
    prefix_cache_mb: float = 1024,
    batch_size: int | None = None,
    memory_gb: float | None = None,
    image_size: int | None = None,
) -> dict:
    path, config, net = _meta_model(model)
    dev = pick_device(device, check=False)  # a plan may be for a GPU this machine lacks
    dtype = pick_dtype(dtype, dev)  # what the backend loads the weights in
    if hasattr(config, "vision_config"):  # hf_vision decodes it: generate, the views' image tokens in each row
        from .vision_plan import vision_rollout_plan

        asked = dict(model=str(model), prompt_tokens_assumed=prompt_tokens, max_new_tokens=max_new_tokens)
        asked.update(image_size=image_size, batch_size=batch_size, memory_bytes=_memory(dev, memory_gb))
        return vision_rollout_plan(path, config, net, dev, dtype, asked)
    total = sum(p.numel() for p in net.parameters())
    weights = total * BYTES[dtype]
    kv = kv_bytes_per_token(config, dtype)
    tokens = tokens_per_row(prompt_tokens, max_new_tokens, lookahead)
    memory = _memory(dev, memory_gb)
    prefix = int(prefix_cache_mb * 2**20)
    # the rollout's own sizing (rows_per_call): 0.85 (the backend's memory_fraction) of what the weights
    # leave, less the prefix store it may fill
    budget = decode_budget(max(0, memory - weights), 0.85, prefix)
    batch = batch_size or decode_rows(config, dtype, budget, prompt_tokens, max_new_tokens, lookahead)
    window = sliding_window(text_config(config))
    return {
        "model": str(model),
        "model_type": config.model_type,
        "device": dev,
        "weights_dtype": dtype,
        "parameters_total": total,
        "weights_bytes": weights,
        "kv_bytes_per_token": kv,
        "tokens_per_row": tokens,
        "tokens_per_row_is": f"{prompt_tokens} prompt (assumed) + {max_new_tokens} new x (1 + {lookahead} lookahead "
        "drafts): the key/value cache one episode holds",
        "kv_bytes_per_row": kv * tokens,
        "prefix_cache_bytes": prefix,
        "memory_bytes": memory,
        "batch": batch,
        "kv_bytes_in_flight": batch * kv * tokens,
        "decoding": "loop" if window is None or window >= tokens else f"generate (sliding window {window} < {tokens})",
        "prompt_tokens_assumed": prompt_tokens,
    }


def human(v) -> str:
    """A plan value for the table: bytes as GiB/MiB, counts with thousands separators."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if isinstance(v, float):
        return f"{v:.6f}"
    return f"{v:,}"


def table_rows(plan: dict) -> dict:
    out = {}
    for k, v in plan.items():
        if k.endswith("_bytes") and isinstance(v, int):
            out[k] = _gib(v)
        else:
            out[k] = human(v)
    return out
