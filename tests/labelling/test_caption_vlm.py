"""navcot caption with a vision-language model: tiny random Qwen2-VL (a chat template) and Idefics3 (none)
caption the synthetic world's rendered views; the file is BLIP's format, read by build-sft and rollout
--captions; a resume appends without duplicates and refuses another prompt; --backend openai sends each
view as a chat image_url part to a stand-in server; bad input is one line with nothing created."""

from __future__ import annotations

import base64
import io
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")

from tiny_vlm import VLM_FAMILIES  # noqa: E402

from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.labelling import captioners  # noqa: E402
from navcot_cli.labelling.caption import CaptionConfig, candidate_views, caption_views  # noqa: E402
from navcot_cli.records import Caption, read_records  # noqa: E402

# Qwen2-VL's own template, cut to one user turn of parts (the tiny tokenizer has no <|im_start|>: it is text)
QWEN_TEMPLATE = (
    "{% for m in messages %}<|im_start|>{{ m.role }}\n{% for c in m.content %}{% if c.type == 'image' %}"
    "<|vision_start|><|image_pad|><|vision_end|>{% else %}{{ c.text }}{% endif %}{% endfor %}<|im_end|>\n"
    "{% endfor %}{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)
TEXTS = ["a kitchen with a table", "a hallway with stairs", "a bedroom door", captioners.VLM_PROMPT]
CFG = CaptionConfig(only_candidate_views=True, max_new_tokens=5, batch_size=8, image_size=32, device="cpu", quiet=True)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Two scans of 3x3 viewpoints with their candidate views rendered (views/{scan}/{vp}/{view}.png)."""
    from navcot_cli.datasets.synthetic import make_synthetic_world

    out = tmp_path_factory.mktemp("vlm_caption") / "world"
    make_synthetic_world(out, scans=2, unseen_scans=1, rows=3, cols=3, train_paths=4, val_paths=2, views=True)
    return out


@pytest.fixture(scope="module")
def vlms(tmp_path_factory):
    """{family: model folder}: Qwen2-VL given a chat template, Idefics3 left without one."""
    from transformers import AutoProcessor

    root = tmp_path_factory.mktemp("vlms")
    qwen = VLM_FAMILIES["Qwen2-VL"](root / "qwen", TEXTS)
    processor = AutoProcessor.from_pretrained(qwen)
    processor.chat_template = QWEN_TEMPLATE
    processor.save_pretrained(qwen)
    return {"Qwen2-VL": qwen, "Idefics3": VLM_FAMILIES["Idefics3"](root / "idefics", TEXTS)}


def _keys(path):
    return [(r.scan, r.viewpoint, r.view) for _, r in read_records(path, Caption)]


@pytest.mark.parametrize("family", ["Qwen2-VL", "Idefics3"])
def test_a_vlm_captions_every_candidate_view_and_the_text_pipeline_reads_the_file(
    family, world, vlms, tmp_path, navcot
):
    out = tmp_path / "captions.jsonl"
    stats = caption_views(world / "views", vlms[family], out, CFG, data_dir=world)
    scans = sorted(p.name for p in (world / "views").iterdir())
    wanted = candidate_views(world, scans)
    assert stats["written"] == len(wanted) == len(_keys(out)) and set(_keys(out)) == wanted
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert all(set(r) == {"scan", "viewpoint", "view", "caption"} for r in records)  # BLIP's records
    assert len({r["caption"] for r in records}) > 1  # the caption depends on the view
    card = json.loads((out.parent / (out.name + ".run.json")).read_text())
    settings = card.get("settings", card)
    assert settings["prompt"] == captioners.VLM_PROMPT and settings["captioner"] == "vlm"

    r = navcot("build-sft", "--data-dir", world, "--tasks", "dap", "--captions", out, "--out", tmp_path / "s.jsonl",
               "--quiet")  # fmt: skip
    assert r.code == 0, r.err
    first = json.loads((tmp_path / "s.jsonl").read_text().splitlines()[0])
    assert any(rec["caption"] in first["prompt"] for rec in records if len(rec["caption"]) > 3)
    if family == "Qwen2-VL":  # a rollout that reads the captions (the VLM given them as text)
        r = navcot("rollout", "--data-dir", world, "--split", "val_unseen", "--model", vlms[family], "--device", "cpu",
                   "--mode", "dap", "--captions", out, "--limit", "1", "--max-moves", "1", "--max-new-tokens", "4",
                   "--out", tmp_path / "p.json", "--quiet")  # fmt: skip
        assert r.code == 0, r.err
        assert len(json.loads((tmp_path / "p.json").read_text())) == 1


def test_the_chat_template_frames_the_prompt_and_a_templateless_processor_reads_it_raw(vlms):
    qwen = captioners.VisionCaptioner(vlms["Qwen2-VL"], "cpu")
    text = qwen.prompt_text("What is here?")
    assert text.startswith("<|im_start|>user\n<|vision_start|><|image_pad|><|vision_end|>What is here?")
    assert text.endswith("<|im_start|>assistant\n")
    idefics = captioners.VisionCaptioner(vlms["Idefics3"], "cpu")
    assert idefics.prompt_text("What is here?") == "<image>What is here?"


def test_resume_appends_without_duplicates_and_refuses_another_prompt(world, vlms, tmp_path, monkeypatch):
    from dataclasses import replace

    full, part = tmp_path / "full.jsonl", tmp_path / "part.jsonl"
    caption_views(world / "views", vlms["Qwen2-VL"], full, CFG, data_dir=world)
    real, calls = captioners.VisionCaptioner.__call__, []

    def dying(self, *args):
        calls.append(1)
        if len(calls) > 2:
            raise KeyboardInterrupt
        return real(self, *args)

    monkeypatch.setattr(captioners.VisionCaptioner, "__call__", dying)
    with pytest.raises(KeyboardInterrupt):
        caption_views(world / "views", vlms["Qwen2-VL"], part, CFG, data_dir=world)
    assert len(_keys(part)) == 2 * CFG.batch_size
    monkeypatch.setattr(captioners.VisionCaptioner, "__call__", real)
    stats = caption_views(world / "views", vlms["Qwen2-VL"], part, CFG, data_dir=world)
    assert stats["resumed"] == 2 * CFG.batch_size and len(set(_keys(part))) == len(_keys(part))
    assert part.read_text() == full.read_text()  # greedy, the same batches: the same bytes

    other = replace(CFG, prompt="Name the room.")
    with pytest.raises(NavcotError, match="prompt"):
        caption_views(world / "views", vlms["Qwen2-VL"], part, other, data_dir=world)
    assert part.read_text() == full.read_text()


class CaptionServer:
    """An OpenAI-compatible stand-in: /v1/models serves "vlm" (vLLM); a chat request is answered with the
    colour of its image ("a red view" ...), and every body is kept."""

    def __init__(self):
        self.bodies, self.auth = [], []
        outer = self

        class H(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def _send(self, obj):
                data = json.dumps(obj).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def do_GET(self):
                self._send({"object": "list", "data": [{"id": "vlm", "object": "model", "owned_by": "vllm"}]})

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.bodies.append(body)
                outer.auth.append(self.headers.get("Authorization"))
                self._send({"choices": [{"message": {"role": "assistant", "content": outer.answer(body)},
                                         "finish_reason": "stop"}]})  # fmt: skip

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    @staticmethod
    def answer(body) -> str:
        from PIL import Image

        image = next(p for p in body["messages"][0]["content"] if p["type"] == "image_url")
        img = Image.open(io.BytesIO(base64.b64decode(image["image_url"]["url"].split(",", 1)[1]))).convert("RGB")
        r, g, b = img.getpixel((img.width // 2, img.height // 2))
        return f"a {'red' if r > max(g, b) else 'green' if g > b else 'blue'}\nview"


@pytest.fixture()
def server():
    srv = CaptionServer()
    yield srv
    srv.httpd.shutdown()
    srv.httpd.server_close()


def _colour_views(root):
    from PIL import Image

    for view, colour in ((3, (220, 10, 10)), (14, (10, 220, 10)), (30, (10, 10, 220))):
        (root / "s1" / "vp1").mkdir(parents=True, exist_ok=True)
        Image.new("RGB", (64, 48), colour).save(root / "s1" / "vp1" / f"{view}.png")


def test_the_openai_backend_sends_each_view_as_an_image_url_part(server, tmp_path, navcot, monkeypatch):
    _colour_views(tmp_path / "views")
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test-caption-key")
    out = tmp_path / "c.jsonl"
    r = navcot("caption", "--images", tmp_path / "views", "--backend", "openai", "--base-url", server.url,
               "--image-size", "20", "--max-new-tokens", "7", "--out", out, "--quiet")  # fmt: skip
    assert r.code == 1 and "view image missing (scan s1, viewpoint vp1, view 0)" in r.err  # all 36 asked
    assert not out.exists() and not server.bodies

    for view in set(range(36)) - {3, 14, 30}:  # the rest grey
        from PIL import Image

        Image.new("RGB", (64, 48), (90, 90, 90)).save(tmp_path / "views" / "s1" / "vp1" / f"{view}.png")
    r = navcot("caption", "--images", tmp_path / "views", "--backend", "openai", "--base-url", server.url,
               "--image-size", "20", "--max-new-tokens", "7", "--out", out, "--quiet")  # fmt: skip
    assert r.code == 0, r.err
    caps = {(r.view): r.caption for _, r in read_records(out, Caption)}
    assert (caps[3], caps[14], caps[30]) == ("a red view", "a green view", "a blue view") and len(caps) == 36
    body = server.bodies[0]
    assert body["model"] == "vlm" and body["max_tokens"] == 7 and body["temperature"] == 0
    (message,) = body["messages"]
    image, text = message["content"]
    assert message["role"] == "user" and text == {"type": "text", "text": captioners.VLM_PROMPT}
    assert set(image) == {"type", "image_url"} and set(image["image_url"]) == {"url"}
    head, data = image["image_url"]["url"].split(",", 1)
    from PIL import Image

    assert head == "data:image/png;base64" and Image.open(io.BytesIO(base64.b64decode(data))).size == (20, 15)
    assert set(server.auth) == {"Bearer sk-test-caption-key"}

    n = len(server.bodies)  # done: a rerun sends nothing; another prompt is refused before any request
    assert navcot("caption", "--images", tmp_path / "views", "--backend", "openai", "--base-url", server.url,
                  "--image-size", "20", "--max-new-tokens", "7", "--out", out, "--quiet").code == 0  # fmt: skip
    r = navcot("caption", "--images", tmp_path / "views", "--backend", "openai", "--base-url", server.url,
               "--image-size", "20", "--max-new-tokens", "7", "--prompt", "Name it.", "--out", out)  # fmt: skip
    assert r.code == 1 and "prompt" in r.err and len(server.bodies) == n

    r = navcot("caption", "--images", tmp_path / "views", "--backend", "openai", "--base-url", server.url,
               "--max-request-mb", "0.0001", "--out", tmp_path / "big.jsonl", "--quiet")  # fmt: skip
    assert r.code == 1 and "over --max-request-mb 0.0001" in r.err and "of scan s1 viewpoint vp1" in r.err
    assert not (tmp_path / "big.jsonl").exists()


def test_bad_input_is_one_line_and_creates_nothing(world, vlms, tmp_path, navcot):
    from navcot_cli.models.weights.tiny import make_tiny_llama

    text_only = make_tiny_llama(tmp_path / "llama", TEXTS, hidden_size=16, num_layers=1)
    (tmp_path / "scans" / "s1" / "matterport_skybox_images").mkdir(parents=True)  # a Matterport download
    cases = [
        (("--images", tmp_path / "scans", "--model", vlms["Qwen2-VL"]), "the skybox layout: pass --layout skybox"),
        (("--images", world / "views", "--model", tmp_path / "nope"), "nope"),
        (("--images", world / "nothing", "--model", vlms["Qwen2-VL"]), "image folder not found"),
        (
            ("--images", world / "views", "--model", vlms["Qwen2-VL"], "--layout", "skybox", "--data-dir", world),
            "no views to caption",
        ),  # fmt: skip
        (("--images", world / "views", "--backend", "openai"), "--base-url"),
        (("--images", world / "views", "--model", vlms["Qwen2-VL"], "--base-url", "http://x/v1"), "--backend openai"),
        (("--images", world / "views"), "--backend hf needs --model"),
        (("--images", world / "views", "--model", text_only), "a text-only model (model_type 'llama'"),
    ]
    for args, said in cases:
        out = tmp_path / "c.jsonl"
        r = navcot("caption", *args, "--out", out, "--quiet")
        assert r.code != 0 and said in r.err, (args, r.err)
        assert len(r.err.strip().splitlines()) == 1 and "Traceback" not in r.err
        assert not out.exists() and not (tmp_path / "c.jsonl.run.json").exists()
