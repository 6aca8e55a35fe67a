"""The captioners `navcot caption` runs, each called as `captioner(images, prompt, max_new_tokens, views)` on a
batch of PIL views (`views`: their (scan, viewpoint, view), for messages) and returning one caption each:

* `BlipCaptioner`: BlipForConditionalGeneration; `prompt` is BLIP's conditional prefix ("a photo of"), which
  the caption then starts with ('' for none);
* `VisionCaptioner`: any vision-language model transformers loads as AutoModelForImageTextToText (the
  project's own detection, `hf_vision.is_vision_model`: config.json has a `vision_config`); `prompt` is the
  instruction (VLM_PROMPT when ''), asked in one user turn after the image through the processor's chat
  template; a processor without one (a base, not instruction-tuned model) reads the family's image text
  followed by the prompt. Greedy, a batch of rows left-padded, the answer alone decoded;
* `ServerCaptioner`: a vision-language model behind an OpenAI-compatible server (`--backend openai`), one
  /v1/chat/completions request per view: one user message of an `image_url` part (the view as a PNG data URL,
  `server_images.image_data_url`) and the prompt as a text part, greedy as the server's flavour says, the
  body checked against --max-request-mb before it is sent. The key comes from $OPENAI_API_KEY.

A caption is one line: runs of whitespace (a VLM's newlines) become one space.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import NavcotError

VLM_PROMPT = "Describe this view in one short phrase."


def one_line(text: str) -> str:
    return " ".join(text.split())


def captioner_kind(model_dir: Path) -> str:
    """Which captioner the folder's config.json asks for, "blip" or "vlm"; a text-only model is one line."""
    from ..models.weights.vision_inputs import is_vision_model

    cfg = model_dir / "config.json"
    try:
        model_type = json.loads(cfg.read_text()).get("model_type")
    except (OSError, ValueError, AttributeError):
        raise NavcotError(f"{cfg}: not a model's config (JSON with a model_type)") from None
    if model_type == "blip":  # BLIP has a vision_config too: the captioning model, not a chat VLM
        return "blip"
    if is_vision_model(model_dir):
        return "vlm"
    raise NavcotError(
        f"--model {model_dir}: a text-only model (model_type {model_type!r}, no vision_config in config.json): "
        "caption needs BLIP or a vision-language model"
    )


class BlipCaptioner:
    def __init__(self, path: str | Path, device: str = "auto"):
        import torch
        from transformers import AutoTokenizer, BlipForConditionalGeneration, BlipImageProcessorPil

        from ..models.weights.hub import resolve_model
        from ..models.weights.placement import pick_device

        path = resolve_model(path, "--model")
        if not (path / "config.json").exists():
            raise NavcotError(f"{path}: not a transformers BLIP folder (no config.json)")
        self.torch, self.device = torch, pick_device(device)
        self.model = BlipForConditionalGeneration.from_pretrained(path, device_map={"": self.device}).eval()
        self.images = BlipImageProcessorPil.from_pretrained(path)
        self.tok = AutoTokenizer.from_pretrained(path)

    def __call__(self, images: list, prompt: str, max_new_tokens: int, views=()) -> list[str]:
        px = self.images(images=images, return_tensors="pt")["pixel_values"].to(self.device)
        kw = {}
        if prompt:
            enc = self.tok([prompt] * len(images), return_tensors="pt")
            kw["input_ids"] = enc["input_ids"].to(self.device)
        with self.torch.no_grad():
            ids = self.model.generate(
                pixel_values=px, max_new_tokens=max_new_tokens, do_sample=False, num_beams=1, **kw
            )
        return [one_line(t) for t in self.tok.batch_decode(ids, skip_special_tokens=True)]


