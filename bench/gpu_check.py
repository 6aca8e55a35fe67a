"""One-command GPU check: a 7B-shaped Llama, random bf16 weights made on the device, no downloads.

    PYTHONPATH=src python bench/gpu_check.py [--data-dir DIR] [--episodes 256]   # one 80 GB GPU, < 8 min
    PYTHONPATH=src python bench/gpu_check.py --tiny                             # CPU, seconds (the tests)

Prints ONE JSON line:
  rollout   decisions/s on the same episodes (real R2R val_unseen prompts from --data-dir, else the
            synthetic world) for three loops, with peak GPU memory each:
              ours            our decoding loop (prefix cache, grouped prefill, drafts), batch from the KV budget
              generate        transformers' `generate` with the same letter constraint and per-row stop
                              (the local backend's fallback path), same batch
              released_style  the released NavCoT loop (bench/bench_rollout.py): fixed batches of 32
                              run to their slowest episode, always 64 new tokens, no constraint
            and how many trajectories agree with ours (random weights: near-ties in bf16 can differ);
  train     bias-tuning optimizer steps/s at global batch 16 x 400 tokens (micro-batch 4, gradient
            checkpointing on, bf16 autocast, AdamW on fp32 trainables) and peak memory.
A random model never writes "Action:", so every decision runs to the full token budget and is then
resolved by scoring the letters: the timings are an upper bound on a trained model's work per decision.

It needs only what the GPU machine has: torch, transformers (5.17 there, older than ours: the
backend's load-time feature test picks our loop or the generate path), peft, accelerate, numpy and
the standard library -- no scipy, no datasets, no network. Nothing here scores trajectories.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

LLAMA_7B = dict(
    hidden_size=4096,
    intermediate_size=11008,
    num_hidden_layers=32,
    num_attention_heads=32,
    num_key_value_heads=32,
    vocab_size=32000,
    max_position_embeddings=4096,
    rms_norm_eps=1e-5,
)
TINY = dict(
    hidden_size=64,
    intermediate_size=128,
    num_hidden_layers=2,
    num_attention_heads=4,
    num_key_value_heads=4,
    vocab_size=1024,
    max_position_embeddings=4096,
)


def find_data(arg: Path | None) -> Path | None:
    from navcot_cli.datadir import find_data_dir

    if arg is not None:
        return arg
    return find_data_dir(REPO, extra=(REPO / "shared" / "data",), need=("connectivity", "R2R"))


def make_model(shape: dict, device: str, dtype, tok_len: int, seed: int = 0):
    """A LlamaForCausalLM with random weights, built directly on `device` in `dtype`."""
    import torch
    from transformers import LlamaConfig, LlamaForCausalLM

    torch.manual_seed(seed)
    cfg = LlamaConfig(
        **{**shape, "vocab_size": max(shape["vocab_size"], tok_len)}, bos_token_id=1, eos_token_id=2, pad_token_id=3
    )
    default = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        with torch.device(device):
            model = LlamaForCausalLM(cfg)
    finally:
        torch.set_default_dtype(default)
    return model.eval()


def drive(builder, backend, episodes, cfg, batch: int):
    """Our rollout's episode loop (navigation.loop.run_rollout without the writer or the scorer)."""
    from collections import deque

    from navcot_cli.navigation.agent import step_batch

    pending, active, trajs, decisions = deque(episodes), [], {}, 0
    while pending or active:
        while pending and len(active) < batch:
            active.append(builder.start(*pending.popleft()))
        decisions += step_batch(builder, backend, active, cfg)
        for r in [r for r in active if r.done]:
            trajs[r.ep.instr_id] = r.trajectory
        active = [r for r in active if not r.done]
    return trajs, decisions


class Peak:
    """Wall time and peak device memory of a block."""

    def __init__(self, torch, device: str):
        self.torch, self.cuda = torch, device.startswith("cuda")

    def __enter__(self):
        if self.cuda:
            self.torch.cuda.synchronize()
            self.torch.cuda.reset_peak_memory_stats()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        if self.cuda:
            self.torch.cuda.synchronize()
        self.seconds = time.perf_counter() - self.t0
        self.peak_gb = round(self.torch.cuda.max_memory_allocated() / 2**30, 2) if self.cuda else None
        return False


