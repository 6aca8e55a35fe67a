"""The HTTP backend's request bodies, flavour by flavour, against each server's documented fields.

No vLLM or SGLang runs here, so a stdlib stand-in (stand_ins.py) records what the backend sends and answers
like the flavour would (its `/v1/models` `owned_by`, completions with the stop string dropped). The
fields are the documented ones (models/flavours.py holds them; TGI's are tested in test_servers_tgi.py):
- vLLM >= 0.12 structured outputs: `{"structured_outputs": {"choice": [...]}}` ("guided_choice ->
  {"structured_outputs": {"choice": ...}}", https://docs.vllm.ai/en/latest/features/structured_outputs/);
  sampling: temperature, top_p, top_k (-1: all), min_p, repetition_penalty, presence/frequency_penalty,
  seed (vllm.SamplingParams, https://docs.vllm.ai/en/v0.8.3/api/inference_params.html).
- SGLang: `regex` and the same sampling names (https://docs.sglang.io/basic_usage/sampling_params.html).
- llama.cpp (llama-cpp-python's server, CreateCompletionRequest): `grammar` (GBNF), `repeat_penalty`,
  `top_k`, `min_p`, `mirostat_mode`; the real server is exercised in tests/test_servers.py.
- OpenAI: `logit_bias` (token id -> bias, https://platform.openai.com/docs/api-reference/completions/create).
"""

from __future__ import annotations

import json
import re
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from stand_ins import QuietJSONHandler  # the stand-in servers (tests/models/stand_ins.py; `stand_in` in conftest)

from navcot_cli.errors import NavcotError
from navcot_cli.models.backends.flavours import FLAVOURS
from navcot_cli.models.backends.openai_compat import OpenAIBackend, ServerUnavailable
from navcot_cli.models.spec import BackendSpec, build_backend


@pytest.mark.parametrize(
    "flavour, field", [("vllm", "structured_outputs"), ("sglang", "regex"), ("llamacpp", "grammar")]
)
def test_step_is_cot_then_a_letter_the_server_constrains(stand_in, flavour, field):
    srv = stand_in(owner={"llamacpp": "me"}.get(flavour, flavour))
    be = OpenAIBackend(srv.url)  # --server auto: read from owned_by
    assert be.server == flavour and be.constrains
    gens = be.generate(["Instruction: go.\nAnswer:"], 48, letters=[["A", "B", "C"]])
    assert gens[0].text == "Imagination: a door. Filtered observation: B fits. Action: B" and gens[0].constrained
    (r1, cot), (r2, letter) = srv.bodies
    assert r1 == r2 == "/v1/completions"
    assert cot["stop"] == ["Action:"] and cot["max_tokens"] == 48 and field not in cot
    assert letter["prompt"] == "Instruction: go.\nAnswer:Imagination: a door. Filtered observation: B fits. Action:"
    assert letter["max_tokens"] == 2 and "stop" not in letter
    for body in (cot, letter):  # greedy, every knob the flavour documents
        greedy = FLAVOURS[flavour].greedy
        assert {k: body[k] for k in greedy} == greedy and body["temperature"] == 0
    if flavour == "vllm":
        assert letter["structured_outputs"] == {"choice": [" A", " B", " C", "A", "B", "C"]}
        assert "guided_choice" not in letter  # removed in vLLM 0.12
        assert cot["repetition_penalty"] == 1.0 and cot["top_k"] == -1 and cot["min_p"] == 0
    elif flavour == "sglang":
        assert (
            letter["regex"] == " ?(A|B|C)"
            and re.fullmatch(letter["regex"], " C")
            and not re.fullmatch(letter["regex"], " D")
        )
        assert cot["repetition_penalty"] == 1.0
    else:  # llama.cpp applies repeat_penalty 1.1 and min_p 0.05 unless told
        assert letter["grammar"] == 'root ::= " "? ("A" | "B" | "C")'
        assert cot["repeat_penalty"] == 1.0 and cot["min_p"] == 0 and cot["top_k"] == 0 and cot["mirostat_mode"] == 0


