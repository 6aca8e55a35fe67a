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
from navcot_cli.models.backends.cache import CachingBackend, request_key
from navcot_cli.models.backends.fake import FakeBackend
from navcot_cli.models.base import cut_at_stop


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


def texts(gens):
    return [g.text for g in gens]


def test_fake_is_deterministic_and_honours_responses():
    a, b = FakeBackend(), FakeBackend()
    assert a.generate(["p1", "p2"], 8) == b.generate(["p1", "p2"], 8)
    assert a.generate(["p1"], 8) != a.generate(["p2"], 8)
    f = FakeBackend(responses={"kitchen": "kitchen, fridge\nmore"})
    assert texts(f.generate(["go to the kitchen"], 10, stop=["\n"])) == ["kitchen, fridge"]
    assert f.generate(["x"], 3)[0].text.count(" ") == 2  # max_new_tokens words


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

    def do_GET(self):  # /v1/models: what the backend checks the model name against
        data = json.dumps({"data": [{"id": m, "owned_by": "vllm"} for m in ("m", "bad")]}).encode()
        self.send_response(200)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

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
    chat = get_backend("openai", base_url=server, model="m", api="chat")
    assert texts(chat.generate(["hi", "yo"], 16, stop=["\n"])) == ["echo: hi", "echo: yo"]
    path, auth, body = _Handler.seen[0]
    assert path == "/v1/chat/completions" and auth == "Bearer sk-test"
    assert body["stop"] == ["\n"] and body["max_tokens"] == 16 and body["temperature"] == 0
    comp = get_backend("openai", base_url=server + "/", model="m")  # completions by default
    assert texts(comp.generate(["x"], 4, stop=["\n"])) == ["completed x"]
    assert _Handler.seen[-1][0] == "/v1/completions"


def test_openai_retries_server_errors_and_reports_client_errors(server):
    _Handler.fail_first = 2
    lm = get_backend("openai", base_url=server, model="m", api="chat")
    assert texts(lm.generate(["a"], 4)) == ["echo: a\nsecond line"]
    assert len(_Handler.seen) == 3
    with pytest.raises(NavcotError, match="HTTP 400"):
        get_backend("openai", base_url=server, model="bad").generate(["a"], 4)
    _Handler.fail_first = 50
    with pytest.raises(NavcotError, match=r"no answer for \d+ s \(HTTP 503"):
        get_backend("openai", base_url=server, model="m", deadline=1).generate(["a"], 4)


def test_openai_unreachable_server_is_a_clean_error():
    with pytest.raises(NavcotError, match="no answer"):
        get_backend("openai", base_url="http://127.0.0.1:9", model="m", timeout=2, deadline=1)


# ------------------------------------------------------------------ local transformers LM


def test_hf_local_batched_left_padding_equals_one_by_one(tmp_path):
    from navcot_cli.models.weights.tiny import make_tiny_llama

    texts = ["walk to the kitchen and stop", "turn left at the door", "go up the stairs"] * 20
    path = make_tiny_llama(tmp_path / "llama", texts, vocab_size=128, hidden_size=32, num_layers=1, seed=0)
    lm = get_backend("hf", model_path=path, batch_size=3)
    prompts = ["walk to", "turn left at the door and then", "go"]  # different lengths -> padding
    batched = lm.generate(prompts, max_new_tokens=6)
    single = [lm.generate([p], max_new_tokens=6)[0] for p in prompts]
    assert batched == single
    assert all(isinstance(g.text, str) for g in batched) and any(g.text for g in batched)
    with pytest.raises(NavcotError, match="no config.json"):
        get_backend("hf", model_path=tmp_path)


# ------------------------------------------------------------------ our decoding loop and its prefix cache
@pytest.fixture(scope="module")
def llama(tmp_path_factory):
    from navcot_cli.models.weights.tiny import make_tiny_llama

    texts = [
        "Input: Instruction: walk to the kitchen and stop. Observation: [A. stop, B. go forward to <a door>]."
        " Output: Imagination: door. Filtered observation: B matches the imagination. Action: B."
    ] * 30
    # seed 3: with the SentencePiece tokenizer this random model's greedy text repeats itself enough for
    # prompt-lookup drafts to save a quarter of the forwards (seeds 0-2: 20-24%, below the test's bar)
    return make_tiny_llama(
        tmp_path_factory.mktemp("llama") / "m", texts, vocab_size=160, hidden_size=32, num_layers=2, seed=3
    )


def _reference_greedy(lm, prompts, n):
    """transformers' own generate(), one prompt at a time: the definition we must match."""
    import torch

    out = []
    for p in prompts:
        enc = lm.tok(p, return_tensors="pt")
        with torch.no_grad():
            ids = lm.model.generate(**enc, max_new_tokens=n, do_sample=False, pad_token_id=lm.tok.pad_token_id)
        new = ids[0, enc["input_ids"].shape[1] :].tolist()
        if lm.tok.eos_token_id in new:
            new = new[: new.index(lm.tok.eos_token_id)]
        out.append(lm.tok.decode(new, skip_special_tokens=True))
    return out