def train_steps(model, tok_len: int, device: str, steps: int, global_batch: int, micro: int, tokens: int) -> dict:
    """Bias tuning as `navcot finetune` does it: fp32 trainables, bf16 autocast, checkpointing, AdamW."""
    import torch

    from navcot_cli.models.weights.peft_methods import MethodConfig, apply_method

    model = apply_method(model, MethodConfig(method="bias"))
    for p in model.parameters():
        if p.requires_grad and p.dtype != torch.float32:
            p.data = p.data.float()
    model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
    model.enable_input_require_grads()
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-3, betas=(0.9, 0.95), weight_decay=0.02)
    g = torch.Generator().manual_seed(0)
    cuda = device.startswith("cuda")

    def step():
        for _ in range(global_batch // micro):
            ids = torch.randint(4, tok_len, (micro, tokens), generator=g).to(device)
            with torch.autocast("cuda" if cuda else "cpu", dtype=torch.bfloat16, enabled=cuda):
                logits = model(input_ids=ids).logits.float()
                loss = torch.nn.functional.cross_entropy(
                    logits[:, :-1].reshape(-1, logits.size(-1)), ids[:, 1:].reshape(-1)
                ) / (global_batch // micro)
            loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 2.0)
        opt.step()
        opt.zero_grad(set_to_none=True)
        return float(loss)

    step()  # warm-up: allocator, kernels
    with Peak(torch, device) as pk:
        losses = [step() for _ in range(steps)]
    return {
        "steps_per_s": round(steps / pk.seconds, 3),
        "seconds": round(pk.seconds, 2),
        "peak_gb": pk.peak_gb,
        "global_batch": global_batch,
        "micro_batch": micro,
        "tokens": tokens,
        "gradient_checkpointing": True,
        "trainable": sum(p.numel() for p in params),
        "loss_finite": all(x == x for x in losses),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="a tiny Llama on CPU, a few episodes (the tests)")
    ap.add_argument(
        "--data-dir", type=Path, help="data folder with connectivity/ and R2R/ (else shared/data, else synthetic)"
    )
    ap.add_argument("--episodes", type=int, help="val_unseen episodes (default 256; --tiny 6)")
    ap.add_argument("--new-tokens", type=int, help="token budget per decision (default 64; --tiny 8)")
    ap.add_argument("--train-steps", type=int, help="timed optimizer steps (default 5; --tiny 2)")
    ap.add_argument("--skip", default="", help="comma list of phases to skip: ours,generate,released_style,train")
    a = ap.parse_args(argv)

    import torch
    import transformers
    from bench_rollout import ReleasedStyleGenerate, released_loop

    from navcot_cli.env import NavGraphs
    from navcot_cli.models.backends.hf_local import TransformersBackend
    from navcot_cli.models.weights.tiny import train_tokenizer
    from navcot_cli.navigation.agent import AgentSteps
    from navcot_cli.navigation.loop import select_episodes
    from navcot_cli.navigation.rollout import RolloutConfig
    from navcot_cli.text.captions import CaptionStore

    t_all = time.perf_counter()
    device = "cpu" if a.tiny else "cuda"
    if device == "cuda" and not torch.cuda.is_available():
        sys.exit("gpu_check: no CUDA device (use --tiny for the CPU check)")
    episodes_n = a.episodes or (6 if a.tiny else 256)
    new_tokens = a.new_tokens or (8 if a.tiny else 64)
    skip = set(filter(None, a.skip.split(",")))
    tmp = Path(tempfile.mkdtemp(prefix="gpu_check_"))
    data = find_data(a.data_dir)
    source = "r2r"
    if data is None:
        from navcot_cli.datasets.synthetic import make_synthetic_world

        data, source = tmp / "synthetic", "synthetic"
        make_synthetic_world(data, val_paths=max(1, episodes_n // 3 + 1))

    cfg = RolloutConfig(split="val_unseen", limit=episodes_n, max_new_tokens=new_tokens, quiet=True).resolved()
    builder = AgentSteps(NavGraphs.from_data_dir(data), CaptionStore.open(cfg.captions, data_dir=data), cfg)
    episodes = select_episodes(data, cfg)
    # a tokenizer trained on the prompts themselves (no download): real text, an in-domain BPE
    first = [builder.prompt(r, builder.options(r)) for r in (builder.start(k, e) for k, e in episodes)]
    tok = train_tokenizer(first + [e.instruction for _, e in episodes], vocab_size=(1024 if a.tiny else 32000))
    prompt_tokens = [len(x) for x in tok(first)["input_ids"]]

    dtype = torch.float32 if a.tiny else torch.bfloat16
    with Peak(torch, device) as pk:
        model = make_model(TINY if a.tiny else LLAMA_7B, device, dtype, len(tok))
    made = {"seconds": round(pk.seconds, 1), "parameters": sum(p.numel() for p in model.parameters())}
    ours = TransformersBackend.from_model(model, tok, name="hf:random-llama-7b-shape")
    batch = ours.suggested_batch(max(prompt_tokens), new_tokens)
    out = {
        "device": torch.cuda.get_device_name() if device == "cuda" else platform.processor() or "cpu",
        "python": platform.python_version(),
        "torch": torch.__version__,
        "transformers": transformers.__version__,
        "model": "LlamaForCausalLM, LLaMA-2-7B shape, random weights" if not a.tiny else "tiny Llama, random",
        "dtype": str(dtype).removeprefix("torch."),
        "made": made,
        "data": source,
        "episodes": len(episodes),
        "new_tokens": new_tokens,
        "prompt_tokens": {
            "min": min(prompt_tokens),
            "max": max(prompt_tokens),
            "mean": round(sum(prompt_tokens) / len(prompt_tokens), 1),
        },
        "batch": batch,
        "decoding": "loop" if ours.why_slow is None else f"generate ({ours.why_slow})",
    }
    rollout, trajs = {}, {}
    loops = [("ours", lambda: drive(builder, ours, episodes, cfg, batch))]
    slow = TransformersBackend.from_model(model, tok, name="hf:generate", prefix_cache_mb=0, lookahead=0)
    slow.why_slow = "bench: transformers' generate"
    loops.append(("generate", lambda: drive(builder, slow, episodes, cfg, batch)))
    released = ReleasedStyleGenerate(TransformersBackend.from_model(model, tok, name="hf:released", prefix_cache_mb=0))
    loops.append(("released_style", lambda: released_loop(builder, released, episodes, cfg, new_tokens=new_tokens)[:2]))
    for name, run in loops:
        if name in skip:
            continue
        with torch.inference_mode(), Peak(torch, device) as pk:
            trajs[name], decisions = run()
        rollout[name] = {
            "decisions": decisions,
            "seconds": round(pk.seconds, 2),
            "decisions_per_s": round(decisions / pk.seconds, 3),
            "peak_gb": pk.peak_gb,
        }
    if "ours" in trajs:
        for name in trajs:
            if name != "ours":
                rollout[name]["same_trajectories_as_ours"] = sum(
                    trajs[name].get(k) == v for k, v in trajs["ours"].items()
                )
                rollout[name]["speed_vs_ours"] = round(
                    rollout[name]["decisions_per_s"] / rollout["ours"]["decisions_per_s"], 3
                )
    out["rollout"] = rollout
    ours.tok.padding_side = "right"  # ReleasedStyleGenerate set left padding on the shared tokenizer
    if "train" not in skip:
        del ours, slow, released
        if device == "cuda":
            torch.cuda.empty_cache()
        out["train"] = train_steps(
            model,
            len(tok),
            device,
            a.train_steps or (2 if a.tiny else 5),
            global_batch=4 if a.tiny else 16,
            micro=2 if a.tiny else 4,
            tokens=32 if a.tiny else 400,
        )
    out["wall_s"] = round(time.perf_counter() - t_all, 1)
    print(json.dumps(out), flush=True)
    return out


if __name__ == "__main__":
    main()
