"""`navcot export` of a VLM finetune run: a plain AutoModelForImageTextToText + AutoProcessor folder (what vLLM and
SGLang load) whose `rollout --observations images --model EXPORTED` writes the same bytes (predictions and
reasoning) as `rollout --model BASE --adapter RUN`; what no standard folder can hold is one line, nothing written."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

sys.path.insert(0, str(Path(__file__).parents[1]))
from tiny_vlm import EXPORTED, VLM_FAMILIES  # noqa: E402

from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.models.weights.peft_methods import MethodConfig  # noqa: E402
from navcot_cli.models.weights.vision_methods import PROJECTORS, is_vision_part  # noqa: E402
from navcot_cli.records import SFTSample, read_records  # noqa: E402
from navcot_cli.training.export import ExportConfig, export_run  # noqa: E402
from navcot_cli.training.finetune import FinetuneConfig, finetune  # noqa: E402

SIZE = 32
TEMPLATE = "{% for m in messages %}{{ m['role'] }}: {{ m['content'] }}\n{% endfor %}"  # the chat template to keep


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A world with views, its DAP records as images, and a tiny Qwen2-VL and Idefics3 with a chat template."""
    from transformers import AutoProcessor

    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    root = tmp_path_factory.mktemp("vlm_export")
    make_synthetic_world(root / "world", train_paths=4, val_paths=2, seed=1, views=True)
    sft = root / "sft.jsonl"
    build_sft(root / "world", sft, BuildSFTConfig(tasks=("dap",), observations="images", image_size=SIZE, quiet=True))
    texts = [r.prompt + r.completion for _, r in read_records(sft, SFTSample)]
    bases = {}
    for name in ("Qwen2-VL", "Idefics3"):
        bases[name] = VLM_FAMILIES[name](root / name, texts)
        processor = AutoProcessor.from_pretrained(bases[name])
        processor.chat_template = TEMPLATE
        processor.save_pretrained(bases[name])
    return root, sft, bases


def _finetune(base, out, sft, method, train_projector=False, steps=4) -> Path:
    cfg = FinetuneConfig(
        model=str(base),
        out=str(out),
        train=str(sft),
        method=MethodConfig(method=method),
        max_steps=steps,
        global_batch=4,
        micro_batch=2,
        lr=2e-2,
        warmup_frac=0.0,
        quiet=True,
        device="cpu",
        train_projector=train_projector,
    )
    finetune(cfg)
    return Path(out)


def _rollout(navcot, world, out, *model_flags) -> tuple[bytes, bytes]:
    r = navcot(
        "rollout", "--split", "val_unseen", "--data-dir", world, *model_flags, "--device", "cpu", "--mode", "dap",
        "--observations", "images", "--image-size", str(SIZE), "--batch-size", "4", "--out", out,
        "--reasoning", Path(str(out) + ".steps.jsonl"), "--limit", "2", "--quiet",
    )  # fmt: skip
    assert r.code == 0, r.err
    return out.read_bytes(), Path(str(out) + ".steps.jsonl").read_bytes()


def _config(folder: Path) -> dict:
    """config.json without what saving rewrites (the library version, the dtype each sub-config gains)."""

    def strip(d: dict) -> dict:
        skip = ("transformers_version", "dtype", "torch_dtype")
        return {k: strip(v) if isinstance(v, dict) else v for k, v in d.items() if k not in skip}

    return strip(json.loads((folder / "config.json").read_text()))


