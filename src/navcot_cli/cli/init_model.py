"""`navcot init-model`: an embedded Llama-architecture backbone built offline, to finetune on a CPU."""

from __future__ import annotations

import json

import typer

from . import app
from .options import ModelSize, Seed
from .options_outputs import Json, ModelOut, OverwriteFolder, Quiet
from .options_training import BackboneSize, BenchSteps, SftFiles
from .tables import print_fields


@app.command("init-model")
def init_model_cmd(
    sft: SftFiles,
    out: ModelOut,
    size: BackboneSize = ModelSize.small,
    bench_steps: BenchSteps = 3,
    seed: Seed = 0,
    overwrite: OverwriteFolder = False,
    json_out: Json = False,
    quiet: Quiet = False,  # its callback turns the libraries' bars off before they load
) -> None:
    """Build an embedded Llama-architecture backbone offline: SentencePiece tokenizer (as LLaMA's)
    trained on the SFT texts + random weights.

    Reads the --sft files (prompt + completion of every record); writes --out, a folder that
    `AutoModelForCausalLM.from_pretrained` and `navcot finetune --model` load, and prints its size and
    its training speed (tokens/s, forward+backward+AdamW at 4 x 400 tokens) on this machine.

    Example: navcot init-model --sft sft_train.jsonl --out runs/small --size small
    """
    from ..files.guard import check_outputs
    from ..training.init_model import InitModelConfig, init_model

    check_outputs(files=[out / "config.json"], folders=[out], inputs=sft, overwrite=overwrite)
    info = init_model(
        InitModelConfig(
            sft=tuple(str(p) for p in sft),
            out=str(out),
            size=size.value,
            seed=seed,
            bench_steps=bench_steps,
            overwrite=overwrite,
        )
    )
    if json_out:
        typer.echo(json.dumps(info))
        return
    flat = {**{k: v for k, v in info.items() if k != "train_speed"}, **(info["train_speed"] or {})}
    print_fields(f"init-model {size.value} -> {out}", flat, header="field")
