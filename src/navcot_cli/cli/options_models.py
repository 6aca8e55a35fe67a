"""Options of the models a command runs and how it runs them: the device and dtype, the
OpenAI-compatible server options, decoding (sampling, selection, lookahead), batch sizes, and each
command's own --model, --adapter, --backend and --mode."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..models.backends.flavours import FLAVOURS
from .options import (
    ApiKind,
    ClipKind,
    Dtype,
    LabelMode,
    LandmarkBackend,
    LMBackend,
    Mode,
    SelectMethod,
    _Choice,
    check_device,
    check_finite_positive,
    positive_float,
)

# Which OpenAI-compatible server: auto (asks /v1/models) or an entry of the flavour registry, which decides the
# greedy fields and how the letter is constrained. Here, not in options.py: importing the registry imports
# navcot_cli.models, which commands without a model (score) need not load.
ServerFlavour = _Choice("ServerFlavour", [("auto", "auto")] + [(name, name) for name in FLAVOURS])

# generate, then select (rollout): K sampled chains per decision, one action by vote or by DV-VLN's verifiers
Samples = Annotated[
    int,
    typer.Option("--samples", min=1, max=256, help="Chains of thought sampled per decision (needs --temperature > 0)."),
]
Temperature = Annotated[
    float,
    typer.Option("--temperature", help="Sampling temperature; 0 (the default) decodes greedily, one chain."),
]
TopP = Annotated[float, typer.Option("--top-p", help="Nucleus sampling: keep the most likely tokens up to this mass.")]
Select = Annotated[
    SelectMethod | None,
    typer.Option(
        "--select",
        help="How one action is chosen among the samples: vote (the most frequent) or verify (DV-VLN: TFV and MEV "
        "verifiers, successes summed over samples). Default: greedy at --temperature 0, else vote.",
    ),
]
VerifyLandmarks = Annotated[
    Path | None,
    typer.Option(
        "--landmarks",
        help="--select verify: extract-landmarks JSONL; MEV masks one of the episode's landmarks "
        "(without it, TFV only).",
    ),
]
VerifierModel = Annotated[
    str | None,
    typer.Option(
        "--verifier-model",
        help="--select verify: TFV and MEV ask this model instead of the agent's (hf: a folder or hub id, built as "
        "--model is, with its own tokenizer; openai: another model the same server serves). Default: the agent's.",
    ),
]
VerifierAdapter = Annotated[
    str | None,
    typer.Option(
        "--verifier-adapter",
        help="--select verify, hf backend: a finetune run trained on tfv and/or mev, put on --verifier-model "
        "(default: on --model).",
    ),
]

# Models and backends.
Device = Annotated[
    str,
    typer.Option(
        "--device", help="torch device: auto (CUDA when present), cpu, cuda, cuda:N or mps.", callback=check_device
    ),
]
ServedModel = Annotated[
    str | None,
    typer.Option(
        "--served-model",
        help="openai backend: the model name the server serves, checked "
        "against its /v1/models (default: the one it serves).",
    ),
]
Server = Annotated[
    ServerFlavour,
    typer.Option(
        "--server",
        help=f"openai backend: which server ({', '.join(FLAVOURS)}; auto asks /v1/models); "
        "decides the greedy fields and how the letter is constrained.",
    ),
]
Api = Annotated[
    ApiKind,
    typer.Option(
        "--api",
        help="openai backend: completions (the prompt as text) or chat (one user "
        "message in the server's chat template, for instruction-tuned models).",
    ),
]
SystemPrompt = Annotated[
    str | None, typer.Option("--system-prompt", help="--api chat: a system message before the prompt.")
]
ServerTimeout = Annotated[
    float | None,
    typer.Option(
        "--server-timeout",
        callback=check_finite_positive,
        show_default=False,
        help="openai backend: seconds to keep retrying a server that refuses, times out or answers 5xx/429 (rides out "
        "a restart). Default: 300, but 5 for a server that has not answered yet (a closed port fails fast).",
    ),
]
MaxRequestMb = Annotated[
    float | None,
    typer.Option(
        "--max-request-mb",
        callback=check_finite_positive,
        show_default=False,
        help="openai backend: the largest request body to send, in MB (10^6 bytes); a step over it is refused "
        "in one line naming it (--observations images: lower --image-size). Default: 20.",
    ),
]
Concurrency = Annotated[
    int,
    typer.Option(
        "--concurrency", min=1, max=1024, help="openai backend: requests in flight at once (the server batches them)."
    ),
]
BaseUrl = Annotated[
    str | None,
    typer.Option(
        "--base-url", help="openai backend: server URL, e.g. http://127.0.0.1:8000/v1 (key from $OPENAI_API_KEY)."
    ),
]
ModelDtype = Annotated[
    Dtype, typer.Option("--dtype", help="Weights' dtype (hf backend): auto = bfloat16 on CUDA, float32 on CPU.")
]

# Sizes and counts.
BatchSize = Annotated[int, typer.Option("--batch-size", min=1, max=65_536, help="Items per model call.")]
MaxNewTokens = Annotated[
    int, typer.Option("--max-new-tokens", min=1, max=2**31 - 1, help="Token budget per model answer.")
]

# rollout (--memory-gb: finetune too)
RolloutModel = Annotated[
    str | None,
    typer.Option(
        "--model",
        help="hf backend: the base model, a folder or a hub id (org/name, org/name@revision; from the Hugging "
        "Face cache, HF_HUB_OFFLINE=1 honoured).",
    ),
]
Adapter = Annotated[
    str | None,
    typer.Option(
        "--adapter",
        help="hf backend: a `navcot finetune` run (its adapter/ or model/ folder), a peft adapter folder, or a hub id.",
    ),
]
RolloutMode = Annotated[
    Mode,
    typer.Option(
        "--mode",
        help="navcot (CoT), dap (direct action), zero-shot, llm-clip (imagination picks the option by text "
        "similarity).",
    ),
]
RolloutBatchSize = Annotated[
    int | None,
    typer.Option(
        "--batch-size",
        min=1,
        max=65_536,
        help="Episodes in flight at once (default: what the key/value cache budget allows on the device, at "
        "most 256; 64 for a server).",
    ),
]
StepTokens = Annotated[
    int | None,
    typer.Option(
        "--max-new-tokens",
        min=1,
        max=2**31 - 1,  # the model's context is the real bound (check_new_tokens names it)
        help="Token budget per step (default: navcot 64, dap 8, zero-shot 128).",
    ),
]
MaxMoves = Annotated[
    int | None,
    typer.Option(
        "--max-moves", min=1, max=1000, help="Stop forced after this many moves (default R2R 15, R4R 30, RxR 20)."
    ),
]
Shard = Annotated[str, typer.Option("--shard", help="Take episodes i, i+n, ... of the split: i/n.")]
RolloutBackend = Annotated[
    LMBackend, typer.Option("--backend", help="hf (local --model [--adapter]) or openai (a server at --base-url).")
]
Threads = Annotated[
    int | None,
    typer.Option(
        "--threads",
        min=1,
        max=2**31 - 1,  # this machine's CPU count is check_threads' (one line naming it)
        help="CPU threads for torch (default: torch's choice; 1 is often fastest on a busy machine).",
    ),
]
PrefixCacheMb = Annotated[
    float,
    typer.Option(
        "--prefix-cache-mb",
        min=0,
        help="hf backend: memory for reusing the key/value states of prompt prefixes seen before; 0 turns it off.",
    ),
]
Lookahead = Annotated[
    int,
    typer.Option(
        "--lookahead",
        min=0,
        max=64,
        help="hf backend: draft tokens (prompt lookup) the model checks per decoding step; 0: one token a step. "
        "Same answers either way.",
    ),
]
SimModel = Annotated[
    str | None,
    typer.Option(
        "--sim-model", help="llm-clip: sentence-embedding model folder or hub id (default: the installed MiniLM)."
    ),
]
RolloutDryRun = Annotated[
    bool,
    typer.Option(
        "--dry-run",
        help="Print the plan from --model's config alone (meta device: a folder with only config.json is enough) "
        "and exit: model, model_type, device, weights_dtype, parameters_total, weights_bytes, kv_bytes_per_token, "
        "tokens_per_row (prompt + new tokens x (1 + lookahead): one episode's key/value cache), "
        "tokens_per_row_is, kv_bytes_per_row, prefix_cache_bytes, memory_bytes, batch, kv_bytes_in_flight, "
        "decoding, prompt_tokens_assumed.",
    ),
]
MemoryGb = Annotated[
    float | None,
    positive_float(
        "--memory-gb",
        "--dry-run: plan for this much device memory (default: what the device has free; 80 for a GPU this "
        "machine lacks).",
    ),
]

# extract-landmarks
LandmarkExtractor = Annotated[
    LandmarkBackend,
    typer.Option(
        "--backend",
        help="offline (no model: Matterport and COCO names), hf (a local transformers LM), openai (an "
        "OpenAI-compatible server).",
    ),
]
LandmarkModel = Annotated[
    str | None, typer.Option("--model", help="hf backend: the model (a local folder or a hub id).")
]
RequestCache = Annotated[
    Path | None,
    typer.Option("--cache", help="Request cache JSONL of the hf/openai backends (default: OUT.cache.jsonl)."),
]

# caption
CaptionModel = Annotated[
    Path | None,
    typer.Option(
        "--model",
        help="hf backend: a BLIP checkpoint (BlipForConditionalGeneration) or any vision-language model "
        "(AutoModelForImageTextToText: Qwen2-VL, SmolVLM, LLaVA, ...), a folder or a hub id, e.g. "
        "Salesforce/blip-image-captioning-large (Hugging Face cache; HF_HUB_OFFLINE=1 honoured).",
    ),
]
CaptionBackend = Annotated[
    LMBackend,
    typer.Option(
        "--backend",
        help="hf: the --model folder, run here; openai: a vision-language model behind an OpenAI-compatible "
        "server (--base-url), each view sent as a chat image_url part.",
    ),
]

# label-imagination
LabelMatch = Annotated[
    LabelMode, typer.Option("--mode", help="text: sentence embeddings of captions; image: CLIP on view images.")
]
EmbedderModel = Annotated[
    str | None,
    typer.Option(
        "--model",
        help="text: sentence-transformers folder or hub id (default: the bundled all-MiniLM-L6-v2); image: CLIP "
        "folder or hub id (hf) or checkpoint file (open_clip).",
    ),
]
ClipLibrary = Annotated[ClipKind, typer.Option("--clip", help="image mode: which CLIP library loads --model.")]
ClipArch = Annotated[str, typer.Option("--clip-arch", help="open_clip architecture name.")]
