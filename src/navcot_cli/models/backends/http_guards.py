"""What guards one HTTP request to a server (`openai_compat.post_json`): a deadline that also cuts off an
answer that trickles in, no redirect followed (urllib would send the Authorization header, the API key, on
to whatever origin a 3xx names), the API key scrubbed from every byte that comes back, and the server's own
reason read from an error body (and whether it says the request itself is wrong)."""

from __future__ import annotations

import http.client
import json
import re
import socket
import threading
import time
import urllib.error
import urllib.request

MIN_SECRET = 6  # shorter "keys" (EMPTY, x) are placeholders for servers that need none: not scrubbed


def scrub(text: str, key: str | None) -> str:
    """`text` with every occurrence of the key replaced."""
    return text.replace(key, "[API key removed]") if key and len(key) >= MIN_SECRET else text


class Deadline:
    """One request's end (a monotonic time): every connection it opens gets a socket timeout no longer than
    what is left, and is shut down when the end comes, so a server that trickles bytes (each read returns
    in time, the answer never ends) is cut off too. `expired` says whether it was."""

    def __init__(self, end: float):
        self.end, self.expired, self._timers = end, False, []

    def left(self) -> float:
        return self.end - time.monotonic()

    def watch(self, sock) -> None:
        def cut():
            self.expired = True
            try:
                sock.shutdown(socket.SHUT_RDWR)  # a blocked read returns at once
            except OSError:
                pass

        t = threading.Timer(max(self.left(), 0.0), cut)
        t.daemon = True
        t.start()
        self._timers.append(t)

    def cancel(self) -> None:
        for t in self._timers:
            t.cancel()

    def opener(self):
        deadline = self

        def connection(base):
            class Conn(base):
                def connect(self):
                    self.timeout = max(min(self.timeout, deadline.left()), 0.001)
                    super().connect()
                    deadline.watch(self.sock)  # the socket itself: urllib drops the connection's hold on it

            return Conn

        class HTTP(urllib.request.HTTPHandler):
            def http_open(self, req):
                return self.do_open(connection(http.client.HTTPConnection), req)

        class HTTPS(urllib.request.HTTPSHandler):
            def https_open(self, req):
                return self.do_open(connection(http.client.HTTPSConnection), req, context=self._context)

        return urllib.request.build_opener(HTTP, HTTPS, NoRedirect)


class NoRedirect(urllib.request.HTTPRedirectHandler):
    """A 3xx comes back as the HTTPError it is (`redirect_target` reads where it pointed), never followed."""

    def redirect_request(self, req, fp, code, msg, headers, newurl):
        return None


def redirect_target(e: urllib.error.HTTPError) -> str | None:
    """Where a 3xx answer pointed (its Location header), without any user:password@ in it."""
    if not 300 <= e.code < 400 or e.headers is None:
        return None
    location = e.headers.get("Location")
    return without_userinfo(location) if location else None


def without_userinfo(url: str) -> str:
    """`url` with any `user:password@` taken out of its host part (after `//`, or at the start without one);
    up to the last `@` before the path, so a password holding `@` goes whole."""
    return _USERINFO.sub(lambda m: "//" if m.group(0).startswith("//") else "", url)


def has_userinfo(url: str) -> bool:
    return bool(_USERINFO.search(url))


_USERINFO = re.compile(r"//[^/?#]*@|^\s*[^/?#:]*:[^/?#]*@|^\s*[^/?#]*@(?!.*//)")


# A 500 whose reason says the request itself is wrong (`--server vllm` against llama.cpp: `top_k -1`
# rejected) fails the same way on every retry: it fails at once, quoting the reason.
_INVALID = re.compile(
    r"invalid|must be|not supported|unsupported|unrecogni[sz]ed|unknown (?:field|parameter|argument|key"
    r"|option)|not permitted|not allowed|out of range|bad request|validation|cannot be|failed to parse"
    r"|parse error|json\.exception|type must be|expected (?:a|an|one)\b"
    r"|illegal param|only one completion choice",  # llama.cpp's answer to `n` != 1
    re.IGNORECASE,
)


def says_invalid(reason: str) -> bool:
    return bool(_INVALID.search(reason or ""))


def error_body(e: urllib.error.HTTPError) -> str:
    try:
        return e.read().decode("utf-8", errors="replace")
    except (OSError, http.client.HTTPException):
        return ""


def error_reason(body: str) -> str:
    """The server's own words from an error body, on one line: OpenAI-style `{"error": {"message": ...}}`
    (vLLM, SGLang, llama.cpp, OpenAI), `{"detail": ...}` (FastAPI validation), `{"message": ...}`, else the text."""
    try:
        obj = json.loads(body)
    except ValueError:
        obj = None
    msg = None
    if isinstance(obj, dict):
        err = obj.get("error")
        msg = err.get("message") if isinstance(err, dict) else err if isinstance(err, str) else None
        if msg is None:
            msg = obj.get("detail", obj.get("message"))
        if isinstance(msg, list):  # FastAPI / pydantic: [{"loc": [...], "msg": ...}, ...]
            msg = "; ".join(
                f"{'.'.join(map(str, d.get('loc', [])))}: {d.get('msg')}" if isinstance(d, dict) else str(d)
                for d in msg[:3]
            )
    text = " ".join(str(msg if msg is not None else body).split())
    return text if len(text) <= 300 else text[:297] + "..."
