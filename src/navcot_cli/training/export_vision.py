"""`navcot export` of a VLM finetune run: one AutoModelForImageTextToText folder with its processor, as
vLLM and SGLang load a released checkpoint.

A VLM run trained its language model only (`models.vision_methods`: the tower frozen, the projector too
unless --train-projector), so the export is the base with that part replaced:
- lora: merged into the weights (`merge_and_unload`); with --train-projector, peft's trained copy of the
  projector (`modules_to_save`) takes the base's place;
- bias: folded in with the language model's own config switches (`text_config`: Llama's `attention_bias`
  for q/k/v/o and `mlp_bias` for gate/up/down, the language model of Idefics3 and LLaVA). Qwen2-VL's and
  Qwen2.5-VL's language model has q/k/v biases but no switch for o_proj or the MLP, Gemma-3's none for the
  MLP: refused from the base's config alone, before a weight loads;
- full: the finetuned model (`model/`) as it is.
The processor saved beside (tokenizer, image processor, chat template) is the run's `tokenizer/`, the
processor it trained through.

Refused formats: GGUF (`--gguf`). llama.cpp runs a VLM from two files, the language model's GGUF and an
`mmproj` GGUF of the vision tower and projector (`convert_hf_to_gguf.py --mmproj`); navcot export writes
only the first, and a language model cut from its images is a model no one trained, so it is refused in
one line before anything is written rather than exported half.

The check before the folder appears: reloaded by `AutoModelForImageTextToText` and `AutoProcessor`, it must
hold every tensor and give the run's logits on a probe prompt that shows one image (so the tower and the
projector are checked, not only the text path).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import NavcotError
from .export_checks import BIAS_SWITCHES, PROBE, check_reloaded

GGUF_REFUSAL = (
    "--gguf: {run} is a vision-language run, and llama.cpp needs its vision tower and projector as a "
    "separate mmproj GGUF, which navcot export does not write (a GGUF of the language model alone would "
    "answer without images); export without --gguf and serve the folder with vLLM or SGLang"
)


def check_vision_export(run: Path, method: str, model_dir: Path, gguf: bool) -> None:
    """What cannot be exported, from the base's config alone: GGUF, and bias tuning on a family without
    bias switches for every linear layer of its language model."""
    if gguf:
        raise NavcotError(GGUF_REFUSAL.format(run=run))
    if method != "bias":
        return
    from transformers import AutoConfig

    config = AutoConfig.from_pretrained(model_dir)
    text = config.get_text_config()
    missing = sorted({s for s in BIAS_SWITCHES.values() if not hasattr(text, s)})
    if missing:
        raise NavcotError(
            f"{run}: {config.model_type}'s language model has no config switch {' / '.join(missing)} for the "
            "biases bias tuning adds to every linear layer, so they cannot be folded into a standard model of "
            "this family; roll it out with --model BASE --adapter RUN instead"
        )


def build_vision_model(tdir: Path, saved: dict, base: Path | None, dtype):
    """(the run as one standard VLM in memory, the processor it trained through)."""
    from transformers import AutoProcessor

    from ..models.backends.hf_vision import load_vision_model

    method = saved["method"]
    run_tokenizer = tdir.parent / "tokenizer"
    if method == "full":
        model, processor = load_vision_model(tdir, None, dtype, "cpu")
    else:  # lora merged, bias tuning's biases and norms loaded: as `rollout --adapter` builds it
        model, processor = load_vision_model(base, tdir, dtype, "cpu")
    if run_tokenizer.is_dir():
        processor = AutoProcessor.from_pretrained(run_tokenizer)
    if method == "bias":
        switch_language_biases_on(model)
    return model, processor


def switch_language_biases_on(model) -> None:
    """Turn on the language model's config switches so a fresh model has every bias bias tuning trained."""
    from ..models.weights.peft_methods import block_linears
    from ..models.weights.vision_methods import is_vision_part

    text = model.config.get_text_config()
    have = {n.rsplit(".", 1)[-1] for n, m in block_linears(model) if not is_vision_part(n) and m.bias is not None}
    missing = sorted({BIAS_SWITCHES[t] for t in have if t in BIAS_SWITCHES and not hasattr(text, BIAS_SWITCHES[t])})
    if missing:  # check_vision_export refuses these families first; a safety net for an unusual config
        raise NavcotError(f"{model.config.model_type}: no config switch {' / '.join(missing)} for its biases")
    for t in have & set(BIAS_SWITCHES):
        setattr(text, BIAS_SWITCHES[t], True)


def probe_inputs(processor, model_type: str) -> dict:
    """The probe prompt with one image before it, as the processor encodes it: a fixed 32x24 gradient."""
    from PIL import Image

    from ..models.weights.vision_inputs import image_text

    picture = Image.linear_gradient("L").resize((32, 24)).convert("RGB")
    text = image_text(processor, model_type) + "\n" + PROBE
    return dict(processor(text=[text], images=[[picture]], return_tensors="pt"))


def vision_logits(model, processor):
    import torch

    inputs = {k: v.to(model.device) for k, v in probe_inputs(processor, model.config.model_type).items()}
    with torch.no_grad():
        return model(**inputs).logits[0, -1].float().cpu()


def vision_reload_check(folder: Path, reference, dtype) -> None:
    """The saved folder, loaded as a server would (model and processor), holds every tensor and gives the
    run's logits on the image probe."""
    from transformers import AutoModelForImageTextToText, AutoProcessor

    loaded, info = AutoModelForImageTextToText.from_pretrained(folder, dtype=dtype, output_loading_info=True)
    check_reloaded(folder, loaded, info, lambda m: vision_logits(m, AutoProcessor.from_pretrained(folder)), reference)
