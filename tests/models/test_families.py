"""The model families a VLN researcher brings, each as a tiny random config built offline.

Every cell of docs/guide/any-model.md's family table comes from here: the local backend's answers equal
transformers' own `generate` token for token (prefix cache and drafts on and off) through our
loop or, where the loop does not serve the family, through the generate-based path; bias, lora
and full train on every family (one optimizer step moves the trainable tensors, the saved run
reloads to the same logits); adapter trains where peft's adaption prompt supports the family and
is refused in one line elsewhere. A family that is refused anywhere fails the matrix.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.models import get_backend  # noqa: E402
from navcot_cli.models.weights.peft_methods import METHODS, MethodConfig, adapter_families, apply_method  # noqa: E402
from navcot_cli.models.weights.trained_runs import load_trained, save_trained  # noqa: E402

V = 300  # the byte-level tokenizer: 256 bytes + specials + merges
COMMON = dict(
    vocab_size=V,
    hidden_size=32,
    intermediate_size=64,
    num_hidden_layers=2,
    num_attention_heads=4,
    num_key_value_heads=4,
    max_position_embeddings=256,
    bos_token_id=1,
    eos_token_id=2,
    pad_token_id=3,
)
LLAMA3_ROPE = {
    "rope_type": "llama3",
    "rope_theta": 500000.0,
    "factor": 8.0,
    "low_freq_factor": 1.0,
    "high_freq_factor": 4.0,
    "original_max_position_embeddings": 64,
}
# family -> (model_type, what sets it apart); windows as in the real checkpoints
FAMILIES = {
    "Llama-2": ("llama", {}),
    "Llama-3.x": ("llama", dict(num_key_value_heads=2, rope_parameters=LLAMA3_ROPE)),
    "Qwen2.5": ("qwen2", dict(num_key_value_heads=2)),
    "Qwen3": ("qwen3", dict(num_key_value_heads=2, head_dim=8)),
    "Mistral v0.1": ("mistral", dict(num_key_value_heads=2, sliding_window=4096)),
    "Mistral v0.3": ("mistral", dict(num_key_value_heads=2, sliding_window=None)),
    "Gemma-2": ("gemma2", dict(num_key_value_heads=2, head_dim=8, sliding_window=4096)),
    "Gemma-3": ("gemma3_text", dict(num_key_value_heads=2, head_dim=8, sliding_window=512)),
    "Phi-3": ("phi3", dict(sliding_window=2047)),
    "OLMo-2": ("olmo2", {}),
    "GPT-NeoX": ("gpt_neox", dict(rotary_pct=0.25)),
    "GPT-2": ("gpt2", dict(n_positions=256)),
}
NAVCOT_TOKENS = 1100  # a NavCoT step prompt (~1,000 tokens) + 64 new: which window the rollout outgrows
TEXTS = [
    "Input: Instruction: walk to the kitchen and stop. Observation: [A. stop, B. go forward to <a door>]."
    " Output: Imagination: door. Filtered observation: B matches the imagination. Action: B."
] * 20
PROMPTS = [
    "Input: Instruction: walk to the kitchen and stop. Observation: [A. stop, B. go forward",
    "Input: Instruction: walk to the kitchen and stop. Output:",
    "door",
    "Action:",
]


@pytest.fixture(scope="module")
def family_dirs(tmp_path_factory):
    from transformers import AutoConfig, AutoModelForCausalLM

    from navcot_cli.models.weights.tiny import make_tiny_llama

    root = tmp_path_factory.mktemp("families")
    tok = make_tiny_llama(root / "tok", TEXTS, vocab_size=V, hidden_size=16, num_layers=1, seed=0)
    dirs = {}
    for k, (name, (model_type, extra)) in enumerate(FAMILIES.items()):
        torch.manual_seed(k)
        cfg = AutoConfig.for_model(model_type, **{**COMMON, **extra})
        d = root / re.sub(r"\W+", "_", name)
        model = AutoModelForCausalLM.from_config(cfg)
        with torch.no_grad():  # wider than the 0.02 init, so different prompts get different answers
            for p in model.parameters():
                if p.dim() > 1:
                    p.normal_(0, 0.3)
        model.save_pretrained(d)
        for f in tok.glob("tokenizer*"):
            (d / f.name).write_bytes(f.read_bytes())
        (d / "special_tokens_map.json").write_bytes((tok / "special_tokens_map.json").read_bytes()) if (
            tok / "special_tokens_map.json"
        ).exists() else None
        dirs[name] = d
    return dirs


def _reference(lm, prompts, n):
    """transformers' own generate, one prompt at a time: the definition of the right answer."""
    out = []
    for p in prompts:
        enc = lm.tok(p, return_tensors="pt")
        with torch.no_grad():
            gcfg = transformers.GenerationConfig(
                max_new_tokens=n, do_sample=False, pad_token_id=lm.tok.pad_token_id, eos_token_id=lm.tok.eos_token_id
            )
            ids = lm.model.generate(**enc, generation_config=gcfg)
        new = ids[0, enc["input_ids"].shape[1] :].tolist()
        if lm.tok.eos_token_id in new:
            new = new[: new.index(lm.tok.eos_token_id)]
        out.append(lm.tok.decode(new, skip_special_tokens=True))
    return out


