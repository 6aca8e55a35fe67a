"""Any OpenAI-compatible server: vLLM, SGLang, llama.cpp's server, text-generation-inference, or OpenAI itself.

Standard library only (urllib). What differs from one server to the next is its entry in
`models.flavours` (`--server`); four things every request gets right:

- greedy on every server: `temperature 0` and every other sampling knob the flavour knows (`rollout
  --samples`: temperature, top_p and a seed per sample instead, and TFV's logprobs: `server_sampling`);
- the letter is constrained by the server itself: a NavCoT step is two requests, the chain of
  thought with `stop: ["Action:"]`, then "...Action:" continued under the flavour's own
  constraint (vLLM `structured_outputs.choice`, SGLang `regex`, llama.cpp a GBNF `grammar`, TGI a
  regex `response_format` on chat, OpenAI `logit_bias` on the letter tokens when tiktoken knows the
  model), so no step ends in a `fallback_stop` on a server that can constrain;
- the served model is checked against `/v1/models` at start (one line listing what is served),
  and `--server auto` reads who serves from the same answer (`owned_by`);
- a refused connection, a timeout, a 5xx or a 429 is retried with backoff until `deadline`
  seconds have passed (long enough to ride out a server restart), then `ServerUnavailable`; but a
  server that has never answered is waited for `startup` seconds only (a closed port fails in
  seconds), and a 4xx, or a 500 whose reason says the request is invalid, fails at once quoting it;
- the resume fingerprint names what the server says it serves (`/v1/models`: id, owned_by, root,
  max_model_len, meta, ...), not the address it was reached at (`localhost` = `127.0.0.1`).

`api="completions"` sends the prompt as text to continue; `api="chat"` one user message (after
an optional system prompt) that the server formats with its chat template; with `views` (a folder of
views, `--observations images|both`) that message is text and image parts (`server_images`), and a body
over `max_request_mb` is refused before it is sent. The key comes from
`api_key` or $OPENAI_API_KEY and goes only into the Authorization header, and only to --base-url's server:
a redirect is not followed (it fails in one line naming where it pointed). Every byte a server sends
back, answers and error bodies alike, has the key removed before anything reads it, so a server that
echoes it (a 401 "incorrect API key sk-...") cannot put it on stderr, in an output or in a cache.
Options are checked where they are given (`models.spec.BackendSpec`); this module takes them as they come.
"""

from __future__ import annotations

import http.client
import json
import os
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Sequence

from ...errors import NavcotError
from ...files.fingerprint import backend_settings
from ..base import LETTER_TOKEN, Generation, cut_at_stop, finish_text
from .flavours import FLAVOURS, Flavour, flavour_named, flavour_of
from .http_guards import Deadline, error_body, error_reason, redirect_target, says_invalid, scrub
from .server_images import MAX_REQUEST_MB, ImageParts, check_request_size
from .server_sampling import answer_logprobs, next_token_top, sampled_generate


class ServerUnavailable(NavcotError):
    """The server did not answer before the deadline (refused, timed out, 5xx, 429)."""


MAX_ANSWER_MB = 64.0  # an answer is a few tokens (with their logprobs) or the model list: far under this
STARTUP_S = 5.0  # how long a server that has never answered is waited for, unless --server-timeout says otherwise
_ANSWERED: set[str] = set()  # the servers (scheme://host:port) that have answered this process


def _origin(url: str) -> str:
    from urllib.parse import urlsplit

    u = urlsplit(url)
    return f"{u.scheme}://{u.netloc}"


