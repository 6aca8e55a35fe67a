"""`navcot export`: a finetune run as a plain transformers folder (and GGUF) for vLLM / llama.cpp."""

from __future__ import annotations

import json

import typer

from . import app
from .options import Dtype, GgufType
from .options_outputs import Json, OutFolder, OverwriteFolder, Quiet
from .options_training import Converter, ExportDtype, FinetuneRun, Gguf, GgufTensorType, RunBaseModel


@app.command("export")
def export_cmd(
    run: FinetuneRun,
    out: OutFolder,
    gguf: Gguf = False,
    gguf_type: GgufTensorType = GgufType.f32,
    converter: Converter = None,
    base_model: RunBaseModel = None,
    dtype: ExportDtype = Dtype.auto,
    overwrite: OverwriteFolder = False,
    json_out: Json = False,
    quiet: Quiet = False,  # its callback turns the libraries' bars off before they load
) -> None:
    """Turn a finetune run into a standard model folder that vLLM, SGLang and llama.cpp load as they are.

    Reads RUN (adapter/ or model/, tokenizer/, run_card.json) and its base model. Writes OUT:
    the weights (LoRA merged; bias tuning folded in with the family's bias switches, Llama's
    attention_bias / mlp_bias; full finetunes copied), the tokenizer (with tokenizer.model),
    README.md (model card: run, method, data hash, navcot version), navcot_export.json and, with
    --gguf, OUT/model-f32.gguf. The export is checked to give the run's logits before it appears.

    A vision-language run (bias, lora, full; --train-projector too) becomes one folder that
    AutoModelForImageTextToText and AutoProcessor load (the run's processor, chat template included),
    checked on a prompt with an image; roll it out with `--observations images --model OUT`. --gguf is
    refused for it (llama.cpp would need the vision tower as a separate mmproj file), and so is bias
    tuning of a family whose language model has no bias switches (Qwen2-VL, Gemma-3).

    Example: navcot export runs/ft --out exported/ft --gguf && python -m llama_cpp.server --model
    exported/ft/model-f32.gguf
    """
    from ..files.guard import check_inputs, check_outputs
    from ..training.export import ExportConfig, export_run

    check_inputs(files=[converter], folders=[run, base_model])
    check_outputs(folders=[out], inputs=[run, base_model, converter], overwrite=overwrite)
    info = export_run(
        ExportConfig(
            run=str(run),
            out=str(out),
            gguf=gguf,
            gguf_type=gguf_type.value,
            converter=str(converter) if converter else None,
            base_model=str(base_model) if base_model else None,
            dtype=dtype.value,
            overwrite=overwrite,
        )
    )
    if json_out:
        typer.echo(json.dumps(info))
        return
    typer.echo(
        f"{info['method']} run {run} -> {info['out']} ({info['how']})"
        + (f"; GGUF {info['gguf']}" if "gguf" in info else "")
    )
