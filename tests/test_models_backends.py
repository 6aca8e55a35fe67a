"""Text-generation backends: registry, fake, cache, OpenAI-compatible HTTP, local HF causal LM."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from navcot_cli.errors import NavcotError
from navcot_cli.models import get_backend
from navcot_cli.models.base import cut_at_stop
from navcot_cli.models.cache import CachingBackend, request_key
from navcot_cli.models.fake import FakeBackend


def test_registry_is_lazy_and_rejects_unknown_names():
    code = "import sys, navcot_cli.models as m; m.get_backend('fake'); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    with pytest.raises(NavcotError, match="unknown backend 'nope'"):
        get_backend("nope")


def test_cut_at_stop_takes_earliest():
    assert cut_at_stop("a, b\nc. d", ["\n", "."]) == "a, b"
    assert cut_at_stop("abc", None) == "abc"
    assert cut_at_stop("abc", ["zz"]) == "abc"


def test_fake_is_deterministic_and_honours_responses():
    a, b = FakeBackend(), FakeBackend()
    assert a.generate(["p1", "p2"], 8) == b.generate(["p1", "p2"], 8)
    assert a.generate(["p1"], 8) != a.generate(["p2"], 8)
    f = FakeBackend(responses={"kitchen": "kitchen, fridge\nmore"})
    assert f.generate(["go to the kitchen"], 10, stop=["\n"]) == ["kitchen, fridge"]
    assert f.generate(["x"], 3)[0].count(" ") == 2  # max_new_tokens words


def test_cache_hit_builds_no_model(tmp_path):
    built = []

    def factory():
        built.append(1)
        return FakeBackend()

    path = tmp_path / "cache.jsonl"
    c1 = CachingBackend(factory, "fake", path)
    first = c1.generate(["a", "b", "a"], 5, ["\n"])
    assert first[0] == first[2] and len(built) == 1 and c1.misses == 2
    c1.close()
    assert len(path.read_text().splitlines()) == 2  # the duplicate asked once
    c2 = CachingBackend(factory, "fake", path)
    assert c2.generate(["b", "a"], 5, ["\n"]) == [first[1], first[0]]
    assert not c2.loaded and len(built) == 1 and c2.hits == 2
    # a different request (other stop list) is a miss
    c2.generate(["a"], 5, None)
    assert c2.loaded and len(built) == 2
    assert request_key("m", "a", 5, None) != request_key("m", "a", 5, ["\n"])


# ------------------------------------------------------------------ OpenAI-compatible server


class _Handler(BaseHTTPRequestHandler):
    fail_first = 0
    seen: list = []

    def log_message(self, *a):
        pass

    def do_POST(self):
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        type(self).seen.append((self.path, self.headers.get("Authorization"), body))
        if type(self).fail_first > 0:
            type(self).fail_first -= 1
            self.send_response(503)
            self.end_headers()
            return
        if body.get("model") == "bad":
            self.send_response(400)
            self.end_headers()
            self.wfile.write(b'{"error": "no such model"}')
            return
        if self.path.endswith("/chat/completions"):
            text = "echo: " + body["messages"][0]["content"] + "\nsecond line"
            resp = {"choices": [{"message": {"role": "assistant", "content": text}}]}
        else:
            resp = {"choices": [{"text": "completed " + body["prompt"] + "\nmore"}]}
        data = json.dumps(resp).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)


@pytest.fixture()
def server():
    _Handler.seen, _Handler.fail_first = [], 0
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}/v1"
    srv.shutdown()
    srv.server_close()


def test_openai_chat_and_completions(server, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    chat = get_backend("openai", base_url=server, model="m")
    assert chat.generate(["hi", "yo"], 16, stop=["\n"]) == ["echo: hi", "echo: yo"]
    path, auth, body = _Handler.seen[0]
    assert path == "/v1/chat/completions" and auth == "Bearer sk-test"
    assert body["stop"] == ["\n"] and body["max_tokens"] == 16 and body["temperature"] == 0
    comp = get_backend("openai", base_url=server + "/", model="m", chat=False)
    assert comp.generate(["x"], 4, stop=["\n"]) == ["completed x"]
    assert _Handler.seen[-1][0] == "/v1/completions"


def test_openai_retries_server_errors_and_reports_client_errors(server):
    _Handler.fail_first = 2
    lm = get_backend("openai", base_url=server, model="m", retries=3)
    assert lm.generate(["a"], 4) == ["echo: a\nsecond line"]
    assert len(_Handler.seen) == 3
    with pytest.raises(NavcotError, match="HTTP 400"):
        get_backend("openai", base_url=server, model="bad").generate(["a"], 4)
    _Handler.fail_first = 5
    with pytest.raises(NavcotError, match="no answer after 2 tries"):
        get_backend("openai", base_url=server, model="m", retries=2).generate(["a"], 4)


def test_openai_unreachable_server_is_a_clean_error():
    lm = get_backend("openai", base_url="http://127.0.0.1:9", model="m", retries=1, timeout=2)
    with pytest.raises(NavcotError, match="no answer"):
        lm.generate(["a"], 4)


# ------------------------------------------------------------------ local transformers LM


def test_hf_local_batched_left_padding_equals_one_by_one(tmp_path):
    from navcot_cli.models.tiny import make_tiny_llama

    texts = ["walk to the kitchen and stop", "turn left at the door", "go up the stairs"] * 20
    path = make_tiny_llama(tmp_path / "llama", texts, vocab_size=128, hidden_size=32, num_layers=1, seed=0)
    lm = get_backend("hf", model_path=path, batch_size=3)
    prompts = ["walk to", "turn left at the door and then", "go"]  # different lengths -> padding
    batched = lm.generate(prompts, max_new_tokens=6)
    single = [lm.generate([p], max_new_tokens=6)[0] for p in prompts]
    assert batched == single
    assert all(isinstance(t, str) for t in batched) and any(batched)
    with pytest.raises(NavcotError, match="no config.json"):
        get_backend("hf", model_path=tmp_path)
