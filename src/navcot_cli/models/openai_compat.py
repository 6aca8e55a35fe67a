"""Any OpenAI-compatible server: vLLM, llama.cpp's server, or OpenAI itself.

Standard library only (urllib). `/chat/completions` by default (one user
message per prompt, temperature 0), or `/completions` with chat=False. The
key comes from $OPENAI_API_KEY (servers that need none accept any value).
"""

from __future__ import annotations

import json
import os
import time
import urllib.error
import urllib.request

from ..errors import NavcotError
from .base import cut_at_stop


def post_json(url: str, body: dict, key: str | None = None, timeout: float = 120.0, retries: int = 3) -> dict:
    """POST a JSON body, retrying server errors (5xx, 429) and unreachable servers; client errors fail at once."""
    headers = {"Content-Type": "application/json"}
    if key:
        headers["Authorization"] = f"Bearer {key}"
    req = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
    last = None
    for attempt in range(retries):
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                return json.loads(r.read())
        except urllib.error.HTTPError as e:
            if e.code < 500 and e.code != 429:  # a client error will not fix itself
                detail = e.read().decode(errors="replace")[:200]
                raise NavcotError(f"{url}: HTTP {e.code}: {detail}") from None
            last = f"HTTP {e.code}"
        except (urllib.error.URLError, TimeoutError, ConnectionError, OSError) as e:
            last = f"cannot reach the server: {getattr(e, 'reason', e)}"
        time.sleep(min(2**attempt, 8) * 0.1)
    raise NavcotError(f"{url}: no answer after {retries} tries ({last})")


class OpenAICompatBackend:
    def __init__(self, base_url: str, model: str, chat: bool = True, timeout: float = 120.0, retries: int = 3):
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.chat = chat
        self.timeout = timeout
        self.retries = retries
        self.name = f"openai:{self.base_url}:{model}:{'chat' if chat else 'completions'}"
        self.key = os.environ.get("OPENAI_API_KEY", "")

    def _post(self, route: str, body: dict) -> dict:
        return post_json(self.base_url + route, body, self.key, self.timeout, self.retries)

    def generate(self, prompts: list[str], max_new_tokens: int, stop: list[str] | None = None) -> list[str]:
        out = []
        for p in prompts:
            body = {"model": self.model, "max_tokens": max_new_tokens, "temperature": 0}
            if stop:
                body["stop"] = stop[:4]  # the API accepts at most four
            if self.chat:
                body["messages"] = [{"role": "user", "content": p}]
                resp = self._post("/chat/completions", body)
                try:
                    text = resp["choices"][0]["message"]["content"] or ""
                except (KeyError, IndexError, TypeError):
                    raise NavcotError(f"{self.base_url}: unexpected chat response {str(resp)[:200]}") from None
            else:
                body["prompt"] = p
                resp = self._post("/completions", body)
                try:
                    text = resp["choices"][0]["text"]
                except (KeyError, IndexError, TypeError):
                    raise NavcotError(f"{self.base_url}: unexpected completions response {str(resp)[:200]}") from None
            out.append(cut_at_stop(text, stop))
        return out
