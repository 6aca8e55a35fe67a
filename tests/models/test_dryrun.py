"""`finetune --dry-run` / `rollout --dry-run` from a folder holding only the real models' config.json.

The configs are the released checkpoints' (the fields that decide shapes), written as plain dicts:
nothing is downloaded, nothing but the meta device is built. The paper's counts come out exactly
(LLaMA-2-7B bias 1,626,112; LLaMA-7B adapter 1,228,830), and docs/guide/any-model.md's table of trainable
parameters per family is what `--dry-run` prints.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

pytest.importorskip("torch")
from typer.testing import CliRunner  # noqa: E402

from navcot_cli.cli import app  # noqa: E402

LLAMA = dict(
    architectures=["LlamaForCausalLM"],
    model_type="llama",
    hidden_size=4096,
    intermediate_size=11008,
    num_attention_heads=32,
    num_hidden_layers=32,
    vocab_size=32000,
)
REAL = {  # family -> (checkpoint, its config.json)
    "LLaMA-1": ("huggyllama/llama-7b", dict(LLAMA, max_position_embeddings=2048, rms_norm_eps=1e-6)),
    "Llama-2": (
        "meta-llama/Llama-2-7b-hf",
        dict(LLAMA, num_key_value_heads=32, max_position_embeddings=4096, rms_norm_eps=1e-5),
    ),
    "Llama-3.x": (
        "meta-llama/Llama-3.1-8B",
        dict(
            LLAMA,
            intermediate_size=14336,
            num_key_value_heads=8,
            vocab_size=128256,
            max_position_embeddings=131072,
            rms_norm_eps=1e-5,
            rope_theta=500000.0,
            rope_scaling={
                "rope_type": "llama3",
                "factor": 8.0,
                "low_freq_factor": 1.0,
                "high_freq_factor": 4.0,
                "original_max_position_embeddings": 8192,
            },
        ),
    ),
    "Qwen2.5": (
        "Qwen/Qwen2.5-7B",
        dict(
            architectures=["Qwen2ForCausalLM"],
            model_type="qwen2",
            hidden_size=3584,
            intermediate_size=18944,
            num_attention_heads=28,
            num_key_value_heads=4,
            num_hidden_layers=28,
            vocab_size=152064,
            max_position_embeddings=131072,
            sliding_window=131072,
            use_sliding_window=False,
            rope_theta=1000000.0,
            tie_word_embeddings=False,
        ),
    ),
    "Qwen3": (
        "Qwen/Qwen3-8B",
        dict(
            architectures=["Qwen3ForCausalLM"],
            model_type="qwen3",
            hidden_size=4096,
            intermediate_size=12288,
            num_attention_heads=32,
            num_key_value_heads=8,
            head_dim=128,
            num_hidden_layers=36,
            vocab_size=151936,
            max_position_embeddings=40960,
            tie_word_embeddings=False,
        ),
    ),
    "Mistral v0.1": (
        "mistralai/Mistral-7B-v0.1",
        dict(
            architectures=["MistralForCausalLM"],
            model_type="mistral",
            hidden_size=4096,
            intermediate_size=14336,
            num_attention_heads=32,
            num_key_value_heads=8,
            num_hidden_layers=32,
            vocab_size=32000,
            max_position_embeddings=32768,
            sliding_window=4096,
        ),
    ),
    "Mistral v0.3": (
        "mistralai/Mistral-7B-v0.3",
        dict(
            architectures=["MistralForCausalLM"],
            model_type="mistral",
            hidden_size=4096,
            intermediate_size=14336,
            num_attention_heads=32,
            num_key_value_heads=8,
            num_hidden_layers=32,
            vocab_size=32768,
            max_position_embeddings=32768,
            sliding_window=None,
        ),
    ),
    "Gemma-2": (
        "google/gemma-2-9b",
        dict(
            architectures=["Gemma2ForCausalLM"],
            model_type="gemma2",
            hidden_size=3584,
            intermediate_size=14336,
            num_attention_heads=16,
            num_key_value_heads=8,
            head_dim=256,
            num_hidden_layers=42,
            vocab_size=256000,
            sliding_window=4096,
            query_pre_attn_scalar=256,
            max_position_embeddings=8192,
        ),
    ),
    "Gemma-3": (
        "google/gemma-3-12b-pt (text)",
        dict(
            architectures=["Gemma3ForCausalLM"],
            model_type="gemma3_text",
            hidden_size=3840,
            intermediate_size=15360,
            num_attention_heads=16,
            num_key_value_heads=8,
            head_dim=256,
            num_hidden_layers=48,
            vocab_size=262208,
            sliding_window=1024,
            max_position_embeddings=131072,
        ),
    ),
    "Phi-3": (
        "microsoft/Phi-3-mini-4k-instruct",
        dict(
            architectures=["Phi3ForCausalLM"],
            model_type="phi3",
            hidden_size=3072,
            intermediate_size=8192,
            num_attention_heads=32,
            num_key_value_heads=32,
            num_hidden_layers=32,
            vocab_size=32064,
            max_position_embeddings=4096,
            sliding_window=2047,
            pad_token_id=32000,
        ),
    ),
    "OLMo-2": (
        "allenai/OLMo-2-1124-7B",
        dict(
            architectures=["Olmo2ForCausalLM"],
            model_type="olmo2",
            hidden_size=4096,
            intermediate_size=11008,
            num_attention_heads=32,
            num_key_value_heads=32,
            num_hidden_layers=32,
            vocab_size=100352,
            max_position_embeddings=4096,
            pad_token_id=100277,
        ),
    ),
    "GPT-NeoX": (
        "EleutherAI/pythia-6.9b",
        dict(
            architectures=["GPTNeoXForCausalLM"],
            model_type="gpt_neox",
            hidden_size=4096,
            intermediate_size=16384,
            num_attention_heads=32,
            num_hidden_layers=32,
            vocab_size=50432,
            rotary_pct=0.25,
            max_position_embeddings=2048,
            use_parallel_residual=True,
        ),
    ),
    "GPT-2": (
        "openai-community/gpt2-xl",
        dict(
            architectures=["GPT2LMHeadModel"],
            model_type="gpt2",
            n_embd=1600,
            n_layer=48,
            n_head=25,
            vocab_size=50257,
            n_positions=1024,
        ),
    ),
}


def config_dir(root: Path, family: str) -> Path:
    d = root / re.sub(r"\W+", "_", family)
    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text(json.dumps(REAL[family][1]))
    return d


def dry_run(*args) -> dict:
    r = CliRunner().invoke(app, [*args, "--dry-run", "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_paper_counts_from_config_json_alone(tmp_path):
    plan = dry_run("finetune", "--model", str(config_dir(tmp_path, "Llama-2")), "--method", "bias")
    assert plan["trainable"] == 1626112 and plan["parameters_total"] == 6_738_149_376 + 1626112
    assert plan["optimizer_bytes"] == 8 * 1626112 and plan["gradient_bytes"] == 4 * 1626112
    plan = dry_run("finetune", "--model", str(config_dir(tmp_path, "LLaMA-1")), "--method", "adapter")
    assert plan["trainable"] == 1228830
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["config.json", "config.json"]  # wrote nothing


def test_finetune_dry_run_table_and_unsupported_adapter(tmp_path):
    r = CliRunner().invoke(app, ["finetune", "--model", str(config_dir(tmp_path, "Llama-2")), "--dry-run"])
    assert r.exit_code == 0 and "1,626,112" in r.stdout and "trainable" in r.stdout
    r = CliRunner().invoke(
        app, ["finetune", "--model", str(config_dir(tmp_path, "Qwen2.5")), "--method", "adapter", "--dry-run"]
    )
    assert r.exit_code != 0 and "llama" in str(r.exception) and "qwen2" in str(r.exception)


def test_rollout_dry_run_sizes_the_batch_from_the_kv_budget(tmp_path):
    d = config_dir(tmp_path, "Llama-2")
    plan = dry_run("rollout", "--split", "val_unseen", "--model", str(d), "--device", "cuda", "--memory-gb", "80")
    assert plan["weights_dtype"] == "bfloat16" and plan["kv_bytes_per_token"] == 2 * 32 * 32 * 128 * 2  # 0.5 MiB
    assert plan["weights_bytes"] == 2 * plan["parameters_total"]
    free = 0.85 * (80 * 2**30 - plan["weights_bytes"]) - plan["prefix_cache_bytes"]
    # each row: its key/value cache, plus the prompt's prefill activations and the draft logits (rows_per_call)
    tokens, prompt = plan["tokens_per_row"], plan["prompt_tokens_assumed"]
    extra = prompt * (4 * 4096 + 2 * 11008) * 2 + (1 + 8) * 32000 * 4
    per_row = (plan["kv_bytes_per_token"] + extra // tokens) * tokens
    assert plan["batch"] == min(256, int(free // per_row)) and plan["decoding"] == "loop"
    small = dry_run("rollout", "--split", "val_unseen", "--model", str(d), "--device", "cuda", "--memory-gb", "24")
    assert 1 <= small["batch"] < plan["batch"]
    gemma3 = dry_run(
        "rollout",
        "--split",
        "val_unseen",
        "--model",
        str(config_dir(tmp_path, "Gemma-3")),
        "--device",
        "cuda",
        "--memory-gb",
        "80",
    )
    assert gemma3["decoding"].startswith("generate (sliding window 1024")


def test_rollout_plan_batch_is_the_batch_the_rollout_runs(tmp_path, monkeypatch):
    """Issue 21: the plan had a memory formula of its own and could state a batch the run never used.
    A tiny model's plan for some memory says the episodes in flight that `navcot rollout` then takes
    (with that memory less the weights free once they are loaded)."""
    from navcot_cli.models.spec import BackendSpec, build_backend
    from navcot_cli.models.weights import placement
    from navcot_cli.models.weights.tiny import make_tiny_llama
    from navcot_cli.navigation.loop import _suggested_batch
    from navcot_cli.navigation.rollout import RolloutConfig

    texts = ["Instruction: walk to the door. Action: B.", "Instruction: turn left at the stairs. Action: C."]
    d = make_tiny_llama(
        tmp_path / "tiny", texts, vocab_size=300, hidden_size=32, num_layers=2, num_heads=2, intermediate_size=64
    )
    memory_gb, lookahead, prefix_mb = 0.02, 2, 0.5
    flags = ["--device", "cpu", "--memory-gb", str(memory_gb), "--lookahead", str(lookahead)]
    plan = dry_run("rollout", "--split", "val_unseen", "--model", str(d), *flags, "--prefix-cache-mb", str(prefix_mb))
    assert 1 < plan["batch"] < 256  # sized by the budget, not a bound

    spec = BackendSpec("hf", model=d, device="cpu", lookahead=lookahead, prefix_cache_mb=prefix_mb)
    backend = build_backend(spec)
    loaded = backend.load().model
    weights = sum(p.numel() * p.element_size() for p in loaded.parameters())
    assert weights == plan["weights_bytes"]
    monkeypatch.setattr(placement, "free_memory_bytes", lambda device: int(memory_gb * 2**30) - weights)
    assert _suggested_batch(backend, RolloutConfig().resolved()) == plan["batch"]


def readme_counts() -> dict[str, list[str]]:
    text = (Path(__file__).resolve().parents[2] / "docs" / "guide" / "any-model.md").read_text()
    rows = {}
    table = text.split("<!-- dry-run-table -->")[1].strip().split("\n\n")[0]  # up to the first blank line
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0] in REAL:
            rows[cells[0]] = cells[2:]
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("family", list(REAL))
def test_readme_dry_run_counts(tmp_path, family):
    """docs/guide/any-model.md's trainable parameters per method are what --dry-run prints (adapter: where peft
    has it)."""
    from navcot_cli.errors import NavcotError
    from navcot_cli.models.weights.peft_methods import MethodConfig
    from navcot_cli.models.weights.plan import finetune_plan

    d = config_dir(tmp_path, family)
    want = []
    for method in ("bias", "lora", "adapter", "full"):
        try:
            want.append(f"{finetune_plan(str(d), MethodConfig(method=method), device='cpu')['trainable']:,}")
        except NavcotError:
            want.append("-")
    assert readme_counts()[family] == want


def test_finetune_dry_run_says_whether_it_fits(tmp_path):
    """Issue 20: --memory-gb and a fit verdict; the weights' dtype under one key name in both plans;
    tokens_per_row spelled out."""
    d = str(config_dir(tmp_path, "Llama-2"))
    big = dry_run("finetune", "--model", d, "--method", "full", "--device", "cuda", "--memory-gb", "24")
    assert big["memory_bytes"] == 24 * 2**30 and big["total_bytes"] > big["memory_bytes"]
    assert big["fits"].startswith("no: needs ") and "--method lora or bias" in big["fits"], big["fits"]
    ok = dry_run("finetune", "--model", d, "--method", "bias", "--device", "cuda", "--memory-gb", "80")
    assert ok["total_bytes"] <= ok["memory_bytes"] and ok["fits"].startswith("yes: "), ok["fits"]
    ro = dry_run(
        "rollout",
        "--split",
        "val_unseen",
        "--model",
        d,
        "--device",
        "cuda",
        "--memory-gb",
        "80",
        "--max-new-tokens",
        "10",
        "--lookahead",
        "3",
    )
    assert "dtype" not in ro and "dtype" not in ok and ro["weights_dtype"] == ok["weights_dtype"] == "bfloat16"
    assert ro["tokens_per_row"] == ro["prompt_tokens_assumed"] + 10 * (1 + 3)
    assert ro["tokens_per_row_is"].startswith(f"{ro['prompt_tokens_assumed']} prompt (assumed) + 10 new x (1 + 3 ")
    r = CliRunner().invoke(app, ["finetune", "--model", d, "--dry-run", "--memory-gb", "-1"])
    assert r.exit_code != 0


def test_finetune_dry_run_says_it_plans_a_cpu_run_on_a_machine_without_a_gpu(tmp_path):
    """Issue 20: the plan defaulted to CPU fp32 without a word while its example means a GPU job."""
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU: auto plans for it")
    d = str(config_dir(tmp_path, "Llama-2"))
    r = CliRunner().invoke(app, ["finetune", "--model", d, "--dry-run", "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout.strip().splitlines()[-1])["device"] == "cpu"
    assert "plans a CPU run" in r.stderr and "--device cuda" in r.stderr, r.stderr
    r = CliRunner().invoke(app, ["finetune", "--model", d, "--dry-run", "--json", "--device", "cuda"])
    assert r.exit_code == 0 and "Note:" not in r.stderr
