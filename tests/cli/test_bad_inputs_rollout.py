"""Bad input to rollout and merge-rollouts.

Each case: one line, nothing touched (the rule: bad_input_world.py).
"""

from __future__ import annotations

import json
import shutil

import pytest
from bad_input_world import (
    VERIFY,
    VISUAL,
    D,
    check_one_line,
)

# (id, argv(p, out) -> tuple, a needle the one line must contain)
CASES = [
    (
        "rollout-verify-landmarks-of-another-split",
        lambda p, o: (*VERIFY(p, o), "--landmarks", p.landmarks_train),
        "names none of the 9 instructions of r2r val_unseen (of another split?)",
    ),
    (
        "rollout-verify-landmarks-empty",
        lambda p, o: (*VERIFY(p, o), "--landmarks", p.empty),
        "(it is empty): MEV would check nothing",
    ),
    (
        "rollout-openai-trickling-server",  # headers at once, then a byte a second: a socket timeout never fires
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--backend",
            "openai",
            "--base-url",
            p.trickle,
            "--server-timeout",
            "2",
            "--out",
            o / "p.json",
        ),
        "/v1/models: no answer for 2 s (no complete answer in time; --server-timeout 2 s)",
    ),
    # rollout
    (
        "rollout-onto-split",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--model", p.model, "--out", p.split),
        "R2R_val_unseen.json",
    ),
    (
        "rollout-reasoning-is-out",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--reasoning",
            o / "p.json",
        ),
        "same file",
    ),
    (
        "rollout-reasoning-onto-captions",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--captions",
            p.captions,
            "--out",
            o / "p.json",
            "--reasoning",
            p.captions,
        ),
        "captions.jsonl",
    ),
    (
        "rollout-openai-no-url",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--backend", "openai", "--out", o / "p.json"),
        "--base-url",
    ),
    (
        "rollout-server-refuses-the-request",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--backend",
            "openai",
            "--base-url",
            p.server,
            "--server",
            "vllm",
            "--out",
            o / "p.json",
        ),
        "HTTP 500: top_k must be >= 0, got -1",
    ),
    (
        "rollout-closed-port",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--backend",
            "openai",
            "--base-url",
            "http://127.0.0.1:9/v1",
            "--out",
            o / "p.json",
        ),
        "http://127.0.0.1:9/v1/models: nothing answers there",
    ),
    (
        "rollout-not-a-model",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--model", p.not_model, "--out", o / "p.json"),
        "not a model folder",
    ),
    (
        "rollout-shard",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--shard",
            "3/2",
        ),
        "--shard",
    ),
    (
        "rollout-max-moves-0",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--max-moves",
            "0",
        ),
        "--max-moves",
    ),
    (
        "rollout-adapter-is-file",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--adapter",
            p.a_file,
            "--out",
            o / "p.json",
        ),
        "a_file.txt",
    ),
    (
        "rollout-other-prompts",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--adapter",
            p.run,
            "--out",
            o / "p.json",
        ),
        "--style mapgpt in training",
    ),
    # a separate verifier (--verifier-model/--verifier-adapter): checked before either model loads
    (
        "rollout-verifier-without-verify",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--verifier-model",
            p.model,
            "--out",
            o / "p.json",
        ),
        "--verifier-model/--verifier-adapter (the backend TFV and MEV ask) needs --select verify",
    ),
    ("rollout-verifier-missing", lambda p, o: (*VERIFY(p, o), "--verifier-model", p.root / "none"), "--verifier-model"),
    (
        "rollout-verifier-adapter-missing",
        lambda p, o: (*VERIFY(p, o), "--verifier-adapter", p.root / "none"),
        "--verifier-adapter",
    ),
    ("rollout-verifier-is-file", lambda p, o: (*VERIFY(p, o), "--verifier-model", p.a_file), "a_file.txt: is a file"),
    (
        "rollout-verifier-learnt-no-verifying",  # tiny_run learnt dap only
        lambda p, o: (*VERIFY(p, o), "--verifier-adapter", p.tiny_run),
        "field 'prompt.tasks': the verifier was trained on dap, neither tfv nor mev",
    ),
    (
        "rollout-verifier-other-base",
        lambda p, o: (*VERIFY(p, o), "--verifier-model", p.tiny_other, "--verifier-adapter", p.tiny_run),
        "but --verifier-model",
    ),
    (
        "rollout-verifier-cut-weights",
        lambda p, o: (*VERIFY(p, o), "--verifier-model", p.cut_weights),
        "--verifier-model",
    ),
    ("rollout-verifier-vlm", lambda p, o: (*VERIFY(p, o), "--verifier-model", p.vlm), "a vision-language model"),
    (
        "rollout-verifier-adapter-on-a-server",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--backend",
            "openai",
            "--base-url",
            "http://127.0.0.1:9/v1",
            *("--temperature", "1", "--samples", "2", "--select", "verify"),
            *("--verifier-adapter", p.tiny_run, "--out", o / "p.json"),
        ),
        "--verifier-adapter needs --backend hf",
    ),
    (
        "rollout-unknown-scan",
        lambda p, o: ("rollout", *D(p.w_scan), "--split", "val_unseen", "--model", p.model, "--out", o / "p.json"),
        "noSuchScan",
    ),
    (
        "rollout-batch-0",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--batch-size",
            "0",
        ),
        "--batch-size",
    ),
    (
        "rollout-adapter-unfinished",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_base,
            "--adapter",
            p.unfinished_run,
            "--out",
            o / "p.json",
        ),
        "unfinished_run: an unfinished `navcot finetune` run (no ",
    ),
    (
        "rollout-adapter-unfinished-sub",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_base,
            "--adapter",
            p.unfinished_run / "adapter",
            "--out",
            o / "p.json",
        ),
        "run_card.json: training stopped",
    ),
    (
        "rollout-adapter-bad-card",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_base,
            "--adapter",
            p.badcard_run,
            "--out",
            o / "p.json",
        ),
        "badcard_run/run_card.json:1: not valid JSON",
    ),
    (
        "rollout-adapter-other-base",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_other,
            "--adapter",
            p.tiny_run,
            "--out",
            o / "p.json",
        ),
        "tiny_run/run_card.json: field 'base_model'",
    ),
    (
        "rollout-lora-other-base",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_wide,
            "--adapter",
            p.lora_run,
            "--out",
            o / "p.json",
        ),
        "lora_run/run_card.json: field 'base_model'",
    ),
    (
        "rollout-lone-lora-other-shape",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_wide,
            "--adapter",
            p.lone_lora,
            "--out",
            o / "p.json",
        ),
        "lone_lora/adapter_model.safetensors: tensor 'base_model.model.model.layers.0.self_attn.",
    ),
    (
        "rollout-lone-bias-other-shape",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_wide,
            "--adapter",
            p.lone_bias,
            "--out",
            o / "p.json",
        ),
        "but --model ",
    ),
    (
        "rollout-cut-weights",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--model", p.cut_weights, "--out", o / "p.json"),
        "cut_weights: model.safetensors: cut short",
    ),
    (
        "rollout-garbage-weights",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.garbage_weights,
            "--out",
            o / "p.json",
        ),
        "garbage_weights: model.safetensors: not a safetensors file",
    ),
    (
        "rollout-config-only",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--model", p.config_only, "--out", o / "p.json"),
        "config_only: holds no weights",
    ),
    (
        "rollout-no-tokenizer",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.no_tokenizer,
            "--out",
            o / "p.json",
        ),
        "no_tokenizer: holds no tokenizer",
    ),
    (
        "rollout-threads-huge",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--threads",
            "100000",
        ),
        "--threads 100000: ",
    ),
    (
        "rollout-memory-negative",
        lambda p, o: ("rollout", "--model", p.model, "--dry-run", "--memory-gb", "-5"),
        "--memory-gb",
    ),
    (
        "rollout-memory-nan",
        lambda p, o: ("rollout", "--model", p.model, "--dry-run", "--memory-gb", "nan"),
        "--memory-gb",
    ),
    # merge-rollouts
    ("merge-missing-part", lambda p, o: ("merge-rollouts", p.root / "shard0.json", "--out", o / "m.json"), "shard0"),
    ("merge-onto-part", lambda p, o: ("merge-rollouts", p.preds, "--out", p.preds), "preds.json"),
    (
        "rollout-max-new-tokens-huge",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_base,
            "--max-new-tokens",
            "10000000",
            "--out",
            o / "p.json",
        ),
        "--max-new-tokens 10000000: the model's context holds",
    ),
    (
        "rollout-images-text-model",
        lambda p, o: (*VISUAL["rollout"](p, o)[:-2], "--model", p.model),
        "needs a vision-language model",
    ),
    (
        "rollout-image-run-on-captions",
        lambda p, o: (*VISUAL["rollout"](p, o), "--adapter", p.vlm_run, "--observations", "captions"),
        "--observations images in training, captions here",
    ),
    (  # a server takes images on chat only: refused before /v1/models is asked (nothing listens there)
        "rollout-images-server-completions",
        lambda p, o: (*VISUAL["rollout"](p, o)[:-2], "--backend", "openai", "--base-url", "http://127.0.0.1:9/v1"),
        "--observations images|both needs --api chat",
    ),
    (
        "rollout-max-request-mb-local",
        lambda p, o: (*VISUAL["rollout"](p, o), "--max-request-mb", "5"),
        "--max-request-mb needs --backend openai",
    ),
    (
        "rollout-image-run-other-size",
        lambda p, o: (*VISUAL["rollout"](p, o), "--adapter", p.vlm_run, "--image-size", "64"),
        "--image-size 32 in training, 64 here",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_touches_nothing(navcot, inputs, tmp_path, monkeypatch, case):
    check_one_line(navcot, inputs, tmp_path, monkeypatch, case)


def test_an_adapter_is_refused_on_its_base_re_initialised_in_place(navcot, inputs, tmp_path):
    """The run card records the base by content: the same folder holding other weights (init-model
    --overwrite, another seed) is another base, for rollout and export alike; the true base passes."""
    from navcot_cli.models.weights.tiny import make_tiny_llama
    from navcot_cli.models.weights.trained_runs import check_trained_runs, read_trained_run
    from navcot_cli.training.finetune import FinetuneConfig, finetune

    base, run = tmp_path / "base", tmp_path / "run"
    shutil.copytree(inputs.tiny_base, base)
    finetune(
        FinetuneConfig(
            model=str(base), out=str(run), train=str(inputs.sft), max_steps=1, global_batch=2, micro_batch=2, quiet=True
        )
    )
    card = json.loads((run / "run_card.json").read_text())
    assert card["base_model"]["path"] == str(base.resolve()) and card["base_model"]["sha256"].startswith("sha256:")
    check_trained_runs(base, run)  # its own base passes
    assert read_trained_run(run).base_hash == card["base_model"]["sha256"]
    texts = [r["prompt"] + r["completion"] for r in map(json.loads, inputs.sft.read_text().splitlines())]
    make_tiny_llama(
        base,
        texts,
        vocab_size=300,
        hidden_size=32,
        num_layers=2,
        num_heads=2,
        intermediate_size=64,
        seed=1,
        overwrite=True,
    )  # re-initialised in place: same path, same shape
    for argv in (
        (
            "rollout",
            "--data-dir",
            inputs.world,
            "--split",
            "val_unseen",
            "--model",
            base,
            "--adapter",
            run,
            "--out",
            tmp_path / "p.json",
        ),
        ("export", run, "--out", tmp_path / "e"),
    ):
        r = navcot(*argv)
        lines = r.err.strip().splitlines()
        assert r.code == 1 and len(lines) == 1 and "Traceback" not in r.err, r.err
        assert "run_card.json: field 'base_model'" in lines[0] and str(base) in lines[0], lines[0]
    assert not (tmp_path / "p.json").exists() and not (tmp_path / "e").exists()


def test_a_trickling_server_ends_at_the_deadline(navcot, inputs, tmp_path):
    """A server that sends its headers, then a byte a second: the rollout ends at --server-timeout, not when
    (or if) the answer completes."""
    import time

    t0 = time.monotonic()
    r = navcot(
        "rollout",
        *D(inputs.world),
        "--split",
        "val_unseen",
        "--backend",
        "openai",
        "--base-url",
        inputs.trickle,
        "--server-timeout",
        "2",
        "--out",
        tmp_path / "p.json",
    )
    took = time.monotonic() - t0
    assert r.code == 1 and r.err.strip().startswith(f"Error: {inputs.trickle}/models: no answer for 2 s"), r.err
    assert took < 6, f"{took:.1f} s"


def test_a_lone_adapter_fits_its_own_base(inputs):
    """The shape check of an adapter kept without its run card refuses nothing that fits."""
    from navcot_cli.models.weights.trained_runs import check_trained_runs

    assert check_trained_runs(inputs.tiny_base, inputs.lone_lora) == []
    assert check_trained_runs(inputs.tiny_base, inputs.lone_bias) == []
