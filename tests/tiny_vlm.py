"""Tiny vision-language checkpoints built offline: `AutoConfig.for_model` random weights, a SentencePiece
tokenizer trained on the spot with the family's image tokens added, and the family's processor saved beside,
so `AutoModelForImageTextToText` / `AutoProcessor.from_pretrained(dir)` load them as a real checkpoint."""

from __future__ import annotations

from pathlib import Path

TEXT = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2)
TEXT.update(max_position_embeddings=4096, bos_token_id=1, eos_token_id=2, pad_token_id=3)


def _tokenizer(texts: list[str], image_tokens: list[str]):
    from navcot_cli.models.tiny import train_tokenizer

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


def make_tiny_qwen2_vl(out: Path, texts: list[str], seed: int = 0, std: float = 0.2) -> Path:
    """A Qwen2VLForConditionalGeneration (M-RoPE, 14-px patches merged 2x2) of ~0.1 M parameters."""
    import torch
    from transformers import (
        AutoConfig,
        AutoModelForImageTextToText,
        Qwen2VLImageProcessor,
        Qwen2VLProcessor,
        Qwen2VLVideoProcessor,
    )

    names = ["<|vision_start|>", "<|vision_end|>", "<|image_pad|>", "<|video_pad|>"]
    tok = _tokenizer(texts, names)
    start, end, image, video = tok.convert_tokens_to_ids(names)
    cfg = AutoConfig.for_model(
        "qwen2_vl",
        text_config=dict(TEXT, vocab_size=len(tok), rope_scaling={"type": "mrope", "mrope_section": [1, 1, 2]}),
        vision_config=dict(depth=1, embed_dim=32, hidden_size=32, num_heads=2, mlp_ratio=2, patch_size=14),
        vision_start_token_id=start,
        vision_end_token_id=end,
        image_token_id=image,
        video_token_id=video,
    )
    torch.manual_seed(seed)
    model = AutoModelForImageTextToText.from_config(cfg)
    images = Qwen2VLImageProcessor(min_pixels=28 * 28, max_pixels=56 * 56)  # a view is 1-4 image tokens
    processor = Qwen2VLProcessor(image_processor=images, tokenizer=tok, video_processor=Qwen2VLVideoProcessor())
    return _save(model, processor, Path(out), std)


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


VLM_FAMILIES = {"Qwen2-VL": make_tiny_qwen2_vl, "LLaVA": make_tiny_llava}
