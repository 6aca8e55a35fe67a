"""`navcot export`: each finetune method becomes a standard folder that answers as the run did.

Quick (part of `make test`): tiny runs of 3 optimizer steps; the GGUF and a real server are in
tests/test_servers.py. "Answers as the run did": greedy continuations of the exported folder, loaded
by plain `AutoModelForCausalLM`, equal those of the run loaded by the local backend's `--adapter`.
"""

from __future__ import annotations

import json
import random

import pytest

torch = pytest.importorskip("torch")

from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.models.weights.peft_methods import MethodConfig  # noqa: E402
from navcot_cli.models.weights.tiny import make_tiny_llama  # noqa: E402
from navcot_cli.training.export import ExportConfig, export_run  # noqa: E402
from navcot_cli.training.finetune import FinetuneConfig, finetune  # noqa: E402

OBJS = ["door", "stairs", "kitchen", "bed", "table", "sofa"]
PROMPTS = [
    "Instruction: walk to the kitchen.\nOptions:\nA. stop\nB. turn left to <a kitchen>\nAnswer:",
    "Instruction: go up the stairs.\nOptions:\nA. stop\nB. go ahead to <a sofa>\nC. turn right to <stairs>\nAnswer:",
]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    rng, recs = random.Random(0), []
    for i in range(16):
        v = rng.sample(OBJS, 2)
        prompt = (
            f"Instruction: walk to the {v[0]}.\nOptions:\nA. stop\nB. turn left to <a {v[0]}>\n"
            f"C. go to <{v[1]}>\nAnswer:"
        )
        recs.append(
            {
                "id": str(i),
                "instr_id": f"{i}_0",
                "step": 0,
                "task": "cot",
                "prompt": prompt,
                "completion": f" Imagination: {v[0]}. Filtered observation: B matches the imagination. Action: B.",
                "letters": ["A", "B", "C"],
                "action": "B",
            }
        )
    (d / "train.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    model = make_tiny_llama(
        d / "base",
        [r["prompt"] + r["completion"] for r in recs],
        vocab_size=300,
        hidden_size=32,
        num_layers=2,
        num_heads=2,
        intermediate_size=64,
    )
    return d, model


def _run(d, model, method):
    out = d / f"run-{method}"
    if not (out / "run_card.json").exists():
        finetune(
            FinetuneConfig(
                model=str(model),
                out=str(out),
                train=str(d / "train.jsonl"),
                method=MethodConfig(method=method),
                max_steps=3,
                global_batch=4,
                micro_batch=4,
                lr=5e-2,
                warmup_frac=0.0,
                quiet=True,
            )
        )
    return out


def _greedy(model, tok, n=12):
    outs = []
    for p in PROMPTS:
        ids = tok(p, return_tensors="pt")["input_ids"]
        with torch.no_grad():
            g = model.generate(ids, max_new_tokens=n, do_sample=False, pad_token_id=tok.pad_token_id)
        outs.append(g[0, ids.shape[1] :].tolist())
    return outs


@pytest.mark.parametrize("method", ["bias", "lora", "full"])
def test_exported_folder_answers_as_the_run(base, method, tmp_path):
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from navcot_cli.models.backends.hf_local import TransformersBackend

    d, model = base
    run = _run(d, model, method)
    info = export_run(ExportConfig(run=str(run), out=str(tmp_path / "exp")))
    exp = tmp_path / "exp"
    conf = json.loads((exp / "config.json").read_text())
    if method == "bias":  # folded into Llama's own switches: a standard LlamaForCausalLM with biases
        assert conf["attention_bias"] is True and conf["mlp_bias"] is True and "attention_bias" in info["how"]
    assert conf["architectures"] == ["LlamaForCausalLM"] and not (exp / "adapter_config.json").exists()
    assert (exp / "tokenizer.model").exists() and (exp / "README.md").exists()
    card = (exp / "README.md").read_text()
    sha = json.loads((run / "run_card.json").read_text())["data"]["train_sha256"]
    assert f"method: {method}" in card and sha in card and str(run) in card and "navcot 0." in card

    plain = AutoModelForCausalLM.from_pretrained(exp).eval()
    tok = AutoTokenizer.from_pretrained(exp)
    ref = TransformersBackend(model, adapter=run, threads=1)  # the run, as `rollout --adapter` loads it
    assert _greedy(plain, tok) == _greedy(ref.model, ref.tok)
    with torch.no_grad():  # and the logits themselves (F32)
        ids = tok(PROMPTS[1], return_tensors="pt")["input_ids"]
        assert torch.allclose(plain(ids).logits, ref.model(ids).logits, atol=1e-5)
    gen = TransformersBackend(exp, threads=1).generate(PROMPTS, 16, letters=[["A", "B"], ["A", "B", "C"]])
    assert [g.text for g in gen] == [g.text for g in ref.generate(PROMPTS, 16, letters=[["A", "B"], ["A", "B", "C"]])]


