"""A REAL llama-cpp-python multimodal server serving a vision-language model finetuned here, against the local
`--backend hf` rollout of the same folder.

`make test-servers` runs this file (marker `servers`; `make test` deselects it). The chain: synthetic world with
views -> build-sft --observations images -> a tiny random Qwen2-VL (`tiny_vlm.make_tiny_qwen2_vl`, SentencePiece
tokenizer) finetuned briefly on those records (so it writes "Action: X" and the letter requests happen) ->
llama.cpp's converter, F32, the text model and `--mmproj` (the vision tower and merger) -> `python -m
llama_cpp.server --chat_format mtmd --clip_model_path MMPROJ` on a free 127.0.0.1 port, ended by PID.

What it takes for the two to give the same tokens (each found by a rollout that did not match):
- the views at --image-size 112: a 64x48 view is then 112x84, a multiple of the 28-pixel merged patch both ways,
  so neither side resizes it (each interpolates its own way) and both cut it into the same 4x3 image tokens;
  the mmproj is told the processor's pixel range (`clip.vision.image_min_pixels|max_pixels`, which the converter
  does not write for Qwen2-VL; llama.cpp's own default would upscale the view to ~100 k pixels);
- three vision blocks: the converter maps the merger's `mlp.2` as a block index, so depth 1 does not convert;
- a chat template that is the prompt itself (`TEMPLATE`): navcot's prompts are text the local backend continues,
  and the letter request's assistant prefill goes straight after the user's text, as in a completion;
- `tokenizer.ggml.add_space_prefix` false, and the template's own leading space instead: llama.cpp prefixes "▁"
  to every text after a special token (after `<|vision_end|>`), transformers' tokenizer only to the first.
Then llama.cpp's log-probabilities agree with transformers' to ~1e-3 with images in the prompt, and the rollouts
agree to the byte.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.servers

pytest.importorskip("llama_cpp", reason="llama-cpp-python[server] is not installed (make test-servers installs it)")
pytest.importorskip("transformers")

sys.path.insert(0, str(Path(__file__).parents[1]))
from test_servers import CONVERTER, LlamaServer, cli, free_port, require_converter  # noqa: E402
from tiny_vlm import LLAMA_CPP_SERVED, VLM_FAMILIES, make_tiny_qwen2_vl  # noqa: E402

SIZE = 112  # --image-size: a 64x48 view becomes 112x84, 4x3 tokens of 28 pixels, resized by neither side
PIXELS = 112 * 84  # the processor's and the mmproj's max_pixels: the view as it is
# the user's text as it is, then the assistant's (the prefill continues it); `{{ ' ' }}`: llama-cpp-python renders
# with lstrip_blocks, which would drop a bare space before the first tag
TEMPLATE = (
    "{{ ' ' }}{% for message in messages %}{% if message['content'] is string %}{{ message['content'] }}"
    "{% else %}{% for part in message['content'] %}{% if part['type'] == 'text' %}{{ part['text'] }}{% endif %}"
    "{% endfor %}{% endif %}{% endfor %}"
)
# rewrites a GGUF with some metadata replaced (gguf-py's own copy), run with the converter's gguf-py
SET_METADATA = """
import json, sys
import gguf
from gguf.scripts.gguf_new_metadata import MetadataDetails, copy_with_new_metadata
src, dst, fields = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
kinds = {bool: gguf.GGUFValueType.BOOL, int: gguf.GGUFValueType.UINT32, str: gguf.GGUFValueType.STRING}
reader = gguf.GGUFReader(src, "r")
writer = gguf.GGUFWriter(dst, arch=reader.fields["general.architecture"].contents(), endianess=reader.endianess)
copy_with_new_metadata(reader, writer, {k: MetadataDetails(kinds[type(v)], v) for k, v in fields.items()}, [])
"""


def _with_sentencepiece(folder: Path, texts: list[str]) -> None:
    """Adds what llama.cpp's SentencePiece path reads: `tokenizer.model` (the same pieces, trained again: one
    thread, the same texts) and `added_tokens.json` (the image tokens after them)."""
    import sentencepiece as spm
    from transformers import AutoTokenizer

    from navcot_cli.models.weights.tiny import train_tokenizer

    model = train_tokenizer(texts, 1000).spm_model  # the size tiny_vlm trains
    sp, tok = spm.SentencePieceProcessor(model_proto=model), AutoTokenizer.from_pretrained(folder)
    n = sp.get_piece_size()
    assert tok.convert_ids_to_tokens(list(range(n))) == [sp.id_to_piece(i) for i in range(n)]
    (folder / "tokenizer.model").write_bytes(model)
    added = {t: i for t, i in tok.get_added_vocab().items() if i >= n}
    assert set(added) >= {"<|vision_start|>", "<|image_pad|>", "<|vision_end|>"}
    (folder / "added_tokens.json").write_text(json.dumps(added))


def _gguf(folder: Path, out: Path, fields: dict, *flags: str) -> Path:
    """`convert_hf_to_gguf.py folder` (F32) with `fields` of metadata replaced."""
    raw = out.with_suffix(".raw.gguf")
    r = subprocess.run(
        [sys.executable, CONVERTER, folder, "--outtype", "f32", *flags, "--outfile", raw],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    env = {**os.environ, "PYTHONPATH": str(Path(CONVERTER).parent / "gguf-py")}
    r = subprocess.run(
        [sys.executable, "-c", SET_METADATA, raw, out, json.dumps(fields)], capture_output=True, text=True, env=env
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A world with views, a tiny Qwen2-VL finetuned on its image records, and its two GGUFs."""
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.models.weights.peft_methods import MethodConfig
    from navcot_cli.records import SFTSample, read_records
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft
    from navcot_cli.training.finetune import FinetuneConfig, finetune

    require_converter()
    root = tmp_path_factory.mktemp("servers_vision")
    world, sft = root / "world", root / "sft.jsonl"
    make_synthetic_world(world, train_paths=12, val_paths=3, seed=0, views=True)
    build_sft(world, sft, BuildSFTConfig(tasks=("dap",), observations="images", image_size=SIZE, quiet=True))
    texts = [r.prompt + r.completion for _, r in read_records(sft, SFTSample)]
    assert LLAMA_CPP_SERVED == ("Qwen2-VL",) and VLM_FAMILIES["Qwen2-VL"] is make_tiny_qwen2_vl  # README's table
    base = make_tiny_qwen2_vl(root / "base", texts, depth=3, max_pixels=PIXELS)
    cfg = FinetuneConfig(
        model=str(base), out=str(root / "ft"), train=str(sft), method=MethodConfig("full"), max_steps=16,
        global_batch=4, lr=1e-2, warmup_frac=0.0, device="cpu", quiet=True,
    )  # fmt: skip
    finetune(cfg)
    folder = root / "ft" / "model"
    _with_sentencepiece(folder, texts)
    text = _gguf(
        folder, root / "text.gguf", {"tokenizer.ggml.add_space_prefix": False, "tokenizer.chat_template": TEMPLATE}
    )
    pixels = {"clip.vision.image_min_pixels": 28 * 28, "clip.vision.image_max_pixels": PIXELS}
    mmproj = _gguf(folder, root / "mmproj.gguf", pixels, "--mmproj")
    return root, world, folder, text, mmproj


