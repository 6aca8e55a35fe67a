"""Views sent to a VLM server: the chat request bodies against each server's documented multimodal fields.

Every server navcot knows takes images on /v1/chat/completions as OpenAI content parts, a list of
`{"type": "text", "text": ...}` and `{"type": "image_url", "image_url": {"url": "data:image/png;base64,..."}}`:
- vLLM: https://docs.vllm.ai/en/latest/features/multimodal_inputs.html (and
  examples/online_serving/openai_chat_completion_client_for_multimodal.py: base64 `data:image/...` URLs);
- SGLang: https://docs.sglang.io/basic_usage/openai_api_vision.html;
- llama.cpp's server with `--mmproj` (docs/multimodal.md, tools/server/README.md), llama-cpp-python's with
  `--clip_model_path` (docs/server.md);
- OpenAI: https://platform.openai.com/docs/guides/vision (Chat Completions).
The stand-in (stand_ins.py) records the bodies; the letter stays constrained by each flavour's own field.
"""

from __future__ import annotations

import base64
import io
import json

import pytest

from navcot_cli.errors import NavcotError
from navcot_cli.models.backends.openai_compat import OpenAIBackend
from navcot_cli.models.spec import BackendSpec

PROMPT = (
    "Instruction: go to the kitchen.\nA. stop\nB. turn left to <|view:s1/vp1/13|>\nC. go up to "
    "<|view:s1/vp1/26|>\nAnswer:"
)
LETTER_FIELD = {"vllm": "structured_outputs", "sglang": "regex", "llamacpp": "grammar"}


@pytest.fixture()
def views(tmp_path):
    """Two views of scan s1, viewpoint vp1, 40x30 pixels: red (view 13) and blue (view 26)."""
    from PIL import Image

    folder = tmp_path / "views" / "s1" / "vp1"
    folder.mkdir(parents=True)
    Image.new("RGB", (40, 30), (200, 10, 10)).save(folder / "13.png")
    Image.new("RGB", (40, 30), (10, 10, 200)).save(folder / "26.jpg")  # a .jpg is sent as PNG too
    return tmp_path / "views"


def _image(part: dict):
    """The PIL image a data-URL part carries (the part has exactly the documented keys)."""
    from PIL import Image

    assert set(part) == {"type", "image_url"} and part["type"] == "image_url" and set(part["image_url"]) == {"url"}
    head, data = part["image_url"]["url"].split(",", 1)
    assert head == "data:image/png;base64"
    return Image.open(io.BytesIO(base64.b64decode(data)))


def _check_parts(content: list[dict]) -> None:
    """The prompt's text and views in its order, each view resized to the longer side 20 and still its colour."""
    assert [p["type"] for p in content] == ["text", "image_url", "text", "image_url", "text"]
    assert content[0] == {"type": "text", "text": "Instruction: go to the kitchen.\nA. stop\nB. turn left to "}
    assert content[2] == {"type": "text", "text": "\nC. go up to "}
    assert content[4] == {"type": "text", "text": "\nAnswer:"}
    red, blue = _image(content[1]), _image(content[3])
    assert red.size == blue.size == (20, 15)
    assert red.convert("RGB").getpixel((10, 7))[0] > 150 and blue.convert("RGB").getpixel((10, 7))[2] > 150


@pytest.mark.parametrize("flavour, owner", [("vllm", "vllm"), ("sglang", "sglang"), ("llamacpp", "me")])
def test_a_step_sends_its_views_as_image_parts_and_the_letter_stays_constrained(stand_in, views, flavour, owner):
    srv = stand_in(owner=owner)
    be = OpenAIBackend(srv.url, api="chat", views=str(views), image_size=20)
    assert be.server == flavour and be.constrains
    (gen,) = be.generate([PROMPT], 48, letters=[["A", "B", "C"]])
    assert gen.constrained and gen.text.endswith("Action: B")
    (r1, cot), (r2, letter) = srv.bodies
    assert r1 == r2 == "/v1/chat/completions"
    for body in (cot, letter):  # the letter request shows the same images, then continues the answer
        assert body["messages"][0]["role"] == "user"
        _check_parts(body["messages"][0]["content"])
    assert LETTER_FIELD[flavour] in letter and LETTER_FIELD[flavour] not in cot
    assert letter["messages"][1]["role"] == "assistant" and isinstance(letter["messages"][1]["content"], str)


