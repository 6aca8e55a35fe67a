"""Tiny vision-language checkpoints built offline: `AutoConfig.for_model` random weights, a SentencePiece
tokenizer trained on the spot with the family's image tokens added, and the family's processor saved beside,
so `AutoModelForImageTextToText` / `AutoProcessor.from_pretrained(dir)` load them as a real checkpoint."""

from __future__ import annotations

from pathlib import Path

TEXT = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2)
TEXT.update(max_position_embeddings=4096, bos_token_id=1, eos_token_id=2, pad_token_id=3)


def _tokenizer(texts: list[str], image_tokens: list[str]):
    from navcot_cli.models.weights.tiny import train_tokenizer

    tok = train_tokenizer(texts, 1000)
    tok.add_special_tokens({"additional_special_tokens": image_tokens})
    return tok


def _save(model, processor, out: Path, std: float) -> Path:
    import torch

    with torch.no_grad():  # wider than the 0.02 init, so the answers depend on the prompt and the pixels
        for p in model.parameters():
            if p.dim() > 1:
                p.normal_(0, std)
    model.save_pretrained(out)
    processor.save_pretrained(out)
    return out


def make_tiny_qwen2_vl(
    out: Path,
    texts: list[str],
    seed: int = 0,
    std: float = 0.2,
    qwen25: bool = False,
    depth: int = 1,
    max_pixels: int = 56 * 56,
) -> Path:
    """A Qwen2VLForConditionalGeneration (M-RoPE, 14-px patches merged 2x2) of ~0.1 M parameters; with
    `qwen25` a Qwen2_5_VLForConditionalGeneration (windowed vision attention, a gated MLP merger). `depth`
    vision blocks: llama.cpp's converter maps the merger's `mlp.2` as a block index, so it needs 3 or more;
    an image of more than `max_pixels` is resized down to them (a view of 28x28 is one image token)."""
    import torch
    import transformers
    from transformers import AutoConfig, AutoModelForImageTextToText, Qwen2VLImageProcessor, Qwen2VLVideoProcessor

    names = ["<|vision_start|>", "<|vision_end|>", "<|image_pad|>", "<|video_pad|>"]
    tok = _tokenizer(texts, names)
    start, end, image, video = tok.convert_tokens_to_ids(names)
    vision = dict(depth=depth, embed_dim=32, hidden_size=32, num_heads=2, mlp_ratio=2, patch_size=14)
    if qwen25:
        vision = dict(vision, intermediate_size=64, out_hidden_size=32, fullatt_block_indexes=[0], window_size=56)
    cfg = AutoConfig.for_model(
        "qwen2_5_vl" if qwen25 else "qwen2_vl",
        text_config=dict(TEXT, vocab_size=len(tok), rope_scaling={"type": "mrope", "mrope_section": [1, 1, 2]}),
        vision_config=vision,
        vision_start_token_id=start,
        vision_end_token_id=end,
        image_token_id=image,
        video_token_id=video,
    )
    torch.manual_seed(seed)
    model = AutoModelForImageTextToText.from_config(cfg)
    images = Qwen2VLImageProcessor(min_pixels=28 * 28, max_pixels=max_pixels)  # by default a view is 1-4 tokens
    processor_class = transformers.Qwen2_5_VLProcessor if qwen25 else transformers.Qwen2VLProcessor
    processor = processor_class(image_processor=images, tokenizer=tok, video_processor=Qwen2VLVideoProcessor())
    return _save(model, processor, Path(out), std)


def make_tiny_qwen25_vl(out: Path, texts: list[str], seed: int = 0, std: float = 0.2) -> Path:
    return make_tiny_qwen2_vl(out, texts, seed, std, qwen25=True)


def make_tiny_llava(out: Path, texts: list[str], seed: int = 0, std: float = 0.2) -> Path:
    """A LlavaForConditionalGeneration (a CLIP vision tower on 28x28 inputs, a Llama language model)."""
    import torch
    from transformers import AutoConfig, AutoModelForImageTextToText, CLIPImageProcessor, LlavaProcessor

    tok = _tokenizer(texts, ["<image>"])
    cfg = AutoConfig.for_model(
        "llava",
        text_config=dict(TEXT, model_type="llama", vocab_size=len(tok)),
        vision_config=dict(
            model_type="clip_vision_model",
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=28,
            patch_size=14,
            projection_dim=32,
        ),
        image_token_index=tok.convert_tokens_to_ids("<image>"),
        vision_feature_layer=-1,
        vision_feature_select_strategy="default",
    )
    torch.manual_seed(seed)
    model = AutoModelForImageTextToText.from_config(cfg)
    images = CLIPImageProcessor(size={"shortest_edge": 28}, crop_size={"height": 28, "width": 28})
    processor = LlavaProcessor(
        image_processor=images,
        tokenizer=tok,
        patch_size=14,
        vision_feature_select_strategy="default",
        image_token="<image>",
        num_additional_image_tokens=1,
    )
    return _save(model, processor, Path(out), std)