def post_json(
    url: str,
    body: dict | None,
    key: str | None = None,
    timeout: float = 120.0,
    deadline: float = 300.0,
    method: str = "POST",
    startup: float | None = None,
) -> dict:
    """One JSON request; transient failures are retried with backoff. `deadline` seconds bound the whole
    request, retries and reading the answer included (each try also at most `timeout`). `startup`: while
    the server has never answered (nothing listens, no route), give up after this many seconds instead."""
    headers = {"Content-Type": "application/json"}
    if key:
        headers["Authorization"] = f"Bearer {key}"
    data = json.dumps(body).encode() if body is not None else None
    start, wait, last = time.monotonic(), 0.25, ""
    while True:
        req = urllib.request.Request(url, data=data, headers=headers, method=method)
        # a server that has never answered gets its startup window, per try too: a port that takes the
        # connection and never answers held one try for the whole --server-timeout (129 s, then "no server")
        new = startup is not None and startup < deadline and _origin(url) not in _ANSWERED
        attempt = Deadline(min(start + (startup if new else deadline), time.monotonic() + timeout))
        try:
            try:
                with attempt.opener().open(req, timeout=max(attempt.left(), 0.001)) as r:
                    raw = r.read(int(MAX_ANSWER_MB * 1e6) + 1)  # never a whole 300 MB answer in memory
                    if len(raw) > MAX_ANSWER_MB * 1e6:
                        raise NavcotError(
                            f"{url}: the server's answer is over {MAX_ANSWER_MB:g} MB (an answer is a few tokens): "
                            "is --base-url an OpenAI-compatible server?"
                        )
            finally:
                attempt.cancel()
            _ANSWERED.add(_origin(url))
            if attempt.expired:  # cut off mid-answer: what came is not the answer
                raise TimeoutError("timed out")
            raw = scrub(raw.decode("utf-8", errors="replace"), key)  # before anything reads it
            try:
                return json.loads(raw)
            except (json.JSONDecodeError, RecursionError):
                raise NavcotError(f"{url}: the server's answer is not JSON: {raw[:200]!r}") from None
        except urllib.error.HTTPError as e:
            _ANSWERED.add(_origin(url))
            target = redirect_target(e)
            if target is not None:
                raise NavcotError(
                    f"{url}: HTTP {e.code}: the server redirects to {scrub(target, key)}; navcot follows no "
                    "redirect (the API key goes to --base-url's server only): give that address as --base-url"
                ) from None
            why = error_reason(scrub(error_body(e), key))  # scrub first: a cut key is still a leak
            if (e.code < 500 and e.code != 429) or e.code in (501, 505) or (e.code == 500 and says_invalid(why)):
                raise NavcotError(f"{url}: HTTP {e.code}: {why or 'no reason given'}") from None  # will not fix itself
            last = f"HTTP {e.code}: {why[:160]}" if why else f"HTTP {e.code}"
        except (urllib.error.URLError, TimeoutError, ConnectionError, OSError, http.client.HTTPException) as e:
            last = (
                "no complete answer in time"
                if attempt.expired
                else scrub(f"cannot reach the server ({getattr(e, 'reason', e)})", key)
            )
        elapsed = time.monotonic() - start
        if startup is not None and startup < deadline and elapsed + wait >= startup and _origin(url) not in _ANSWERED:
            what = (
                f"something takes the connection there but sent no answer within {startup:g} s: is it an "
                "OpenAI-compatible server, still starting?"
                if last == "no complete answer in time"
                else f"{last}; no server started there within {startup:g} s: is it running at this address?"
            )
            raise ServerUnavailable(f"{url}: nothing answers there ({what} --server-timeout S waits longer)")
        if elapsed + wait >= deadline:
            raise ServerUnavailable(f"{url}: no answer for {elapsed:.0f} s ({last}; --server-timeout {deadline:g} s)")
        time.sleep(wait)
        wait = min(wait * 2, 5.0)


def _tiktoken_letter_ids(model: str) -> dict[str, list[int]] | None:
    """OpenAI's own models: the ids of "A", " A", ... from tiktoken, when it is installed and knows the model."""
    try:
        import tiktoken

        enc = tiktoken.encoding_for_model(model)
    except Exception:  # noqa: BLE001 - not installed, unknown model, no encodings offline
        return None
    out: dict[str, list[int]] = {}
    for L in (chr(c) for c in range(65, 91)):
        for s in (L, " " + L):
            ids = enc.encode(s)
            if len(ids) == 1:
                out.setdefault(L, []).append(ids[0])
    return out