@pytest.fixture(scope="module")
def server(trained):
    root, _, _, text, mmproj = trained
    extra = ("--chat_format", "mtmd", "--clip_model_path", mmproj)
    srv = LlamaServer(text, free_port(), root / "server.log", extra).start()
    yield srv
    srv.stop()


def _rollout(world, out: Path, *backend) -> list[dict]:
    cli(
        "rollout", "--split", "val_unseen", "--data-dir", world, "--mode", "dap", "--observations", "images",
        "--image-size", SIZE, "--views", world / "views", "--out", out, "--reasoning", f"{out}.steps.jsonl",
        "--quiet", *backend,
    )  # fmt: skip
    return [json.loads(x) for x in Path(f"{out}.steps.jsonl").read_text().splitlines()]


def test_vision_server_rollout_equals_local_backend(trained, server):
    from navcot_cli.records.view_markers import prompt_views

    root, world, folder, _, _ = trained
    local = _rollout(world, root / "local.json", "--model", folder, "--device", "cpu", "--threads", 1)
    encoded_before = server.log.read_text().count("image slice encoded")
    served = ["--backend", "openai", "--server", "llamacpp", "--api", "chat", "--base-url", server.url]
    remote = _rollout(world, root / "server.json", *served, "--served-model", "navcot-tiny", "--concurrency", 2)

    assert json.loads((root / "server.json").read_text()) == json.loads((root / "local.json").read_text())
    assert [(s["instr_id"], s["step"], s["action"]) for s in remote] == [
        (s["instr_id"], s["step"], s["action"]) for s in local
    ]
    assert [s["raw_output"] for s in remote] == [s["raw_output"] for s in local]  # the same chains, token for token
    asked = [s for s in remote if s["resolution"] != "forced_stop"]
    # every letter from the grammar request after "Action:" (no fallback), each one of the step's offered letters
    assert asked and all(s["resolution"] == "constrained" for s in asked)
    assert all(s["action"] in {o["letter"] for o in s["options"]} for s in remote)
    assert {s["action"] for s in asked} != {asked[0]["action"]}  # it does not answer one letter throughout
    # the views went to the vision tower: two requests a step (the chain, the letter), each with all its views
    views = sum(len(prompt_views(s["prompt"])) for s in asked)
    assert views >= len(asked)
    assert server.log.read_text().count("image slice encoded") - encoded_before == 2 * views