@pytest.mark.parametrize(("family", "method", "train_projector"), EXPORTED)
def test_exported_vlm_rolls_out_to_the_bytes_of_the_run(navcot, world, family, method, train_projector, tmp_path):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    root, sft, bases = world
    base = bases[family]
    run = _finetune(base, tmp_path / "run", sft, method, train_projector)
    exp = tmp_path / "exported"
    info = export_run(ExportConfig(run=str(run), out=str(exp)))
    assert info["vision"]["image_size"] == SIZE and info["vision"]["train_projector"] is train_projector
    assert not (exp / "adapter_config.json").exists() and not list(exp.glob("*.gguf"))

    # a standard checkpoint: the trained model's config, the base's for an adapter (bias tuning: with the
    # language model's bias switches on)
    conf, base_conf = _config(exp), _config(run / "model" if method == "full" else base)
    if method == "bias":
        assert conf["text_config"]["attention_bias"] and conf["text_config"]["mlp_bias"]
        for c in (conf, base_conf):
            c["text_config"] = {k: v for k, v in c["text_config"].items() if k not in ("attention_bias", "mlp_bias")}
    assert conf == base_conf
    processor, run_processor = AutoProcessor.from_pretrained(exp), AutoProcessor.from_pretrained(run / "tokenizer")
    assert processor.chat_template == TEMPLATE and type(processor) is type(run_processor)
    prompt = next(read_records(sft, SFTSample))[1].prompt
    assert processor.tokenizer(prompt)["input_ids"] == run_processor.tokenizer(prompt)["input_ids"]
    readme = (exp / "README.md").read_text()
    assert f"method: {method}" in readme and f"--image-size {SIZE}" in readme

    # the trained part is in it: the language model moved, the tower did not (the projector only if trained)
    before = dict(AutoModelForImageTextToText.from_pretrained(base).named_parameters())
    after = dict(AutoModelForImageTextToText.from_pretrained(exp).named_parameters())
    moved = {n for n in before if n in after and not torch.equal(before[n], after[n])}
    assert any(not is_vision_part(n) for n in moved)
    assert all(any(f".{p}." in f".{n}." for p in PROJECTORS) for n in moved if is_vision_part(n))
    assert any(is_vision_part(n) for n in moved) is train_projector

    # what a server would load answers as the run: rollout bytes equal, with no adapter
    world_dir = root / "world"
    if method == "full":
        ref = _rollout(navcot, world_dir, tmp_path / "ref.json", "--model", run / "model")
    else:
        ref = _rollout(navcot, world_dir, tmp_path / "ref.json", "--model", base, "--adapter", run)
    assert _rollout(navcot, world_dir, tmp_path / "exp.json", "--model", exp) == ref
    assert b"<|view:" in ref[1]  # the model was shown images


def test_what_no_standard_vlm_folder_holds_is_one_line_and_writes_nothing(navcot, world, tmp_path):
    root, sft, bases = world
    qwen_bias = _finetune(bases["Qwen2-VL"], tmp_path / "qwen_bias", sft, "bias", steps=1)
    with pytest.raises(NavcotError, match="qwen2_vl's language model has no config switch attention_bias / mlp_bias"):
        export_run(ExportConfig(run=str(qwen_bias), out=str(tmp_path / "e")))
    assert not (tmp_path / "e").exists()

    lora = _finetune(bases["Idefics3"], tmp_path / "lora", sft, "lora", steps=1)
    converter = tmp_path / "convert_hf_to_gguf.py"
    converter.write_text("raise SystemExit('never run')\n")
    r = navcot("export", lora, "--out", tmp_path / "e", "--gguf", "--converter", converter)
    assert r.code == 1 and r.err.startswith("Error: --gguf: ") and "mmproj" in r.err, r.err
    assert r.err.strip().count("\n") == 0 and not (tmp_path / "e").exists()

    first = navcot("export", lora, "--out", tmp_path / "e", "--quiet")  # the CLI's own line, then its guards
    assert first.code == 0 and "LoRA merged into the weights" in first.out, first.err
    again = navcot("export", lora, "--out", tmp_path / "e")
    assert again.code == 1 and "pass --overwrite" in again.err, again.err
    inside = navcot("export", lora, "--out", lora / "exported")
    assert inside.code == 1 and not (lora / "exported").exists(), inside.err
    assert navcot("export", lora, "--out", tmp_path / "e", "--overwrite", "--quiet").code == 0