def test_pick_letter_is_one_constrained_request(stand_in):
    srv = stand_in(owner="sglang")
    be = OpenAIBackend(srv.url, server="sglang")
    assert be.pick_letter(["x Action:", "y Action:"], [["A", "B"], ["A", "C"]]) == ["B", None]  # C offered, B came
    assert sorted(b["regex"] for _, b in srv.bodies) == [" ?(A|B)", " ?(A|C)"]  # concurrent: any order


def test_openai_logit_bias_on_letter_tokens():
    letter_constraint = FLAVOURS["openai"].letter
    assert letter_constraint(["A", "B"], {"A": [32], "B": [33, 426]}) == {
        "logit_bias": {"32": 100, "33": 100, "426": 100}
    }
    assert letter_constraint(["A"], None) == {}  # no token ids: not constrained (top logprobs, counted)


def test_openai_without_token_ids_reads_top_logprobs(stand_in):
    srv = stand_in(owner="openai", models=("gpt-x",))
    be = OpenAIBackend(srv.url, "gpt-x")
    assert be.server == "openai" and not be.constrains  # tiktoken does not know "gpt-x"
    be.generate(["p"], 16, letters=[["A", "B"]])
    ((_, body),) = srv.bodies
    assert body["temperature"] == 0 and "top_k" not in body and "repeat_penalty" not in body  # only OpenAI's own fields


@pytest.mark.parametrize(
    "owner, server, api, asked",
    [
        ("openai", "openai", "completions", {"logprobs": 5}),  # OpenAI's completions cap: 20 is refused
        ("openai", "openai", "chat", {"logprobs": True, "top_logprobs": 20}),
        ("m", "tgi", "completions", {}),  # TGI's completions give no logprobs: the greedy token is read
    ],
)
def test_an_unconstrained_letter_asks_for_what_the_route_gives(stand_in, owner, server, api, asked):
    srv = stand_in(owner=owner, models=("gpt-x",), cot=" C")
    be = OpenAIBackend(srv.url, "gpt-x", server=server, api=api)
    assert not be.constrains
    got = be.pick_letter(["x Action:"], [["A", "C"]])
    ((_, body),) = srv.bodies
    assert {k: body[k] for k in ("logprobs", "top_logprobs") if k in body} == asked
    assert got == ([None] if asked else ["C"])  # the stand-in sends no logprobs: none to rate from


def test_served_model_checked_against_v1_models(stand_in):
    srv = stand_in(models=("llama-7b", "qwen-7b"))
    with pytest.raises(NavcotError, match=r"model 'gpt-4' is not served \(served: llama-7b, qwen-7b\)"):
        OpenAIBackend(srv.url, "gpt-4")
    with pytest.raises(NavcotError, match="pick one with --served-model"):
        OpenAIBackend(srv.url)
    assert OpenAIBackend(srv.url, "qwen-7b").model == "qwen-7b"


def test_auto_refuses_an_unknown_server(stand_in):
    srv = stand_in(owner="acme")
    with pytest.raises(NavcotError, match="cannot tell which server.*--server"):
        OpenAIBackend(srv.url)
    assert OpenAIBackend(srv.url, server="vllm").server == "vllm"


def test_chat_system_prompt_and_prefill(stand_in):
    srv = stand_in(owner="vllm")
    be = OpenAIBackend(srv.url, api="chat", system_prompt="You navigate.")
    be.generate(["Instruction: go."], 32, letters=[["A", "B"]])
    (r1, cot), (r2, letter) = srv.bodies
    assert r1 == r2 == "/v1/chat/completions"
    assert cot["messages"] == [
        {"role": "system", "content": "You navigate."},
        {"role": "user", "content": "Instruction: go."},
    ]
    # the letter continues the assistant's own answer (vLLM: continue_final_message, no new turn)
    assert letter["messages"][-1]["role"] == "assistant" and letter["messages"][-1]["content"].endswith("Action:")
    assert letter["continue_final_message"] is True and letter["add_generation_prompt"] is False


