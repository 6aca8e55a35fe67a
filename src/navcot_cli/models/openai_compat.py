"""Any OpenAI-compatible server: vLLM, llama.cpp's server, or OpenAI itself.

Standard library only (urllib). `/completions` by default, or `/chat/completions`
with chat=True (one user message per prompt); temperature 0. The key comes from
`api_key` or $OPENAI_API_KEY (servers that need none accept any value). Every
byte a server sends back, answers and error bodies alike, has the key removed
before anything reads it, so a server that echoes it (a 401 "incorrect API key
sk-...") cannot put it on stderr, in an output or in a cache.
"""

from __future__ import annotations

import json
import os
import time
import urllib.error
import urllib.request

from ..errors import NavcotError
from ..fingerprint import backend_settings
from .base import LETTER_TOKEN, Generation, finish_text


MIN_SECRET = 6  # shorter "keys" (EMPTY, x) are placeholders for servers that need none: not scrubbed


def scrub(text: str, key: str | None) -> str:
    """`text` with every occurrence of the key replaced."""
    return text.replace(key, "[API key removed]") if key and len(key) >= MIN_SECRET else text


def post_json(url: str, body: dict, key: str | None = None, timeout: float = 120.0, retries: int = 3) -> dict:
    """POST a JSON body, retrying server errors (5xx, 429) and unreachable servers; client errors fail at once.
    What comes back is scrubbed of the key before it is parsed or quoted."""
    headers = {"Content-Type": "application/json"}
    if key:
        headers["Authorization"] = f"Bearer {key}"
    req = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
    last = None
    for attempt in range(retries):
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                raw = scrub(r.read().decode("utf-8", errors="replace"), key)
            try:
                return json.loads(raw)
            except json.JSONDecodeError:
                raise NavcotError(f"{url}: the server's answer is not JSON: {raw[:200]!r}") from None
        except urllib.error.HTTPError as e:
            if e.code < 500 and e.code != 429:  # a client error will not fix itself
                detail = scrub(e.read().decode(errors="replace"), key)[:200]  # scrub first: a cut key is still a leak
                raise NavcotError(f"{url}: HTTP {e.code}: {detail}") from None
            last = f"HTTP {e.code}"
        except (urllib.error.URLError, TimeoutError, ConnectionError, OSError) as e:
            last = scrub(f"cannot reach the server: {getattr(e, 'reason', e)}", key)
        time.sleep(min(2**attempt, 8) * 0.1)
    raise NavcotError(f"{url}: no answer after {retries} tries ({last})")


class OpenAIBackend:
    """Completions (rollout: the prompt is a text to continue) or chat (landmarks: one user message).

    Requests go out in parallel (`concurrency` threads; the server batches them); the order of
    the answers follows the prompts. The letter constraint needs logits, so with `letters` the
    continuation is only cut at `Action: X`; a letter that is not offered is resolved by the
    caller with `pick_letter`, which reads the top logprobs of one token.
    """

    def __init__(self, base_url: str, model: str = "default", chat: bool = False, api_key: str | None = None,
                 concurrency: int = 8, timeout: float = 120.0, retries: int = 3, top_logprobs: int = 20):
        # what decides the answers, for resume fingerprints (never the key: see fingerprint.NOT_DECIDING)
        self.settings = backend_settings("openai", {k: v for k, v in locals().items() if k != "self"})
        self.base_url = base_url.rstrip("/")
        if not self.base_url.endswith("/v1"):
            self.base_url += "/v1"
        self.model, self.chat, self.concurrency = model, chat, concurrency
        self.timeout, self.retries, self.top_logprobs = timeout, retries, top_logprobs
        self.key = api_key if api_key is not None else os.environ.get("OPENAI_API_KEY", "")
        self.name = f"openai:{base_url.rstrip('/')}:{model}:{'chat' if chat else 'completions'}"

    def _post(self, route: str, body: dict) -> dict:
        return post_json(self.base_url + route, body, self.key, self.timeout, self.retries)

    def _map(self, fn, items):
        from concurrent.futures import ThreadPoolExecutor

        if self.concurrency <= 1 or len(items) <= 1:
            return [fn(x) for x in items]
        with ThreadPoolExecutor(max_workers=self.concurrency) as pool:
            return list(pool.map(fn, items))  # order kept: results line up with prompts

    def _complete(self, prompt: str, max_new_tokens: int, stop: list[str] | None) -> str:
        body = {"model": self.model, "max_tokens": max_new_tokens, "temperature": 0}
        if stop:
            body["stop"] = stop[:4]  # the API accepts at most four
        route, path = ("/chat/completions", ("message", "content")) if self.chat else ("/completions", ("text",))
        if self.chat:
            body["messages"] = [{"role": "user", "content": prompt}]
        else:
            body["prompt"] = prompt
        resp = self._post(route, body)
        try:
            out = resp["choices"][0]
            for k in path:
                out = out[k]
            if out is not None and not isinstance(out, str):
                raise TypeError
            return out or ""  # (the key was scrubbed from the raw answer in post_json)
        except (KeyError, IndexError, TypeError):
            raise NavcotError(f"{self.base_url}{route}: unexpected response {str(resp)[:200]}") from None

    def generate(self, prompts, max_new_tokens, stop=None, letters=None) -> list[Generation]:
        texts = self._map(lambda p: self._complete(p, max_new_tokens, stop), list(prompts))
        return [Generation(finish_text(t, stop, letters)) for t in texts]

    def pick_letter(self, prefixes, letters) -> list[str | None]:
        def one(args):
            prefix, ls = args
            body = {"model": self.model, "prompt": prefix, "max_tokens": 1, "temperature": 0,
                    "logprobs": self.top_logprobs}
            res = self._post("/completions", body)
            try:
                top = res["choices"][0]["logprobs"]["top_logprobs"][0] or {}
            except (KeyError, IndexError, TypeError):
                top = {}
            if not isinstance(top, dict):
                top = {}
            best, best_lp = None, float("-inf")
            for tok, lp in top.items():
                m = LETTER_TOKEN.match(tok)
                if m and m.group(1) in ls and lp > best_lp:
                    best, best_lp = m.group(1), lp
            return best  # None: no offered letter among the top logprobs

        return self._map(one, list(zip(prefixes, letters)))
