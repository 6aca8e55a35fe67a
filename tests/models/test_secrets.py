"""A server that echoes the API key, in a 401 and in an answer: the key appears nowhere."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

KEY = "sk-test-0123456789abcdefSECRET"


class _Echo(BaseHTTPRequestHandler):
    status = 401

    def log_message(self, *a):
        pass

    def do_GET(self):  # /v1/models, which the backend asks first: a 401, or gpt-x served by "openai"
        if type(self).status == 401:
            return self._answer()
        data = json.dumps({"data": [{"id": "gpt-x", "object": "model", "owned_by": "openai"}]}).encode()
        self.send_response(200)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_POST(self):
        self.rfile.read(int(self.headers["Content-Length"]))
        self._answer()

    def _answer(self):
        key = self.headers.get("Authorization", "").removeprefix("Bearer ")
        if type(self).status == 401:  # what OpenAI answers to a wrong key, with the key quoted
            body = {
                "error": {
                    "message": f"Incorrect API key provided: {key}. You can find your API key at ...",
                    "type": "invalid_request_error",
                    "code": "invalid_api_key",
                }
            }
        else:  # a (misbehaving) server whose answer contains the key
            body = {"choices": [{"message": {"role": "assistant", "content": f"kitchen, {key}, stairs"}}]}
        data = json.dumps(body).encode()
        self.send_response(type(self).status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)


@pytest.fixture()
def server():
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _Echo)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{srv.server_address[1]}/v1"
    srv.shutdown()


def _everything_written(folder):
    return b"".join(p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file())


@pytest.mark.parametrize("status", [401, 200])
def test_the_key_appears_nowhere(server, synth_world, tmp_path, status):
    _Echo.status = status
    out = tmp_path / "run" / "landmarks.jsonl"
    out.parent.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "NAVCOT_DEBUG"} | {"OPENAI_API_KEY": KEY}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "navcot_cli",
            "extract-landmarks",
            "--backend",
            "openai",
            "--base-url",
            server,
            "--served-model",
            "gpt-x",
            "--split",
            "val_unseen",
            "--limit",
            "2",
            "--data-dir",
            str(synth_world),
            "--out",
            str(out),
            "--quiet",
            "--json",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert KEY.lower() not in (r.stdout + r.stderr).lower()
    assert KEY.lower().encode() not in _everything_written(tmp_path).lower()  # outputs, caches, run cards
    if status == 401:
        assert r.returncode == 1 and "HTTP 401" in r.stderr and "[API key removed]" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
    else:
        assert r.returncode == 0, r.stderr
        assert "[api key removed]" in out.read_text().lower()  # the stage lowercases landmarks


@pytest.fixture(scope="module")
def synth_world(tmp_path_factory):
    from navcot_cli.datasets.synthetic import make_synthetic_world

    d = tmp_path_factory.mktemp("world")
    make_synthetic_world(d, seed=1)
    return d


class _EchoCompletions(_Echo):
    """/completions (rollout): a 401 quoting the key, or answers and top logprobs that contain it."""

    def do_POST(self):
        if type(self).status == 401:
            return super().do_POST()
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        key = self.headers.get("Authorization", "").removeprefix("Bearer ")
        if body.get("logprobs"):
            resp = {"choices": [{"text": "A", "logprobs": {"top_logprobs": [{" A": -0.1, key: -0.2}]}}]}
        else:
            resp = {"choices": [{"text": f" Imagination: the {key} room. Filtered observation: none. Action: A."}]}
        data = json.dumps(resp).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)


@pytest.mark.parametrize("status", [401, 200])
def test_rollout_the_key_appears_nowhere(synth_world, tmp_path, status):
    _EchoCompletions.status = status
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _EchoCompletions)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        out = tmp_path / "run" / "preds.json"
        env = {k: v for k, v in os.environ.items() if k != "NAVCOT_DEBUG"} | {"OPENAI_API_KEY": KEY}
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "navcot_cli",
                "rollout",
                "--backend",
                "openai",
                "--base-url",
                f"http://127.0.0.1:{srv.server_address[1]}/v1",
                "--served-model",
                "gpt-x",
                "--split",
                "val_unseen",
                "--limit",
                "2",
                "--max-moves",
                "2",
                "--data-dir",
                str(synth_world),
                "--out",
                str(out),
                "--reasoning",
                str(tmp_path / "run" / "steps.jsonl"),
                "--quiet",
                "--json",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
    finally:
        srv.shutdown()
    assert KEY.lower() not in (r.stdout + r.stderr).lower()
    assert KEY.lower().encode() not in _everything_written(tmp_path).lower()  # predictions, steps, work file, run card
    if status == 401:
        assert r.returncode == 1 and "HTTP 401" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    else:
        assert r.returncode == 0, r.stderr
        assert "[API key removed]" in (tmp_path / "run" / "steps.jsonl").read_text()
        assert (tmp_path / "run" / "preds.json.episodes.jsonl.run.json").exists()


class _Recorder(BaseHTTPRequestHandler):
    """Another origin: records the Authorization header of whatever reaches it, answers as a server would."""

    seen: list[str] = []

    def log_message(self, *a):
        pass

    def do_GET(self):
        type(self).seen.append(self.headers.get("Authorization", ""))
        data = json.dumps({"data": [{"id": "gpt-x", "object": "model", "owned_by": "openai"}]}).encode()
        self.send_response(200)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    do_POST = do_GET


def _redirector(target: str):
    class _Redirect(BaseHTTPRequestHandler):
        def log_message(self, *a):
            pass

        def do_GET(self):  # /v1/models, the first request: 302 to the same path on another port
            self.send_response(302)
            self.send_header("Location", target + self.path)
            self.send_header("Content-Length", "0")
            self.end_headers()

        do_POST = do_GET

    return _Redirect


def _landmarks(base_url: str, world, out, env):
    return subprocess.run(
        [sys.executable, "-m", "navcot_cli", "extract-landmarks", "--backend", "openai", "--base-url", base_url,
         "--served-model", "gpt-x", "--split", "val_unseen", "--limit", "1", "--data-dir", str(world),
         "--out", str(out), "--quiet"],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip


def test_a_redirect_is_not_followed_and_the_key_never_reaches_another_origin(synth_world, tmp_path):
    # urllib follows a 302 and sends the Authorization header with it: to another port, another host
    other = ThreadingHTTPServer(("127.0.0.1", 0), _Recorder)
    _Recorder.seen = []
    first = ThreadingHTTPServer(("127.0.0.1", 0), _redirector(f"http://127.0.0.1:{other.server_address[1]}"))
    for srv in (other, first):
        threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        env = {k: v for k, v in os.environ.items() if k != "NAVCOT_DEBUG"} | {"OPENAI_API_KEY": KEY}
        r = _landmarks(f"http://127.0.0.1:{first.server_address[1]}/v1", synth_world, tmp_path / "l.jsonl", env)
    finally:
        first.shutdown()
        other.shutdown()
    assert _Recorder.seen == []  # nothing reached the other origin, with or without the key
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert "HTTP 302" in r.stderr and f"127.0.0.1:{other.server_address[1]}" in r.stderr, r.stderr
    assert "follows no redirect" in r.stderr and KEY not in r.stderr and not (tmp_path / "l.jsonl").exists()


@pytest.mark.parametrize("url", ["http://user:SECRET-PW@127.0.0.1:9/v1", "user:SECRET-PW@127.0.0.1:9/v1"])
def test_credentials_in_the_base_url_are_refused_and_never_printed(synth_world, tmp_path, url):
    env = {k: v for k, v in os.environ.items() if k != "NAVCOT_DEBUG"}
    r = _landmarks(url, synth_world, tmp_path / "l.jsonl", env)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "SECRET-PW" not in r.stdout + r.stderr, r.stderr
    assert ("holds credentials" if "://" in url else "expected http://HOST:PORT/v1") in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "l.jsonl").exists()
