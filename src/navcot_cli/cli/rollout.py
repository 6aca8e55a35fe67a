"""`navcot rollout`, `navcot merge-rollouts` and `navcot data synthetic`."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app, data_app
from .tables import print_metrics
from .options import DataDir, Dataset, Json, Overwrite, Quiet, Seed, Split

from ..errors import NavcotError


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise NavcotError(f"--shard {text!r}: expected i/n, e.g. 0/4") from None
    return i, n


@app.command("rollout")
def rollout(
    split: Split,
    out: Annotated[Path, typer.Option("--out", help="Predictions file to write (R2R submission JSON).")],
    model: Annotated[Optional[Path], typer.Option("--model", help="Local causal LM folder (transformers backend).")] = None,
    adapter: Annotated[Optional[Path], typer.Option("--adapter", help="peft adapter (or full model) folder from `navcot finetune`.")] = None,
    reasoning: Annotated[Optional[Path], typer.Option("--reasoning", help="Also write one JSON line per step (options, raw output, parsed CoT, action).")] = None,
    mode: Annotated[str, typer.Option("--mode", help="navcot (CoT), dap (direct action), zero-shot, llm-clip (imagination picks the option by text similarity).")] = "navcot",
    dataset: Dataset = "r2r",
    data_dir: DataDir = None,
    captions: Annotated[str, typer.Option("--captions", help="Caption source: langnav, navgpt, navcot:DIR or a canonical captions JSONL.")] = "langnav",
    template: Annotated[Optional[str], typer.Option("--template", help="Prompt template (default from the mode): navcot, navcot-released, dap, zero-shot-cot.")] = None,
    style: Annotated[str, typer.Option("--style", help="Direction wording: navcot, mapgpt, navcot-released.")] = "navcot",
    history: Annotated[str, typer.Option("--history", help="History field: last (released code) or full.")] = "last",
    batch_size: Annotated[int, typer.Option("--batch-size", help="Episodes in flight at once.")] = 64,
    max_new_tokens: Annotated[Optional[int], typer.Option("--max-new-tokens", help="Token budget per step (default: navcot 64, dap 8, zero-shot 128).")] = None,
    max_steps: Annotated[Optional[int], typer.Option("--max-steps", help="Stop forced after this many moves (default R2R 15, R4R 30, RxR 20).")] = None,
    shard: Annotated[str, typer.Option("--shard", help="Take episodes i, i+n, ... of the split: i/n.")] = "0/1",
    limit: Annotated[Optional[int], typer.Option("--limit", help="Only the first N episodes of the split.")] = None,
    backend: Annotated[str, typer.Option("--backend", help="transformers (local --model) or openai (--base-url server).")] = "transformers",
    base_url: Annotated[Optional[str], typer.Option("--base-url", help="OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1 (vLLM, llama.cpp).")] = None,
    model_name: Annotated[Optional[str], typer.Option("--model-name", help="Model name sent to the server.")] = None,
    concurrency: Annotated[int, typer.Option("--concurrency", help="Parallel requests to the server.")] = 8,
    dtype: Annotated[str, typer.Option("--dtype", help="float32, bfloat16 or float16 (transformers backend).")] = "float32",
    device: Annotated[str, typer.Option("--device", help="cpu, cuda, cuda:1 ...")] = "cpu",
    threads: Annotated[Optional[int], typer.Option("--threads", help="CPU threads for torch (default: torch's choice; 1 is often fastest on a busy machine).")] = None,
    prefix_cache_mb: Annotated[float, typer.Option("--prefix-cache-mb", help="Memory for reusing the key/value states of prompt prefixes seen before (transformers backend); 0 turns it off.")] = 1024,
    lookahead: Annotated[int, typer.Option("--lookahead", help="Draft tokens (prompt lookup) the model checks per decoding step (transformers backend); 0: one token a step. Same answers either way.")] = 8,
    sim_model: Annotated[Optional[Path], typer.Option("--sim-model", help="llm-clip: sentence-embedding model folder (default: the installed MiniLM).")] = None,
    seed: Seed = 0,
    overwrite: Overwrite = False,
    json_out: Json = False,
    quiet: Quiet = False,
) -> None:
    """Run an LLM navigation agent over a split, batched and resumable; score it if the split has ground truth.

    Reads the split's episodes, connectivity/ and captions from the data folder and the model
    (--model [--adapter], or an OpenAI-compatible server with --backend openai --base-url).
    Writes OUT (R2R submission format: a JSON list of {instr_id, trajectory}, each step (viewpoint, heading, elevation)),
    OUT.episodes.jsonl (one line per finished episode: a rerun skips those) and, with --reasoning,
    one JSON line per step. Decoding is greedy; the action is always one of the offered options
    (parse failures are resolved by constraining or scoring the letters, and counted).

    Example: navcot rollout --split val_unseen --model runs/tiny --adapter runs/ft --out preds.json --reasoning steps.jsonl
    """
    import torch

    from ..datadir import resolve_data_dir
    from ..navigation.rollout import RolloutConfig, make_rollout_backend, run_rollout

    torch.manual_seed(seed)  # greedy decoding needs no seed; this pins anything a backend might sample
    cfg = RolloutConfig(split=split, dataset=dataset, mode=mode, template=template, captions=captions, style=style,
                        history=history, batch_size=batch_size, max_new_tokens=max_new_tokens, max_steps=max_steps,
                        shard=_shard(shard), limit=limit, quiet=quiet, overwrite=overwrite,
                        sim_model=str(sim_model) if sim_model else None)
    cfg.resolved()  # check options before loading a model
    be = make_rollout_backend(backend, model_path=model, adapter=adapter, dtype=dtype, device=device, threads=threads,
                              prefix_cache_mb=prefix_cache_mb, lookahead=lookahead, base_url=base_url, model_name=model_name,
                              api_key=os.environ.get("OPENAI_API_KEY"), concurrency=concurrency)
    result = run_rollout(resolve_data_dir(data_dir), out, cfg, be, reasoning=reasoning)
    if json_out:
        typer.echo(json.dumps(result.as_dict()))
        return
    d = result.as_dict()
    typer.echo(f"{result.episodes} episodes ({result.ran} rolled out now), {result.decisions} decisions in "
               f"{result.seconds:.1f} s ({d['decisions_per_s']:.1f}/s) -> {out}", err=True)
    typer.echo(f"resolutions: {json.dumps(result.resolutions)}", err=True)
    if result.failures:
        typer.echo(f"parse failures -> resolution: {json.dumps(result.failures)}", err=True)
    if result.scores:
        print_metrics(f"{dataset} {split}: {result.scores['episodes']} episodes", [(mode, result.scores)])


@app.command("merge-rollouts")
def merge(
    parts: Annotated[list[Path], typer.Argument(help="Shard outputs: predictions files (their .episodes.jsonl beside them) or the .episodes.jsonl files.")],
    out: Annotated[Path, typer.Option("--out", help="Merged predictions file to write.")],
    reasoning: Annotated[Optional[Path], typer.Option("--reasoning", help="Also write the merged per-step reasoning JSONL.")] = None,
    json_out: Json = False,
) -> None:
    """Join the shards of a rollout (`navcot rollout --shard i/n`) into one predictions file, in split order.

    Reads each shard's OUT.episodes.jsonl; writes OUT (R2R submission format) and, with
    --reasoning, the per-step reasoning. Shards must come from the same settings.

    Example: navcot merge-rollouts shard0.json shard1.json --out preds.json --reasoning steps.jsonl
    """
    from ..navigation.rollout import merge_rollouts

    stats = merge_rollouts(parts, out, reasoning)
    typer.echo(json.dumps(stats) if json_out else f"{stats['episodes']} episodes -> {out}")


@data_app.command("synthetic")
def synthetic(
    out: Annotated[Path, typer.Option("--out", help="Folder to write the synthetic data folder into.")],
    scans: Annotated[int, typer.Option("--scans", help="Number of scans (the last two are val_unseen/test).")] = 6,
    train_paths: Annotated[int, typer.Option("--train-paths", help="R2R train paths (3 instructions each).")] = 40,
    val_paths: Annotated[int, typer.Option("--val-paths", help="Paths per validation/test split.")] = 10,
    seed: Seed = 0,
) -> None:
    """Generate a small synthetic world in the official data layout (no real data needed).

    Writes OUT/connectivity/, OUT/R2R/R2R_{train,val_seen,val_unseen,test}.json and
    OUT/captions/langnav/ (captions naming each neighbour's room and object), so every navcot
    stage runs on it with --data-dir OUT.

    Example: navcot data synthetic --out /tmp/synth && navcot data check --data-dir /tmp/synth
    """
    from ..datasets.synthetic import make_synthetic_world

    stats = make_synthetic_world(out, scans=scans, train_paths=train_paths, val_paths=val_paths, seed=seed)
    typer.echo(json.dumps(stats))


@data_app.command("random-walk")
def random_walk(
    split: Split,
    out: Annotated[Path, typer.Option("--out", help="Predictions file to write (R2R submission JSON).")],
    dataset: Dataset = "r2r",
    data_dir: DataDir = None,
    steps: Annotated[int, typer.Option("--steps", help="Random moves before stopping.")] = 5,
    seed: Seed = 0,
) -> None:
    """Write the random-walk baseline's predictions (a yardstick for `navcot rollout`).

    Reads the split and connectivity/; writes OUT: each episode makes --steps moves to random
    neighbours (not straight back where it can), seeded by (seed, instr_id), then stops.

    Example: navcot data random-walk --split val_unseen --out random.json && navcot score random.json --split val_unseen
    """
    from ..datadir import resolve_data_dir
    from ..jsonl import write_json
    from ..navigation.rollout import random_walk_predictions

    preds = random_walk_predictions(resolve_data_dir(data_dir), dataset, split, steps, seed)
    write_json(out, preds)
    typer.echo(f"{len(preds)} episodes -> {out}")