class VisionCaptioner:
    def __init__(self, path: str | Path, device: str = "auto", dtype: str = "auto"):
        import torch

        from ..models.backends.hf_vision import load_vision_model
        from ..models.weights.hub import resolve_model
        from ..models.weights.placement import pick_device, pick_dtype
        from ..models.weights.vision_inputs import image_text

        self.torch, self.device = torch, pick_device(device)
        dtype = pick_dtype(dtype, self.device)
        self.model, self.processor = load_vision_model(resolve_model(path), None, getattr(torch, dtype), self.device)
        self.tok = self.processor.tokenizer
        if self.tok.pad_token_id is None:
            self.tok.pad_token = self.tok.eos_token or self.tok.unk_token
        self.tok.padding_side = "left"  # generate appends on the right
        self.image_text = image_text(self.processor, self.model.config.model_type)

    def prompt_text(self, prompt: str) -> str:
        """The text one row starts with: the chat template's user turn (image, then prompt), else the raw text."""
        if getattr(self.processor, "chat_template", None):
            turn = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": prompt}]}]
            return self.processor.apply_chat_template(turn, add_generation_prompt=True, tokenize=False)
        return self.image_text + prompt

    def generation_config(self, max_new_tokens: int):
        """Greedy, fresh: the checkpoint's sampling or repetition penalty must not change the captions; its
        end-of-turn ids are kept (an instruction model's eos is often not the tokenizer's)."""
        from transformers import GenerationConfig

        eos = self.model.generation_config.eos_token_id
        eos = sorted({*([eos] if isinstance(eos, int) else eos or []), self.tok.eos_token_id} - {None})
        return GenerationConfig(
            max_new_tokens=max_new_tokens,
            do_sample=False,
            num_beams=1,
            eos_token_id=eos,
            pad_token_id=self.tok.pad_token_id,
        )

    def on_device(self, value):
        """A processor output on the model's device: pixels in the weights' dtype (bfloat16 on CUDA), ids unchanged."""
        if not isinstance(value, self.torch.Tensor):
            return value
        return value.to(self.device, self.model.dtype) if value.is_floating_point() else value.to(self.device)

    def __call__(self, images: list, prompt: str, max_new_tokens: int, views=()) -> list[str]:
        text = self.prompt_text(prompt)
        batch = self.processor(
            text=[text] * len(images), images=[[im] for im in images], return_tensors="pt", padding=True
        )
        inputs = {k: self.on_device(v) for k, v in batch.items()}
        with self.torch.no_grad():
            ids = self.model.generate(**inputs, generation_config=self.generation_config(max_new_tokens))
        answers = ids[:, inputs["input_ids"].shape[1] :]  # (B, new): the prompt's tokens cut off
        return [one_line(t) for t in self.tok.batch_decode(answers, skip_special_tokens=True)]


class ServerCaptioner:
    """One chat request per view through `openai_compat.OpenAIBackend` (its /v1/models check, flavour, retries,
    key handling and concurrency); `image_size`: a view's longer side as sent (for the size guard's line)."""

    def __init__(self, backend, image_size: int):
        self.lm, self.image_size = backend.load(), image_size

    def request_body(self, image, prompt: str, max_new_tokens: int, view: tuple | None) -> dict:
        from ..models.backends.server_images import check_body_size, image_data_url

        url = image_data_url(image)
        parts = [{"type": "image_url", "image_url": {"url": url}}, {"type": "text", "text": prompt}]
        body = {"model": self.lm.model, "max_tokens": max_new_tokens, **self.lm.flavour.greedy}
        body["messages"] = [{"role": "user", "content": parts}]
        what = f" for view {view[2]} of scan {view[0]} viewpoint {view[1]}" if view else ""
        route = self.lm.base_url + "/chat/completions"
        check_body_size(route, body, self.lm.max_request_mb, what, 1, self.image_size)
        return body

    def __call__(self, images: list, prompt: str, max_new_tokens: int, views=()) -> list[str]:
        views = list(views) or [None] * len(images)

        def one(item):
            image, view = item
            body = self.request_body(image, prompt, max_new_tokens, view)
            return one_line(self.lm.answer_text("/chat/completions", body)[0])

        return self.lm.map_requests(one, list(zip(images, views)))
