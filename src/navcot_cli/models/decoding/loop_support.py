"""Whether `prefix_cache.generate_greedy` can serve a loaded model: a feature test run at load.

Why: the loop leans on transformers' internals (the name its forward gives the cache, DynamicLayer's
methods, how attention reads a cache it did not build), which change between releases and between
model families. So the dependence is checked on the loaded model instead of assumed: first what the
loop needs must be there, then two padded rows go through the loop (prefill, then decoding in its
preallocated cache) and must give the logits and tokens of plain uncached forwards. A model that
fails decodes with transformers' `generate` instead (`hf_generate`): same answers, slower.
"""

from __future__ import annotations

from .prefix_cache import cache_kwarg, generate_greedy

# The check's rows: two random prompts of different lengths, so one of them is padded.
CHECK_PROMPT_LENGTHS = (5, 9)
# Decoding steps compared: the first reads the prefilled cache, the later ones what decoding wrote.
CHECK_STEPS = 3
# How far a logit may be from the plain forward's, as a share of that forward's logit range: float32
# agrees up to rounding; bf16 / fp16 sum in another order along the cached path and drift by more.
FLOAT32_TOLERANCE = 1e-3
HALF_PRECISION_TOLERANCE = 3e-2
# Added to the tolerance so a row of equal logits (range 0) is not a failure.
TOLERANCE_FLOOR = 1e-6
# The failure's message is cut to this many characters: it is said in one line at load.
REASON_CHARS = 120


def loop_unsupported(model) -> str | None:
    """Why `generate_greedy` cannot serve this model (None: it can)."""
    return _lacks_what_the_loop_needs(model) or _differs_from_plain_forwards(model)


def _lacks_what_the_loop_needs(model) -> str | None:
    """The model's layers or transformers' cache classes, where the loop does not know them."""
    cfg = model.config.get_text_config(decoder=True)
    if getattr(model.config, "is_encoder_decoder", False):
        return "an encoder-decoder model"
    kinds = set(getattr(cfg, "layer_types", None) or ["full_attention"]) - {"full_attention", "sliding_attention"}
    if kinds:
        return f"{', '.join(sorted(kinds))} layers"
    if cache_kwarg(model) is None:
        return "its forward takes no `cache` / `past_key_values`"
    try:
        from transformers import DynamicCache  # noqa: F401
        from transformers.cache_utils import DynamicLayer

        for attr in ("update", "get_seq_length", "get_mask_sizes"):
            if not hasattr(DynamicLayer, attr):
                return f"transformers' DynamicLayer has no {attr}"
    except ImportError as e:
        return f"transformers lacks {e.name}"
    return None


def _differs_from_plain_forwards(model) -> str | None:
    """Where the loop's prompt logits or tokens differ from plain uncached forwards', token by token
    (teacher-forced on the loop's own picks, so a floating-point near-tie in bf16 is not a failure)."""
    import torch

    cfg = model.config.get_text_config(decoder=True)
    vocab = getattr(cfg, "vocab_size", 0) or 2
    g = torch.Generator().manual_seed(0)
    prompts = [torch.randint(0, vocab, (n,), generator=g).tolist() for n in CHECK_PROMPT_LENGTHS]
    share = FLOAT32_TOLERANCE if model.dtype == torch.float32 else HALF_PRECISION_TOLERANCE
    try:
        with torch.inference_mode():
            first = generate_greedy(model, prompts, 0, None, lookahead=0).last_logits
            ours = generate_greedy(model, prompts, CHECK_STEPS, None, lookahead=0).tokens
            for r, p in enumerate(prompts):
                seq = list(p)
                for t in range(CHECK_STEPS + 1):
                    ref = model(input_ids=torch.tensor([seq], device=model.device)).logits[0, -1].float()
                    tol = share * float(ref.max() - ref.min()) + TOLERANCE_FLOOR
                    if t == 0 and not torch.allclose(first[r], ref, atol=tol, rtol=0):
                        return "its prompt logits differ from a plain forward's"
                    if t == CHECK_STEPS:
                        break
                    tok = ours[r][t]
                    if float(ref.max() - ref[tok]) > tol:
                        return f"decoding step {t + 1} differs from a plain forward's"
                    seq.append(tok)
    except Exception as e:  # noqa: BLE001 - any failure of the loop on this model means: use generate
        return f"{type(e).__name__}: {str(e).splitlines()[0][:REASON_CHARS] if str(e) else ''}"
    return None