def rollout_path(family: str) -> str:
    """What docs/guide/any-model.md's rollout column says: our loop for NavCoT-length sequences, or generate."""
    window = FAMILIES[family][1].get("sliding_window")
    return "fast loop" if window is None or window >= NAVCOT_TOKENS else f"fast loop to {window} tokens, then generate"


def test_mini_conv_is_an_lfm2_hybrid_whose_rollout_decodes_as_generate(tmp_path):
    """init-model's mini-conv: mini's width in transformers' LFM2 family, two convolutions of kernel 12, then two
    attention layers (the imagination is two hops: the history's landmark, then the one after it in the
    instruction); the rollout backend serves it with transformers' generate (our loop knows attention only)."""
    from navcot_cli.models.weights.tiny import SIZES, make_tiny_llama

    lm = get_backend("hf", model_path=make_tiny_llama(tmp_path / "m", TEXTS, **SIZES["mini-conv"]), device="cpu")
    c = lm.model.config
    assert c.model_type == "lfm2" and c.conv_L_cache == 12
    assert c.layer_types == ["conv", "conv", "full_attention", "full_attention"]
    assert (c.hidden_size, c.intermediate_size, c.num_attention_heads) == (64, 128, 2)
    assert "conv layers" in lm.why_slow
    assert [g.text for g in lm.generate(PROMPTS, 6)] == _reference(lm, PROMPTS, 6)


@pytest.mark.parametrize("family", list(FAMILIES))
def test_rollout_backend_matches_generate(family_dirs, family):
    lm = get_backend("hf", model_path=family_dirs[family], device="cpu", block=4, lookahead=4)
    assert lm.why_slow is None, f"{family}: our loop's feature test failed: {lm.why_slow}"
    assert lm.decoding(40, 8) == "loop"
    want = _reference(lm, PROMPTS, 8)
    assert len(set(want)) > 1  # different answers: the comparison can fail
    for cache_on, drafts in ((True, 4), (False, 4), (True, 0), (False, 0)):
        store = lm.store
        lm.store, lm.lookahead = (store if cache_on else None), drafts
        got = [g.text for g in lm.generate(PROMPTS, 8)]
        lm.store = store
        assert got == want, (family, cache_on, drafts)
    assert lm.store.hit_tokens > 0  # the second pass reused the first one's prefixes


def test_a_window_shorter_than_the_sequence_decodes_with_generate(family_dirs, tmp_path, capsys):
    """Gemma-3 / Mistral with a window the sequence outgrows: same answers through the generate path."""
    import json
    import shutil

    d = tmp_path / "gemma3-w8"
    shutil.copytree(family_dirs["Gemma-3"], d)
    cfg = json.loads((d / "config.json").read_text())
    (d / "config.json").write_text(json.dumps({**cfg, "sliding_window": 8}))
    lm = get_backend("hf", model_path=d, device="cpu")
    assert lm.decoding(30, 8) == "generate" and lm.decoding(2, 0) == "loop"
    want = _reference(lm, PROMPTS, 8)
    assert [g.text for g in lm.generate(PROMPTS, 8)] == want
    assert "sliding window 8" in capsys.readouterr().err