def list_models(
    base_url: str, key: str | None, timeout: float, deadline: float, startup: float | None = None
) -> list[dict]:
    res = post_json(base_url + "/models", None, key, timeout, deadline, method="GET", startup=startup)
    data = res.get("data") if isinstance(res, dict) else None
    if not isinstance(data, list):
        raise NavcotError(f"{base_url}/models: unexpected answer {str(res)[:200]}")
    return data


# `/v1/models` fields that change from one answer to the next: vLLM, SGLang and llama.cpp put the time of the
# request in `created` (OpenAI the model's release), vLLM a fresh `permission` id
VOLATILE = {"created", "permission", "permissions"}


def served_identity(entry: dict, flavour: Flavour) -> dict:
    """What a server says about the model it serves (`/v1/models` entry), as it enters a fingerprint:
    id, owned_by, root, parent, max_model_len, llama.cpp's meta (n_params, size, ...), OpenAI's created."""
    keep = {k: v for k, v in entry.items() if k not in VOLATILE or (k == "created" and flavour.keeps_created)}
    return json.loads(json.dumps(keep, sort_keys=True, default=str))


class OpenAIBackend:
    """The backend protocol over HTTP; requests go out `concurrency` at a time, answers keep prompt order."""

    # arguments that change no answer (left out of resume fingerprints): the key, the pace, the patience, the cap
    NOT_DECIDING = frozenset({"api_key", "concurrency", "timeout", "deadline", "startup", "max_request_mb"})

    def __init__(
        self,
        base_url: str,
        model: str | None = None,
        api: str = "completions",
        server: str = "auto",
        system_prompt: str | None = None,
        api_key: str | None = None,
        concurrency: int = 8,
        timeout: float = 120.0,
        deadline: float = 300.0,
        top_logprobs: int = 20,
        startup: float | None = None,
        views: str | None = None,
        image_size: int = 224,
        max_request_mb: float = MAX_REQUEST_MB,
    ):
        asked = {k: v for k, v in locals().items() if k not in ("self", "base_url")}
        if views is None:  # a text run's fingerprint stays what it was before images
            asked = {k: v for k, v in asked.items() if k not in ("views", "image_size")}
        self.images, self.max_request_mb = ImageParts(views, image_size), max_request_mb
        self.base_url = base_url.rstrip("/")
        if not self.base_url.endswith("/v1"):
            self.base_url += "/v1"
        self.api, self.system_prompt, self.concurrency = api, system_prompt, concurrency
        self.timeout, self.deadline, self.top_logprobs = timeout, deadline, top_logprobs
        self.key = api_key if api_key is not None else os.environ.get("OPENAI_API_KEY", "")
        served = list_models(self.base_url, self.key, timeout, deadline, startup)
        self.model = model = self._served_model(model, [str(m.get("id")) for m in served])
        entry = next((m for m in served if str(m.get("id")) == model), {})
        self.flavour = flavour_named(server) if server != "auto" else self._detect(entry)
        self.server = server = self.flavour.name
        self.detected = asked["server"] == "auto"  # the flavour was read from owned_by, not given
        # what decides the answers, for resume fingerprints: what the server says it serves, the flavour and
        # the request settings -- not the address (the key, concurrency and deadlines never: NOT_DECIDING)
        self.settings = backend_settings(
            "openai",
            {**asked, "model": model, "server": server, "served": served_identity(entry, self.flavour)},
            self.NOT_DECIDING,
        )
        self._letter_ids = _tiktoken_letter_ids(model) if self.flavour.letter_needs_token_ids else None
        self.constrains = self.flavour.constrains(api, self._letter_ids)
        # what decides the answers (rollout fingerprints, cache keys); never the key
        self.name = f"openai:{self.base_url}:{model}:{server}:{api}" + (
            f":system={system_prompt}" if system_prompt else ""
        )
        if views is not None:
            self.name += f":images@{image_size}"

    def _served_model(self, model: str | None, ids: list[str]) -> str:
        """The model asked for, checked against what the server serves (None: the one it serves)."""
        if model is None:
            if len(ids) != 1:
                raise NavcotError(
                    f"{self.base_url}: serves {', '.join(ids) or 'nothing'}; pick one with --served-model"
                )
            return ids[0]
        if model not in ids:
            raise NavcotError(f"{self.base_url}: model {model!r} is not served (served: {', '.join(ids) or 'nothing'})")
        return model

    def _detect(self, entry: dict) -> Flavour:
        """--server auto: the flavour the served model's `owned_by` names, said on stderr."""
        owner = str(entry.get("owned_by", ""))
        found = flavour_of(owner, str(entry.get("id")))
        if found is None:
            raise NavcotError(
                f"{self.base_url}: cannot tell which server this is (owned_by {owner!r}); "
                f"pass --server {'|'.join(FLAVOURS)}"
            )
        print(
            f"navcot: --server auto: {self.base_url} is {found.name} (owned_by {owner!r}); --server {found.name} "
            "says so without asking",
            file=sys.stderr,
        )
        return found

    # ------------------------------------------------------------------ requests
    def map_requests(self, fn, items):
        from concurrent.futures import ThreadPoolExecutor

        if self.concurrency <= 1 or len(items) <= 1:
            return [fn(x) for x in items]
        with ThreadPoolExecutor(max_workers=self.concurrency) as pool:
            return list(pool.map(fn, items))  # order kept: results line up with prompts

    def request_body(
        self, prompt: str, max_tokens: int, stop: list[str] | None = None, extra: dict | None = None, prefill: str = ""
    ) -> tuple[str, dict]:
        """(route, body) of one greedy request; `prefill` continues the assistant's answer in chat."""
        body = {"model": self.model, "max_tokens": max_tokens, **self.flavour.greedy}
        if stop:
            body["stop"] = list(stop)[: self.flavour.max_stop]  # the rest is cut here (finish_text)
        if self.api == "completions":
            body["prompt"] = prompt + prefill
            route = "/completions"
        else:
            msgs = [{"role": "system", "content": self.system_prompt}] if self.system_prompt else []
            msgs.append({"role": "user", "content": self.images.content(prompt)})  # text, or text and images
            if prefill:  # the answer so far, continued (not a new turn)
                msgs.append({"role": "assistant", "content": prefill})
                body.update(self.flavour.continue_fields)
            body["messages"] = msgs
            route = "/chat/completions"
        body.update(extra or {})
        # before it is sent: a body over --max-request-mb is refused, naming the step (its views' viewpoint)
        check_request_size(self.base_url + route, body, self.max_request_mb, prompt, self.images.image_size)
        return route, body

    def answer_choices(self, route: str, body: dict, n: int = 1) -> list[tuple[str, str | None, dict]]:
        """(text, finish_reason, choice) of each of the answer's `n` choices, in their `index` order."""
        resp = post_json(self.base_url + route, body, self.key, self.timeout, self.deadline)
        try:
            choices = sorted(resp["choices"], key=lambda c: c.get("index", 0)) if n > 1 else resp["choices"][:1]
            if len(choices) != n:
                raise IndexError(n)
            texts = [c["text"] if route == "/completions" else c["message"]["content"] for c in choices]
        except (KeyError, IndexError, TypeError, AttributeError):
            raise NavcotError(f"{self.base_url}{route}: unexpected response {str(resp)[:200]}") from None
        cut = [t is None and c.get("finish_reason") == "length" for t, c in zip(texts, choices)]
        texts = ["" if c else t for t, c in zip(texts, cut)]  # a reasoning parser's thinking ran out of tokens
        if any(t is None for t in texts):  # read as "" it ended every decision as fallback_stop, exit 0
            field = "text" if route == "/completions" else "message.content"
            raise NavcotError(
                f"{self.base_url}{route}: the server answered no text ({field} null, finish_reason "
                f"{choices[texts.index(None)].get('finish_reason')!r}): not an answer to score; is the model "
                "served for this route (a reasoning parser that keeps the answer elsewhere?)"
            )
        return [(t, c.get("finish_reason"), c) for t, c in zip(texts, choices)]

    def answer_text(self, route: str, body: dict) -> tuple[str, str | None, dict]:
        return self.answer_choices(route, body)[0]

    def _letter(
        self, prompt: str, prefill: str, letters: Sequence[str], sampled: dict | None = None
    ) -> tuple[str | None, str]:
        """(letter, its text) the server itself constrains after `prompt + prefill` (ending in "Action:");
        `sampled`: drawn with these sampling fields instead of greedily."""
        extra = self.flavour.letter(letters, self._letter_ids)
        route, body = self.request_body(prompt, 2, extra={**extra, **sampled} if sampled else extra, prefill=prefill)
        text, _, _ = self.answer_text(route, body)
        m = LETTER_TOKEN.match(text)
        return (m.group(1), text[: m.end()]) if m and m.group(1) in letters else (None, text)

    def finish_step(self, prompt, letters, cot, finish, stop, sampled: dict | None = None) -> Generation:
        """A NavCoT step whose chain of thought came back as `cot` (asked to stop at "Action:"): the letter
        after it, asked under the server's constraint (`sampled`: drawn, not greedy)."""
        cot = cut_at_stop(cot, ["Action:"])  # servers drop the stop string; some keep it
        if finish not in self.flavour.stop_reasons or (stop and any(s in cot for s in stop)):
            return Generation(finish_text(cot, stop, letters))  # the budget ran out first: scored by the caller
        if cot and not cot[-1].isspace():  # ended (eos) before "Action:": add it as the caller's scoring does
            cot += " "
        L, text = self._letter(prompt, cot + "Action:", letters, sampled)
        return Generation(cot + "Action:" + text, constrained=True) if L else Generation(cot)

    # ------------------------------------------------------------------ the protocol
    def generate(self, prompts, max_new_tokens, stop=None, letters=None, sampling=None, seeds=None) -> list[Generation]:
        """Greedy continuations; with `sampling` and one seed per prompt, sampled ones (`server_sampling`)."""
        prompts = list(prompts)
        if sampling is not None:
            return sampled_generate(self, prompts, max_new_tokens, stop, letters, sampling, seeds)
        if letters is None or not self.constrains:

            def plain(p):
                route, body = self.request_body(p, max_new_tokens, stop)
                return Generation(finish_text(self.answer_text(route, body)[0], stop, letters))

            return self.map_requests(plain, prompts)

        def step(args):  # a NavCoT step: the chain of thought up to "Action:", then the letter
            p, ls = args
            route, body = self.request_body(p, max_new_tokens, ["Action:"] + list(stop or []))
            cot, finish, _ = self.answer_text(route, body)
            return self.finish_step(p, ls, cot, finish, stop)

        return self.map_requests(step, list(zip(prompts, letters)))

    def pick_letter(self, prefixes, letters) -> list[str | None]:
        if self.constrains:
            return self.map_requests(lambda a: self._letter(a[0], "", a[1])[0], list(zip(prefixes, letters)))

        # the server's cap on top logprobs (OpenAI's completions: 5), or None: this route has none
        fields = self.flavour.logprob_fields(self.api, self.top_logprobs)

        def top(args):  # no constraint: the best offered letter among one token's top logprobs
            prefix, ls = args
            route, body = self.request_body(prefix, 1, extra=fields or {})
            text, _, choice = self.answer_text(route, body)
            if fields is None:  # no logprobs on this route: the greedy token itself, if it is an offered letter
                m = LETTER_TOKEN.match(text)
                return m.group(1) if m and m.group(1) in ls else None
            best, best_lp = None, float("-inf")
            for tok, v in next_token_top(choice):
                m = LETTER_TOKEN.match(tok)
                if m and m.group(1) in ls and v > best_lp:
                    best, best_lp = m.group(1), v
            return best  # None: no offered letter among the top logprobs

        return self.map_requests(top, list(zip(prefixes, letters)))

    def answer_logprobs(self, prefixes, answers) -> list[list[float]]:
        """TFV: log P(each answer's first word | prefix) from the server's top logprobs (`server_sampling`)."""
        return answer_logprobs(self, list(prefixes), list(answers))