def test_our_greedy_loop_equals_transformers_generate_with_and_without_the_prefix_cache(llama):
    shared = "Input: Instruction: walk to the kitchen and stop. Observation: [A. stop, B. go forward to <a door>]. "
    prompts = [shared + tail for tail in ("Output:", "Output: Imagination:", "History: None. Output:")] + [
        "walk",
        "door",
    ]
    want = _reference_greedy(get_backend("hf", model_path=llama, prefix_cache_mb=0), prompts, 12)
    assert len(set(want)) > 1  # the prompts give different answers: the comparison can fail
    cold = get_backend("hf", model_path=llama, prefix_cache_mb=0)
    assert texts(cold.generate(prompts, 12)) == want and cold.store is None
    warm = get_backend("hf", model_path=llama, block=4)
    assert texts(warm.generate(prompts, 12)) == want  # first call: prefixes stored, nothing reused yet
    assert warm.store.hit_tokens == 0 and len(warm.store) > 0
    missed = warm.store.miss_tokens
    assert texts(warm.generate(prompts[::-1], 12)) == want[::-1]  # second call: prefixes reused
    assert warm.store.hit_tokens > 2 * (warm.store.miss_tokens - missed)


def test_block_store_matches_only_the_same_tokens_in_order_and_evicts_lru():
    import torch

    from navcot_cli.models.decoding.prefix_cache import BlockStore

    def kv():
        return torch.zeros(1, 2, 1, 2, 1)  # (layers, 2, heads, block, dim): 16 bytes

    s = BlockStore(block=2, capacity_mb=48 / 2**20)  # room for three blocks
    s.add([1, 2, 3, 4, 5], 0, [kv(), kv()])  # blocks (1,2) and (3,4); 5 is not a full block
    assert len(s.match([1, 2, 3, 4, 9])) == 2
    assert len(s.match([1, 2, 3, 9])) == 1
    assert len(s.match([3, 4, 1, 2])) == 0  # (3,4) is stored only after (1,2)
    s.add([7, 8, 1, 2], 0, [kv(), kv()])  # four blocks > capacity: the least recently used goes
    assert len(s) == 3 and s.bytes == 48
    assert len(s.match([1, 2, 3, 4])) == 0 or len(s.match([7, 8, 1, 2])) == 2


def test_rows_leave_the_batch_when_done(llama):
    """Rows that hit a stop string at different steps are not decoded further; the others are unaffected."""
    lm = get_backend("hf", model_path=llama)
    prompts = [
        "Input: Instruction: walk to the kitchen",
        "Output: Imagination:",
        "walk",
        "B. go forward",
        "Observation: [A. stop",
        "the imagination. Action:",
    ]
    alone = [lm.generate([p], 20, stop=["door", "B"])[0] for p in prompts]
    together = lm.generate(prompts, 20, stop=["door", "B"])
    assert together == alone
    assert len({len(g.text) for g in alone}) > 2  # they did stop at different points


def test_draft_tokens_change_the_number_of_forwards_not_the_answer(llama):
    """Prompt-lookup drafts are checked by the model: the text is greedy decoding's, in fewer forwards."""
    lm = get_backend("hf", model_path=llama, prefix_cache_mb=0)
    forwards = []
    orig = lm.model.forward
    lm.model.forward = lambda *a, **k: forwards.append(1) or orig(*a, **k)
    prompt = (
        "Input: Instruction: walk to the kitchen and stop. Observation: [A. stop, B. go forward to <a door>]."
        " Output: Imagination: door. Filtered observation: B matches the imagination. Action: B.\n"
    ) * 2
    prompts = [prompt + "Input: Instruction: walk", prompt + "Output:", "door"]
    want = _reference_greedy(lm, prompts, 40)
    forwards[:] = []
    lm.lookahead = 0
    assert texts(lm.generate(prompts, 40)) == want
    plain, forwards[:] = len(forwards), []
    lm.lookahead, lm.pool = 8, type(lm.pool)()
    assert texts(lm.generate(prompts, 40)) == want  # 40 tokens: the KV buffers grow past their first size
    assert plain >= 40 and len(forwards) < 0.75 * plain, (plain, len(forwards))  # one forward a token without
    assert texts(lm.generate(prompts, 40)) == want  # with the pool of earlier answers too


def test_ngram_pool_guesses_what_followed_and_forgets_the_least_recent():
    from navcot_cli.models.decoding.ngram_drafts import NgramPool

    pool = NgramPool(max_ngram=2, keep=12)
    pool.add([1, 2, 3, 4, 5])
    assert pool.lookup((2, 3), 2) == [4, 5] and pool.lookup((5,), 2) == []  # nothing followed 5
    pool.add([9, 2, 7])
    assert pool.lookup((2,), 1) == [7]  # the latest occurrence wins
    for k in range(10, 16):
        pool.add([1, 2, k, k + 100])  # (1, 2) is seen again and again; (3, 4) is not
    assert pool.lookup((1, 2), 1) == [15] and pool.lookup((3, 4), 1) == []
