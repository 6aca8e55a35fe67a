"""Views sent to a vision-language model behind an OpenAI-compatible server (`rollout --backend openai
--observations images|both --api chat`), and the guard on a request's size.

A navcot prompt names a view by `<|view:scan/viewpoint/view|>` (`text.observations`). On `--api chat` the
user message becomes a list of OpenAI content parts, in the prompt's order: the text up to a marker, the
view's image, the text up to the next marker, ..., the text after the last one (empty text parts are left
out). It is the order `hf_vision` gives the processor, each marker where the family's image tokens go.
An image is the view as `env.views.load_view` reads it, its longer side resized to `--image-size`, sent
as a PNG data URL: `{"type": "image_url", "image_url": {"url": "data:image/png;base64,..."}}`. Every server
navcot knows documents this one shape on /v1/chat/completions:
- vLLM: https://docs.vllm.ai/en/latest/features/multimodal_inputs.html ("image_url" parts; a base64
  `data:image/...` URL or http(s)), examples/online_serving/openai_chat_completion_client_for_multimodal.py;
  a prompt with more than one image needs the server started with `--limit-mm-per-prompt`;
- SGLang: https://docs.sglang.io/basic_usage/openai_api_vision.html (the same parts, Qwen2.5-VL, LLaVA, ...);
- llama.cpp's server started with `--mmproj` (docs/multimodal.md, tools/server/README.md: "image_url"
  parts with a base64 data URL; the server downloads no http URL unless told), llama-cpp-python's with
  `--clip_model_path` and a multimodal `--chat_format` (docs/server.md, "Multimodal Models");
- OpenAI: https://platform.openai.com/docs/guides/vision (Chat Completions: "image_url" parts, a URL or
  a base64 data URL; `detail` left to the API's default).
`navcot caption --backend openai` sends each view it captions the same way, one request per view
(`labelling.captioners.ServerCaptioner`: `image_data_url`, `check_body_size`).
/v1/completions carries text only, so `--observations images|both` needs `--api chat` (`spec.BackendSpec`).
The letter after "Action:" is constrained as in a text run: the same requests, their user message in parts.

A body over `--max-request-mb` (10^6 bytes, default MAX_REQUEST_MB) is refused before it is sent, in one
line naming the step (the agent's scan and viewpoint) and the size: servers, and the proxies before them,
cap a request's body, and their 413 (or a dropped connection) says less than this line.
"""

from __future__ import annotations

import base64
import io
import json
from functools import lru_cache
from pathlib import Path

from ...errors import NavcotError

MAX_REQUEST_MB = 20.0  # a 224-pixel view is ~0.1 MB as base64 PNG: 20 MB is far above any NavCoT step
CACHED_VIEWS = 256  # data URLs kept: a step's two requests (chain of thought, letter) encode each view once


class ImageParts:
    """Turns a prompt's view markers into OpenAI content parts, each view's data URL encoded once."""

    def __init__(self, views: str | Path | None, image_size: int):
        self.views, self.image_size = (Path(views) if views is not None else None), image_size
        self.data_url = lru_cache(maxsize=CACHED_VIEWS)(self._encode)  # thread-safe: requests run concurrently

    def _encode(self, scan: str, viewpoint: str, view: int) -> str:
        from ...env.views import load_view

        return image_data_url(load_view(self.views, scan, viewpoint, view, size=self.image_size))

    def content(self, prompt: str) -> str | list[dict]:
        """The user message's content: the prompt itself without markers, else text and image parts."""
        from ...records.view_markers import split_at_views

        pieces, refs = split_at_views(prompt)
        if not refs:
            return prompt
        if self.views is None:
            raise NavcotError("a prompt shows view images but the backend has no folder of views (--views)")
        parts: list[dict] = []
        for i, text in enumerate(pieces):
            if text:
                parts.append({"type": "text", "text": text})
            if i < len(refs):
                parts.append({"type": "image_url", "image_url": {"url": self.data_url(*refs[i])}})
        return parts


def image_data_url(img) -> str:
    """A PIL image as the PNG data URL of an `image_url` part."""
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def check_request_size(url: str, body: dict, max_mb: float, prompt: str, image_size: int) -> None:
    """Refuses a request body over `max_mb` MB, naming the step its prompt is (the views' scan and viewpoint)."""
    from ...records.view_markers import prompt_views

    refs = prompt_views(prompt)
    step = f" for the step at scan {refs[0][0]} viewpoint {refs[0][1]}" if refs else ""
    check_body_size(url, body, max_mb, step, len(refs), image_size)


def check_body_size(url: str, body: dict, max_mb: float, what: str, images: int, image_size: int) -> None:
    """Refuses a request body over `max_mb` MB; `what` names what it was for (" for the step at ...")."""
    size = len(json.dumps(body).encode())  # as post_json sends it
    if size <= max_mb * 1e6:
        return
    shown = f" ({images} images at --image-size {image_size})" if images else ""
    raise NavcotError(
        f"{url}: the request{what} is {size / 1e6:.3g} MB{shown}, over --max-request-mb {max_mb:g}: "
        "lower --image-size or raise --max-request-mb"
    )