def test_concurrency_is_honoured_and_order_kept(stand_in):
    srv = stand_in(owner="vllm", delay=0.1, cot="echo")
    out = OpenAIBackend(srv.url, concurrency=3).generate([f"p{i}" for i in range(9)], 8)
    assert srv.peak == 3 and [g.text for g in out] == ["echo"] * 9
    assert sorted(b["prompt"] for _, b in srv.bodies) == [f"p{i}" for i in range(9)]
    srv.peak = 0
    OpenAIBackend(srv.url, concurrency=1).generate(["a", "b"], 8)
    assert srv.peak == 1


def test_retries_5xx_then_succeeds_and_deadline_ends_with_one_line(stand_in):
    srv = stand_in(owner="vllm", fail_first=2)
    assert OpenAIBackend(srv.url).generate(["p"], 4)[0].text.startswith("Imagination")
    t0 = time.monotonic()
    with pytest.raises(
        ServerUnavailable, match=r"no answer for \d+ s \(cannot reach the server.*--server-timeout 1 s\)"
    ):
        OpenAIBackend("http://127.0.0.1:9/v1", deadline=1.0)
    assert time.monotonic() - t0 < 5


def test_key_only_in_the_header(stand_in, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-secret-123")
    srv = stand_in(owner="vllm")
    be = OpenAIBackend(srv.url)
    be.generate(["p"], 4)
    assert srv.auth == "Bearer sk-secret-123"
    assert "sk-secret" not in be.name and "sk-secret" not in json.dumps(srv.bodies)


def test_server_config_checks_options_before_connecting():
    for kw, msg in [
        ({"flavour": "acme"}, "--server 'acme'"),
        ({"api": "responses"}, "--api 'responses'"),
        ({"system_prompt": "x"}, "--system-prompt needs --api chat"),
        ({"concurrency": 0}, "--concurrency"),
        ({"server_timeout": 0}, "--server-timeout"),
        ({"base_url": "localhost:8000"}, "expected http://"),
    ]:
        with pytest.raises(NavcotError, match=re.escape(msg)):
            BackendSpec("openai", **{"base_url": "http://127.0.0.1:9/v1", **kw})


class Trickle:
    """A server on a free 127.0.0.1 port that answers every request one byte at a time, `gap` seconds apart:
    in the headers (`where="headers"`) or in a long body (`where="body"`), or says nothing (`where="silent"`).
    Each answer is at most `limit` bytes (or `limit * gap` seconds of silence), so the server stops by itself."""

    def __init__(self, where="body", gap=0.05, limit=400):
        class H(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def _trickle(self, data: bytes):
                for b in data[:limit]:
                    try:
                        self.wfile.write(bytes([b]))
                        self.wfile.flush()
                    except OSError:  # the client hung up
                        return
                    time.sleep(gap)

            def do_GET(self):
                if where == "silent":
                    for _ in range(limit):
                        time.sleep(gap)
                        if self.rfile.closed:
                            return
                    return
                body = json.dumps(
                    {"object": "list", "data": [{"id": "m", "owned_by": "vllm", "pad": "x" * 1000}]}
                ).encode()
                head = (
                    f"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n".encode()
                )
                if where == "headers":
                    self._trickle(head + body)
                else:
                    self.wfile.write(head)
                    self.wfile.flush()
                    self._trickle(body)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
        self.httpd.daemon_threads = True
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.mark.parametrize("where", ["body", "headers", "silent"])
def test_one_deadline_per_request_also_for_a_server_that_trickles(where):
    """--server-timeout bounds the whole request: the 120 s a try may take does not override it, and a
    server whose every read returns in time but whose answer never ends is cut off at the deadline."""
    srv = Trickle(where)
    try:
        t0 = time.monotonic()
        with pytest.raises(ServerUnavailable, match=r"--server-timeout 1\.5 s"):
            OpenAIBackend(srv.url, timeout=120.0, deadline=1.5)
        assert time.monotonic() - t0 < 4
    finally:
        srv.close()


def test_a_try_shorter_than_the_deadline_is_retried():
    from navcot_cli.models.backends.openai_compat import post_json

    srv = Trickle("body", gap=0.05)
    try:
        t0 = time.monotonic()
        with pytest.raises(ServerUnavailable, match=r"no answer for \d+ s \(no complete answer in time"):
            post_json(srv.url + "/models", None, timeout=0.5, deadline=2.0, method="GET")
        assert 1.5 < time.monotonic() - t0 < 4
    finally:
        srv.close()


class Refuses:
    """Answers /v1/models as `owner` (with `extra` fields), every POST with `code` and `body`."""

    def __init__(self, code=500, body=None, owner="llamacpp", extra=None, host="127.0.0.1"):
        self.posts = 0
        outer = self

        class H(QuietJSONHandler):
            def do_GET(self):
                entry = {
                    "id": "m",
                    "object": "model",
                    "owned_by": owner,
                    "created": int(time.time() * 1000),
                    **(extra or {}),
                }
                self._send(200, {"object": "list", "data": [entry]})

            def do_POST(self):
                self.rfile.read(int(self.headers["Content-Length"]))
                outer.posts += 1
                self._send(code, body if body is not None else {"choices": [{"text": " B", "finish_reason": "stop"}]})

        self.httpd = ThreadingHTTPServer((host, 0), H)
        self.httpd.daemon_threads = True
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        self.port = self.httpd.server_address[1]
        self.url = f"http://127.0.0.1:{self.port}/v1"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.mark.parametrize(
    "code, body, said",
    [
        (
            500,
            {
                "error": {
                    "code": 500,
                    "message": "top_k must be >= 0, got -1 (key sk-secret-123)",
                    "type": "server_error",
                }
            },
            "HTTP 500: top_k must be >= 0, got -1 (key [API key removed])",
        ),
        (
            400,
            {"error": {"message": "Unknown parameter: 'structured_outputs'", "type": "invalid_request_error"}},
            "HTTP 400: Unknown parameter: 'structured_outputs'",
        ),
        (
            422,
            {"detail": [{"loc": ["body", "top_k"], "msg": "Input should be greater than or equal to 0"}]},
            "HTTP 422: body.top_k: Input should be greater than or equal to 0",
        ),
    ],
)
def test_a_request_the_server_calls_invalid_fails_at_once_quoting_why(code, body, said, monkeypatch):
    """Issue 20: `--server vllm` against llama.cpp (top_k -1 rejected with HTTP 500) was retried for the whole
    --server-timeout (603 s at the default) and the error hid the server's reason."""
    monkeypatch.setenv("OPENAI_API_KEY", "sk-secret-123")
    srv = Refuses(code, body)
    try:
        be = OpenAIBackend(srv.url, server="vllm", deadline=60.0)
        t0 = time.monotonic()
        with pytest.raises(NavcotError) as e:
            be.generate(["p"], 4)
        assert time.monotonic() - t0 < 3 and srv.posts == 1 and not isinstance(e.value, ServerUnavailable)
        assert said in str(e.value) and "sk-secret" not in str(e.value), str(e.value)
    finally:
        srv.close()


def test_a_transient_5xx_is_retried_and_its_reason_shown_at_the_end():
    srv = Refuses(503, {"error": {"message": "Loading model", "type": "unavailable_error"}})
    try:
        with pytest.raises(ServerUnavailable, match=r"HTTP 503: Loading model; --server-timeout 1 s"):
            OpenAIBackend(srv.url, server="llamacpp", deadline=1.0).generate(["p"], 4)
        assert srv.posts > 1
    finally:
        srv.close()


def test_a_closed_port_fails_in_seconds_naming_the_url(monkeypatch):
    """Issue 20: nothing listening was retried for the whole default --server-timeout (300 s); a server that
    has never answered is waited for STARTUP_S (5 s) unless --server-timeout is given."""
    import navcot_cli.models.backends.openai_compat as oc

    monkeypatch.setattr(oc, "STARTUP_S", 1.0)
    cfg = BackendSpec("openai", base_url="http://127.0.0.1:9/v1")
    assert cfg.deadline == 300.0 and cfg.startup == 1.0
    t0 = time.monotonic()
    with pytest.raises(
        ServerUnavailable, match=r"http://127\.0\.0\.1:9/v1/models: nothing answers there \(cannot reach"
    ):
        build_backend(cfg).load()
    assert time.monotonic() - t0 < 3
    assert BackendSpec("openai", base_url="http://127.0.0.1:9/v1", server_timeout=60).startup == 60  # the user's


def test_a_huge_answer_is_cut_off_and_named_the_servers(monkeypatch):
    """Issue 39: a 300 MB answer was read whole (1.9 GB at the peak) and then blamed on the request."""
    import navcot_cli.models.backends.openai_compat as oc

    monkeypatch.setattr(oc, "MAX_ANSWER_MB", 0.01)  # 10 kB here stands for the 64 MB cap
    srv = Refuses(200, {"choices": [{"text": " B" * 20_000, "finish_reason": "stop"}]})
    try:
        with pytest.raises(NavcotError, match=r"/completions: the server's answer is over 0.01 MB"):
            OpenAIBackend(srv.url, server="llamacpp").generate(["p"], 4)
        assert srv.posts == 1  # not retried: it will not get smaller
    finally:
        srv.close()


def test_a_port_that_never_answers_fails_within_the_startup_window(monkeypatch):
    """Issue 39: a port that accepts connections and never answers /v1/models held the first try for its whole
    timeout (129 s), then said no server had started there; now it is the startup window, and says what it saw."""
    import socket

    import navcot_cli.models.backends.openai_compat as oc

    monkeypatch.setattr(oc, "STARTUP_S", 1.0)
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(8)  # the kernel accepts the connections; nobody ever reads or answers
    try:
        cfg = BackendSpec("openai", base_url=f"http://127.0.0.1:{silent.getsockname()[1]}/v1")
        t0 = time.monotonic()
        with pytest.raises(ServerUnavailable, match=r"takes the connection there but sent no answer within 1 s"):
            build_backend(cfg).load()
        assert time.monotonic() - t0 < 4
    finally:
        silent.close()


def test_the_fingerprint_names_what_is_served_not_the_address(capsys):
    """Issue 20: `localhost` instead of `127.0.0.1` refused the resume (base_url in the fingerprint), while
    a server whose model changed under the same URL and name was resumed. `created` (the request's time on
    vLLM, SGLang and llama.cpp) is not part of it."""
    srv = Refuses(200, owner="vllm", extra={"root": "/models/llama-7b", "max_model_len": 4096}, host="0.0.0.0")
    other = Refuses(200, owner="vllm", extra={"root": "/models/llama-13b", "max_model_len": 4096})
    try:
        a = OpenAIBackend(srv.url)
        assert (
            f"--server auto: {srv.url} is vllm (owned_by 'vllm')" in capsys.readouterr().err
        )  # said, once per connect
        b = OpenAIBackend(f"http://localhost:{srv.port}/v1", server="vllm")
        assert a.settings == b.settings and "base_url" not in a.settings and a.settings["server"] == "vllm"
        assert a.settings["served"] == {
            "id": "m",
            "object": "model",
            "owned_by": "vllm",
            "root": "/models/llama-7b",
            "max_model_len": 4096,
        }
        assert OpenAIBackend(other.url).settings != a.settings
    finally:
        srv.close()
        other.close()


def test_a_resume_against_a_server_whose_model_changed_is_refused(tmp_path):
    """Issue 20: same URL, same served name, other weights: the records of both models were mixed, exit 0."""
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.navigation.loop import run_rollout
    from navcot_cli.navigation.rollout import RolloutConfig

    def backend_at(url):
        return build_backend(BackendSpec("openai", base_url=url))

    world = tmp_path / "world"
    make_synthetic_world(world, scans=3, train_paths=3, val_paths=3)
    cfg = RolloutConfig(split="val_unseen", limit=1, max_moves=2)
    first = Refuses(200, owner="vllm", extra={"root": "/models/a"})
    try:
        srv = f"http://localhost:{first.port}/v1"
        run_rollout(world, tmp_path / "p.json", cfg, backend_at(srv))
        srv = first.url  # the same server at another spelling resumes
        run_rollout(
            world,
            tmp_path / "p.json",
            RolloutConfig(split="val_unseen", limit=2, max_moves=2),
            backend_at(srv),
        )
    finally:
        first.close()
    second = Refuses(200, owner="vllm", extra={"root": "/models/b"})
    try:
        srv = second.url
        with pytest.raises(
            NavcotError, match=r"made with other settings .*: served.root is \"/models/b\" now, was \"/models/a\""
        ):
            run_rollout(world, tmp_path / "p.json", cfg, backend_at(srv))
    finally:
        second.close()


def test_the_flavour_auto_found_is_shown(navcot, tmp_path):
    """Issue 20: the flavour `--server auto` detected was never shown: on stderr, in --json, in the run card."""
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.files.fingerprint import card_path

    world = tmp_path / "world"
    make_synthetic_world(world, scans=3, train_paths=3, val_paths=3)
    srv = Refuses(200, owner="sglang")
    try:
        r = navcot(
            "rollout",
            "--data-dir",
            world,
            "--split",
            "val_unseen",
            "--backend",
            "openai",
            "--base-url",
            srv.url,
            "--limit",
            "1",
            "--max-moves",
            "2",
            "--out",
            tmp_path / "p.json",
            "--json",
            "--quiet",
        )
    finally:
        srv.close()
    assert r.code == 0, r.err
    assert f"navcot: --server auto: {srv.url} is sglang (owned_by 'sglang')" in r.err
    summary = json.loads(r.out)
    assert summary["server"] == "sglang" and summary["server_detected"] is True
    card = json.loads(card_path(tmp_path / "p.json.episodes.jsonl").read_text())
    assert card["settings"]["server"] == "sglang" and "base_url" not in card["settings"]


def test_a_null_text_is_one_line_naming_the_server():
    """A server answering `text: null` (or chat `content: null`) ended every decision as fallback_stop with exit
    0; it is no answer to score, and one line says which server and route gave it."""

    class NullText(QuietJSONHandler):
        def do_GET(self):
            self._send(200, {"object": "list", "data": [{"id": "m", "object": "model", "owned_by": "vllm"}]})

        def do_POST(self):
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            chat = self.path.endswith("/chat/completions")
            choice = {"message": {"role": "assistant", "content": None}} if chat else {"text": None}
            finish = "length" if body.get("max_tokens") == 7 else "stop"  # a reasoning parser out of tokens
            self._send(200, {"choices": [{**choice, "finish_reason": finish}]})

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), NullText)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{httpd.server_address[1]}/v1"
    try:
        for api, field in (("completions", "text null"), ("chat", "message.content null")):
            be = OpenAIBackend(url, api=api)
            with pytest.raises(NavcotError) as e:
                be.generate(["Instruction: go.\nAnswer:"], 48, letters=[["A", "B"]])
            assert field in str(e.value) and url in str(e.value) and "\n" not in str(e.value), str(e.value)
            route, body = be.request_body("Instruction: go.\nAnswer:", 7)
            assert be.answer_text(route, body)[:2] == ("", "length")  # no text yet, not a broken server
    finally:
        httpd.shutdown()
        httpd.server_close()