def test_generate_path_keeps_the_letter_constraint_and_per_row_stop(family_dirs):
    """The fallback answers as the loop does, letters and stop strings included."""
    lm = get_backend("hf", model_path=family_dirs["Llama-2"], device="cpu")
    prompts = [p + " Action:" for p in PROMPTS] + PROMPTS
    letters = [["A", "B"], ["A", "C"], ["B"], ["A", "B", "C"]] * 2
    loop = lm.generate(prompts, 10, stop=["door"], letters=letters)
    lm.why_slow = "forced for the test"
    slow = lm.generate(prompts, 10, stop=["door"], letters=letters)
    assert slow == loop
    assert any(g.constrained for g in loop) and all(re.fullmatch(r"\s*[A-C]\.?", g.text) for g in loop[:4])
    assert lm.pick_letter(prompts[:4], letters[:4]) == [g.text.strip(" .") for g in loop[:4]]


def test_oom_halves_the_rows_and_goes_on(family_dirs, monkeypatch, capsys):
    from navcot_cli.models.decoding import prefix_cache

    lm = get_backend("hf", model_path=family_dirs["Qwen2.5"], device="cpu", prefix_cache_mb=0)
    want = lm.generate(PROMPTS * 2, 6)
    real, widths = prefix_cache.generate_greedy, []

    def small_device(model, prompts, *a, **k):
        widths.append(len(prompts))
        if len(prompts) > 2:
            raise torch.OutOfMemoryError("CUDA out of memory (simulated)")
        return real(model, prompts, *a, **k)

    monkeypatch.setattr(prefix_cache, "generate_greedy", small_device)
    assert lm.generate(PROMPTS * 2, 6) == want
    assert widths[:3] == [8, 4, 2] and lm.batch_size == 2
    assert "at most 2 rows" in capsys.readouterr().err


@pytest.mark.parametrize("family", list(FAMILIES))
def test_finetune_methods(family_dirs, family, tmp_path):
    from transformers import AutoModelForCausalLM

    ids = torch.randint(4, V, (2, 12), generator=torch.Generator().manual_seed(0))
    for method in METHODS:
        model = AutoModelForCausalLM.from_pretrained(family_dirs[family], dtype=torch.float32)
        cfg = MethodConfig(method=method, adapter_len=4, adapter_layers=2)
        if method == "adapter" and model.config.model_type not in adapter_families():
            with pytest.raises(NavcotError, match="supports the model types .*llama") as e:
                apply_method(model, cfg)
            assert "\n" not in str(e.value)
            continue
        model = apply_method(model, cfg)
        trainable = {n: p.detach().clone() for n, p in model.named_parameters() if p.requires_grad}
        assert len(trainable) > 0 and (method == "full") == (len(trainable) == len(list(model.parameters())))
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
        loss = model(input_ids=ids, labels=ids).loss
        assert torch.isfinite(loss)
        loss.backward()
        opt.step()
        moved = [n for n, p in model.named_parameters() if p.requires_grad and not torch.equal(p, trainable[n])]
        assert moved, (family, method)
        model.eval()
        with torch.no_grad():
            want = model(input_ids=ids).logits
        save_trained(model, tmp_path / method, cfg, base_model=str(family_dirs[family]))
        transformers.AutoTokenizer.from_pretrained(family_dirs[family]).save_pretrained(tmp_path / method / "tokenizer")
        back, _ = load_trained(tmp_path / method, dtype=torch.float32)
        with torch.no_grad():
            assert torch.allclose(back(input_ids=ids).logits, want, atol=1e-5), (family, method)


def readme_family_table() -> dict[str, list[str]]:
    text = (Path(__file__).resolve().parents[2] / "docs" / "guide" / "any-model.md").read_text()
    rows = {}
    table = text.split("<!-- family-table -->")[1].strip().split("\n\n")[0]  # up to the first blank line
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0] in FAMILIES:
            rows[cells[0]] = cells[1:]
    return rows


def test_readme_family_table_says_what_these_tests_show():
    supported = adapter_families()
    want = {
        f: ["yes", "yes", "yes" if mt in supported else "no (peft)", "yes", rollout_path(f)]
        for f, (mt, _) in FAMILIES.items()
    }
    assert readme_family_table() == want