def make_tiny_idefics3(out: Path, texts: list[str], seed: int = 0, std: float = 0.2) -> Path:
    """An Idefics3ForConditionalGeneration (SmolVLM v1's architecture: a SigLIP tower, pixel shuffle, a Llama
    language model) on 28x28 inputs without image splitting: one image is one image token."""
    import torch
    from transformers import AutoConfig, AutoModelForImageTextToText, Idefics3ImageProcessor, Idefics3Processor

    tok = _tokenizer(texts, ["<fake_token_around_image>", "<image>", "<global-img>", "<end_of_utterance>"])
    cfg = AutoConfig.for_model(
        "idefics3",
        text_config=dict(TEXT, model_type="llama", vocab_size=len(tok)),
        vision_config=dict(
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=28,
            patch_size=14,
        ),
        image_token_id=tok.convert_tokens_to_ids("<image>"),
        scale_factor=2,
    )
    torch.manual_seed(seed)
    model = AutoModelForImageTextToText.from_config(cfg)
    edge = {"longest_edge": 28}
    images = Idefics3ImageProcessor(do_image_splitting=False, size=edge, max_image_size=edge)
    return _save(model, Idefics3Processor(image_processor=images, tokenizer=tok, image_seq_len=1), Path(out), std)


def make_tiny_gemma3(out: Path, texts: list[str], seed: int = 0, std: float = 0.2) -> Path:
    """A Gemma3ForConditionalGeneration (a SigLIP tower pooled to one soft token per image, a Gemma-3 language
    model with sliding-window layers); the tokenizer names its image tokens as Gemma-3's tokenizer_config does."""
    import json
    import tempfile

    import torch
    from transformers import (
        AutoConfig,
        AutoModelForImageTextToText,
        AutoTokenizer,
        Gemma3ImageProcessor,
        Gemma3Processor,
    )

    names = {"boi_token": "<start_of_image>", "eoi_token": "<end_of_image>", "image_token": "<image_soft_token>"}
    with tempfile.TemporaryDirectory() as tmp:  # named special tokens live in tokenizer_config.json
        _tokenizer(texts, list(names.values())).save_pretrained(tmp)
        conf = Path(tmp) / "tokenizer_config.json"
        conf.write_text(json.dumps({**json.loads(conf.read_text()), "extra_special_tokens": names}))
        tok = AutoTokenizer.from_pretrained(tmp)
    ids = {k: tok.convert_tokens_to_ids(v) for k, v in names.items()}
    cfg = AutoConfig.for_model(
        "gemma3",
        text_config=dict(TEXT, model_type="gemma3_text", vocab_size=len(tok), head_dim=8, sliding_window=512),
        vision_config=dict(
            model_type="siglip_vision_model",
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=28,
            patch_size=14,
        ),
        mm_tokens_per_image=1,
        boi_token_index=ids["boi_token"],
        eoi_token_index=ids["eoi_token"],
        image_token_index=ids["image_token"],
    )
    torch.manual_seed(seed)
    model = AutoModelForImageTextToText.from_config(cfg)
    images = Gemma3ImageProcessor(size={"height": 28, "width": 28})
    return _save(model, Gemma3Processor(image_processor=images, tokenizer=tok, image_seq_length=1), Path(out), std)


VLM_FAMILIES = {
    "Qwen2-VL": make_tiny_qwen2_vl,
    "Qwen2.5-VL": make_tiny_qwen25_vl,
    "LLaVA": make_tiny_llava,
    "Idefics3": make_tiny_idefics3,
    "Gemma-3": make_tiny_gemma3,
}
END_TO_END = ("Qwen2-VL", "Idefics3")  # the families tests/navigation/test_visual_rollout.py takes through it all
# the family tests/models/test_servers_vision.py converts to GGUF + mmproj and serves with llama-cpp-python (Idefics3
# does not serve: mtmd's Idefics3 path needs "\n\n" as one vocabulary token)
LLAMA_CPP_SERVED = ("Qwen2-VL",)
# what tests/training/test_export_vision.py exports and rolls out to the run's bytes: (family, method, projector)
EXPORTED = (
    ("Qwen2-VL", "lora", True),
    ("Qwen2-VL", "full", False),
    ("Idefics3", "lora", False),
    ("Idefics3", "bias", True),
)