def test_adapter_prompts_and_bad_outputs_are_refused_before_loading(base, tmp_path):
    d, model = base
    run = _run(d, model, "bias")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    for cfg, msg in [
        (ExportConfig(run=str(run), out=str(tmp_path / "full")), "holds files navcot did not write"),
        (ExportConfig(run=str(run), out=str(run / "exp")), "inside the run folder"),
        (
            ExportConfig(run=str(run), out=str(tmp_path / "e"), gguf=True, converter=str(tmp_path / "no.py")),
            "converter not found",
        ),
        (ExportConfig(run=str(run), out=str(tmp_path / "e"), gguf_type="q2"), "--gguf-type"),
        (ExportConfig(run=str(tmp_path), out=str(tmp_path / "e")), "no trained adapter"),
    ]:
        with pytest.raises(NavcotError, match=msg):
            export_run(cfg)
        assert not (tmp_path / "e").exists()
    adapter_run = tmp_path / "adapter-run" / "adapter"
    adapter_run.mkdir(parents=True)
    (adapter_run / "navcot_method.json").write_text(json.dumps({"method": "adapter", "base_model": str(model)}))
    (adapter_run.parent / "run_card.json").write_text("{}")
    with pytest.raises(NavcotError, match="LLaMA-Adapter prompts .* no place in a standard architecture"):
        export_run(ExportConfig(run=str(adapter_run.parent), out=str(tmp_path / "e")))


def test_a_family_without_bias_switches_is_refused():
    """Qwen2 has biases on q/k/v only (no config switch for o_proj or the MLP): bias tuning cannot fold."""
    from transformers import Qwen2Config, Qwen2ForCausalLM

    from navcot_cli.models.weights.peft_methods import add_biases
    from navcot_cli.training.export import _switch_biases_on

    m = Qwen2ForCausalLM(
        Qwen2Config(
            vocab_size=64,
            hidden_size=16,
            intermediate_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            num_key_value_heads=2,
        )
    )
    add_biases(m)
    with pytest.raises(NavcotError, match="qwen2: no config switch attention_bias / mlp_bias"):
        _switch_biases_on(m)


def test_gguf_finds_the_converter_make_installed(tmp_path, monkeypatch):
    """Issue 20: `make llama-cpp` extracts convert_hf_to_gguf.py into .venv/llama.cpp/, yet `export --gguf`
    needed --converter or $NAVCOT_GGUF_CONVERTER to find it; the venv navcot runs from is looked in too."""
    import sys

    from navcot_cli.training.export import find_converter

    monkeypatch.delenv("NAVCOT_GGUF_CONVERTER", raising=False)
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    with pytest.raises(NavcotError, match=rf"extracts it to {tmp_path}/llama.cpp/, where it is found"):
        find_converter(None)
    made = tmp_path / "llama.cpp" / "convert_hf_to_gguf.py"
    made.parent.mkdir()
    made.write_text("# llama.cpp's converter\n")
    assert find_converter(None) == made
    other = tmp_path / "other.py"
    other.write_text("")
    assert find_converter(str(other)) == other  # --converter still wins
