"""Stand-ins for OpenAI-compatible servers (stdlib only): they record what the backend sends and answer
like the flavour would (its `/v1/models` `owned_by`, completions with the stop string dropped)."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class QuietJSONHandler(BaseHTTPRequestHandler):
    """A test server's request handler: no access log, `_send(code, obj)` replies with JSON."""

    def log_message(self, *a):
        pass

    def _send(self, code: int, obj) -> None:
        data = json.dumps(obj).encode()
        self.send_response(code)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)


class StandIn:
    """Answers /v1/models as `owner`; a CoT request gets `cot` cut at its stop strings (finish_reason `stop_reason`),
    a letter request "<space>B"."""

    def __init__(
        self,
        owner="vllm",
        models=("m",),
        cot="Imagination: a door. Filtered observation: B fits. Action: B. More",
        fail_first=0,
        delay=0.0,
        stop_reason="stop",
    ):
        self.bodies, self.fail_first, self.lock = [], fail_first, threading.Lock()
        self.inflight = self.peak = 0
        outer = self

        class H(QuietJSONHandler):
            def do_GET(self):
                outer.auth = self.headers.get("Authorization")
                self._send(
                    200, {"object": "list", "data": [{"id": m, "object": "model", "owned_by": owner} for m in models]}
                )

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                with outer.lock:
                    if outer.fail_first > 0:
                        outer.fail_first -= 1
                        return self._send(503, {"error": "loading"})
                    outer.bodies.append((self.path, body))
                    outer.inflight += 1
                    outer.peak = max(outer.peak, outer.inflight)
                time.sleep(delay)
                with outer.lock:
                    outer.inflight -= 1
                constrained = any(
                    k in body for k in ("structured_outputs", "regex", "grammar", "logit_bias", "response_format")
                )
                if constrained:
                    text, finish = " B", "stop"
                else:
                    text, finish = cot, "length"
                    for s in body.get("stop") or []:
                        if s in text:
                            text, finish = text[: text.index(s)], stop_reason
                key = "text" if self.path.endswith("/completions") and "messages" not in body else None
                choice = {"text": text} if key else {"message": {"role": "assistant", "content": text}}
                self._send(200, {"choices": [{**choice, "finish_reason": finish}]})

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


def _draw(*parts) -> int:
    """A number fixed by `parts` (the same in every process)."""
    import hashlib

    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:8], "big")


def _offered(body: dict) -> list[str] | None:
    """The letters a constrained request offers, from whichever flavour's field it carries."""
    import re

    if "structured_outputs" in body:
        return sorted({c.strip() for c in body["structured_outputs"]["choice"]})
    for text in (body.get("regex"), body.get("grammar"), (body.get("response_format") or {}).get("value")):
        if text:
            return sorted(set(re.findall(r"\b([A-Z])\b", text.split("(", 1)[1])))
    return None


class SamplingStandIn:
    """A seeded sampler behind an OpenAI-compatible front, answering as the flavour `owner` documents: `n`
    choices (llama.cpp: n != 1 refused with its HTTP 500; TGI: n ignored), a chain of thought and a constrained
    letter drawn from (prompt, seed, choice) when temperature > 0, and the first token's top logprobs in the
    route's shape (completions {token: logprob}, chat and llama.cpp's own server `content[0].top_logprobs`).
    `true_share(prompt) -> P(True)` sets TFV's answer (None: neither True nor False among the top tokens);
    `models`: the ids /v1/models lists (every one answers alike)."""

    WORDS = ("kitchen", "stairs", "bedroom", "hallway", "door", "table")

    def __init__(self, owner="vllm", true_share=None, models=("m",), logprobs=True):
        self.bodies, self.lock, self.owner = [], threading.Lock(), owner
        self.gives_logprobs = logprobs  # False: a server that answers without them even when asked
        self.true_share = true_share or (lambda prompt: (_draw(prompt) % 100) / 100)
        outer = self
        served = [{"id": m, "object": "model", "owned_by": owner} for m in models]

        class H(QuietJSONHandler):
            def do_GET(self):
                self._send(200, {"object": "list", "data": served})

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                with outer.lock:
                    outer.bodies.append((self.path, body))
                if owner in ("llamacpp", "me") and body.get("n", 1) != 1:
                    msg = {"code": 500, "message": "Only one completion choice is allowed", "type": "server_error"}
                    return self._send(500, {"error": msg})
                chat = "messages" in body
                n = 1 if owner == "tgi" else body.get("n", 1)
                self._send(200, {"choices": [outer.choice(body, chat, i) for i in range(n)]})

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
        self.httpd.daemon_threads = True
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def choice(self, body: dict, chat: bool, i: int) -> dict:
        prompt = "\n".join(m["content"] for m in body["messages"]) if chat else body["prompt"]
        key = (prompt, body.get("seed"), i) if body.get("temperature", 1) > 0 else (prompt,)
        letters, finish, logprobs = _offered(body), "stop", None
        if letters:
            text = " " + letters[_draw("letter", *key) % len(letters)]
        elif body.get("logprobs"):
            text, logprobs = " True", self._logprobs(prompt, chat) if self.gives_logprobs else None
        else:
            word = self.WORDS[_draw("cot", *key) % len(self.WORDS)]
            text, finish = f"Imagination: {word}. Filtered observation: the {word}. Action: B. More", "length"
            for s in body.get("stop") or []:
                if s in text:
                    text, finish = text[: text.index(s)], "stop"
        out = {"index": i, "message": {"role": "assistant", "content": text}} if chat else {"index": i, "text": text}
        return {**out, "logprobs": logprobs, "finish_reason": finish}

    def _logprobs(self, prompt: str, chat: bool) -> dict:
        import math

        p = self.true_share(prompt)
        rest = {"Output": math.log(0.5)}
        tops = rest if p is None else {" True": math.log(p * 0.3 + 1e-9), "True": math.log(p * 0.2 + 1e-9)}
        if p is not None:
            tops[" False"] = math.log((1 - p) * 0.5 + 1e-9)
        if chat or self.owner == "llamacpp":  # llama.cpp's own /v1/completions answers in chat's shape
            top = [{"token": t, "logprob": v} for t, v in tops.items()]
            return {"content": [{"token": top[0]["token"], "logprob": top[0]["logprob"], "top_logprobs": top}]}
        return {"tokens": [next(iter(tops))], "token_logprobs": [next(iter(tops.values()))], "top_logprobs": [tops]}

    def posts(self, **having) -> list[dict]:
        """The bodies received, those with every `having` key (value None: merely present)."""
        return [b for _, b in self.bodies if all(k in b and (v is None or b[k] == v) for k, v in having.items())]

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()
