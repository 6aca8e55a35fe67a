"""The choices options take (Enums), their parse-time checks, and the options most commands share.

Every option is declared once, as a named typer `Annotated` alias, so a command's signature line
reads `mode: RolloutMode = Mode.navcot`. The aliases are grouped by theme: here the shared ones
(--data-dir, --split, --dataset, --seed, --limit, the predictions argument); `options_data` what a
command reads (subsets, captions, prompt settings, labels, the data group's options);
`options_models` the models and backends and how they decode; `options_training` finetune's,
build-sft's, init-model's and export's; `options_outputs` what a command writes and shows.

One dialect for every command:
- `--backend hf|openai|offline`; `--model` is always the model (a folder or a hub id),
  `--served-model` the name an OpenAI-compatible server knows it by.
- `--out/-o` on every command that writes.
- Every choice is an Enum, so a typo (`--method bais`) fails at parse time, listing the choices,
  before anything loads. `tests/cli/test_cli_dialect.py` checks each Enum against the list its stage uses.
- Numbers carry their range (batch sizes >= 1, `--limit` >= 1, `--lr` finite and > 0, ...).
- `--max-steps` is always optimizer steps (finetune); a rollout's step cap is `--max-moves`.

Nothing here imports a stage: the CLI must start without torch.
"""

from __future__ import annotations

import math
import re
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from ..records.formats import SFT_TASKS


# ----------------------------------------------------------------------------- choices
class _Choice(str, Enum):
    def __str__(self) -> str:  # help shows the value, not Enum.NAME
        return self.value


class DatasetName(_Choice):
    r2r = "r2r"
    r4r = "r4r"
    rxr = "rxr"
    reverie = "reverie"


class LMBackend(_Choice):
    """A causal LM: local transformers (hf) or an OpenAI-compatible server."""

    hf = "hf"
    openai = "openai"


class LandmarkBackend(_Choice):
    offline = "offline"
    hf = "hf"
    openai = "openai"


class Mode(_Choice):
    navcot = "navcot"
    dap = "dap"
    zero_shot = "zero-shot"
    llm_clip = "llm-clip"


class TemplateName(_Choice):
    navcot = "navcot"
    navcot_released = "navcot-released"
    dap = "dap"
    zero_shot_cot = "zero-shot-cot"
    navcot_no_example = "navcot-no-example"
    dap_no_example = "dap-no-example"
    navcot_observation_last = "navcot-observation-last"
    dap_observation_last = "dap-observation-last"


class Style(_Choice):
    navcot = "navcot"
    mapgpt = "mapgpt"
    navcot_released = "navcot-released"


class HistoryMode(_Choice):
    last = "last"
    full = "full"


class Dtype(_Choice):
    auto = "auto"  # rollout: bfloat16 on CUDA (float16 where bf16 is missing), float32 on CPU; export: the base's
    float32 = "float32"
    bfloat16 = "bfloat16"
    float16 = "float16"


class Precision(_Choice):
    auto = "auto"
    no = "no"
    bf16 = "bf16"
    fp16 = "fp16"


class Tracker(_Choice):  # finetune --report-to (training.tracking.TRACKERS)
    none = "none"
    tensorboard = "tensorboard"
    trackio = "trackio"
    wandb = "wandb"


class Method(_Choice):
    bias = "bias"
    adapter = "adapter"
    lora = "lora"
    full = "full"


class SplConvention(_Choice):
    hamt = "hamt"
    anderson = "anderson"


class ImageLayout(_Choice):
    views = "views"
    skybox = "skybox"


class LabelMode(_Choice):
    text = "text"
    image = "image"


class ClipKind(_Choice):
    hf = "hf"
    open_clip = "open_clip"


class CaptionFormat(_Choice):
    langnav = "langnav"
    navcot = "navcot"
    navgpt = "navgpt"
    jsonl = "jsonl"


class ApiKind(_Choice):
    completions = "completions"
    chat = "chat"


class GgufType(_Choice):
    f32 = "f32"
    f16 = "f16"
    bf16 = "bf16"
    q8_0 = "q8_0"


class ModelSize(_Choice):
    tiny = "tiny"
    small = "small"
    mini = "mini"
    mini_conv = "mini-conv"


class SelectMethod(_Choice):
    greedy = "greedy"
    vote = "vote"
    verify = "verify"


def value(choice: Enum | None) -> str | None:
    """The plain string a stage config takes."""
    return None if choice is None else choice.value


# ----------------------------------------------------------------------------- parse-time checks
def check_finite_positive(v: float | None) -> float | None:
    if v is not None and not (math.isfinite(v) and v > 0):
        raise typer.BadParameter(f"{v} is not a finite number > 0")
    return v


def _finite_non_negative(v: float | None) -> float | None:
    if v is not None and not (math.isfinite(v) and v >= 0):
        raise typer.BadParameter(f"{v} is not a finite number >= 0")
    return v


def _fraction(v: float | None) -> float | None:
    if v is not None and not (math.isfinite(v) and 0 <= v <= 1):
        raise typer.BadParameter(f"{v} is not a number in [0, 1]")
    return v


_DEVICE = re.compile(r"^(auto|cpu|mps|cuda(:\d+)?)$")


def check_device(v: str) -> str:
    if not _DEVICE.match(v):
        raise typer.BadParameter(f"{v!r} is not a torch device (auto, cpu, cuda, cuda:N or mps)")
    return v


def check_tasks(v: str | None) -> str | None:
    if v is None:
        return v
    tasks = [t.strip() for t in v.split(",") if t.strip()]
    bad = [t for t in tasks if t not in SFT_TASKS]
    if bad or not tasks:
        raise typer.BadParameter(f"{', '.join(bad) or '(none)'}: not a task (a comma list of {', '.join(SFT_TASKS)})")
    if len(set(tasks)) != len(tasks):
        raise typer.BadParameter(f"{v!r} names a task twice")
    return v


def split_list(v: str | None) -> tuple[str, ...]:
    """'a, b,,c' -> ('a', 'b', 'c')."""
    return tuple(t.strip() for t in (v or "").split(",") if t.strip())


def positive_float(name: str, help: str, *aliases: str):
    return typer.Option(name, *aliases, help=help, callback=check_finite_positive)


def non_negative_float(name: str, help: str):
    return typer.Option(name, help=help, callback=_finite_non_negative)


def fraction(name: str, help: str):
    return typer.Option(name, help=help, callback=_fraction)


# ----------------------------------------------------------------------------- shared aliases
DataDir = Annotated[
    Path | None,
    typer.Option("--data-dir", help="Data folder (connectivity/, R2R/, ...). Default: $NAVCOT_DATA, else ./data."),
]
Split = Annotated[str, typer.Option("--split", help="Dataset split, e.g. train, val_seen, val_unseen, test.")]
Dataset = Annotated[DatasetName, typer.Option("--dataset", help="Which dataset the split belongs to.")]
MAX_SEED = 2**32 - 1  # what every seeded library here takes (numpy's legacy RandomState is the narrowest)
Seed = Annotated[int, typer.Option("--seed", min=0, max=MAX_SEED, help="Random seed.")]
Limit = Annotated[
    int | None,
    typer.Option(
        "--limit", min=1, max=1_000_000_000, help="Only the first N episodes of the split (for a quick look)."
    ),
]

# Inputs named the same way everywhere.
Predictions = Annotated[
    Path, typer.Argument(help="Predictions: JSON list or JSON lines of {instr_id, trajectory} ('-': standard input).")
]