def test_openai_gets_the_same_parts_after_its_system_prompt(stand_in, views):
    srv = stand_in(owner="openai", models=("gpt-x",))
    be = OpenAIBackend(srv.url, "gpt-x", api="chat", system_prompt="You navigate.", views=str(views), image_size=20)
    be.generate([PROMPT], 16, letters=[["A", "B", "C"]])
    body = srv.bodies[0][1]
    assert body["messages"][0] == {"role": "system", "content": "You navigate."}
    _check_parts(body["messages"][1]["content"])


def test_a_prompt_without_views_is_plain_text_and_a_text_run_keeps_its_fingerprint(stand_in, views):
    srv = stand_in()
    text = OpenAIBackend(srv.url, api="chat")
    assert not {"views", "image_size", "max_request_mb"} & set(text.settings)  # as before images
    seeing = OpenAIBackend(srv.url, api="chat", views=str(views), image_size=20, max_request_mb=5)
    assert seeing.settings["image_size"] == 20 and "max_request_mb" not in seeing.settings  # the cap decides nothing
    seeing.generate(["Instruction: go.\nAnswer:"], 8)
    assert srv.bodies[0][1]["messages"] == [{"role": "user", "content": "Instruction: go.\nAnswer:"}]


def test_a_request_over_the_size_cap_is_refused_before_it_is_sent(stand_in, views):
    srv = stand_in()
    be = OpenAIBackend(srv.url, api="chat", views=str(views), image_size=20, max_request_mb=0.0005)  # 500 bytes
    with pytest.raises(NavcotError) as e:
        be.generate([PROMPT], 8, letters=[["A", "B", "C"]])
    msg = str(e.value)
    assert "scan s1 viewpoint vp1" in msg and "2 images at --image-size 20" in msg and "--max-request-mb" in msg
    assert "\n" not in msg and srv.bodies == []  # nothing went out
    size = float(msg.split(" is ")[1].split(" MB")[0])
    assert 0.0005 < size < 0.01


@pytest.mark.parametrize(
    "spec, needle",
    [
        (dict(api="completions"), "--observations images|both needs --api chat"),
        (dict(api="chat", max_request_mb=0), "--max-request-mb must be > 0"),
    ],
)
def test_images_on_completions_are_refused_before_any_request(views, spec, needle):
    with pytest.raises(NavcotError, match=needle.replace("|", r"\|")):
        BackendSpec("openai", base_url="http://127.0.0.1:9/v1", views=views, image_size=20, **spec)  # nothing listens


def test_rollout_against_a_vlm_server_end_to_end(navcot, stand_in, tmp_path):
    """`rollout --backend openai --api chat --observations images --views DIR`: trajectories come out, and
    every chain-of-thought request shows one image per option that is not `stop`."""
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.records import RolloutStep, read_records

    world = tmp_path / "world"
    make_synthetic_world(world, train_paths=4, val_paths=3, seed=0, views=True)
    srv = stand_in(owner="vllm")
    out = tmp_path / "preds.json"
    r = navcot(
        "rollout", "--split", "val_unseen", "--data-dir", world, "--backend", "openai", "--base-url", srv.url,
        "--api", "chat", "--mode", "dap", "--observations", "images", "--image-size", "32",
        "--views", world / "views", "--limit", "3", "--out", out, "--reasoning", tmp_path / "steps.jsonl", "--quiet",
    )  # fmt: skip
    assert r.code == 0, r.err
    preds = json.loads(out.read_text())
    assert len(preds) == 3 and all(len(p["trajectory"]) >= 1 for p in preds)
    steps = [s for _, s in read_records(tmp_path / "steps.jsonl", RolloutStep)]
    asked = [s for s in steps if s.resolution != "forced_stop"]
    assert asked and all(s.resolution in ("parsed", "constrained") for s in asked)
    cots = [b for _, b in srv.bodies if "structured_outputs" not in b]
    assert len(cots) == len(asked)
    by_prompt = {s.prompt: s for s in asked}
    for body in cots:
        content = body["messages"][-1]["content"]
        text = "".join(p.get("text", "<|img|>") for p in content)
        images = [p for p in content if p["type"] == "image_url"]
        moves = [o for o in next(s for p, s in by_prompt.items() if _same(p, text)).options if o.viewpoint]
        assert len(images) == len(moves) >= 1
        assert all(max(_image(p).size) == 32 for p in images)


def _same(prompt: str, shown: str) -> bool:
    """The prompt, its view markers as `<|img|>`, is what the request showed."""
    import re

    return re.sub(r"<\|view:[^|]+\|>", "<|img|>", prompt) == shown
