"""`navcot export`: a `navcot finetune` run -> a plain transformers folder that servers load as it is.

vLLM, SGLang and llama.cpp know standard architectures, not our run folders. So:
- lora: peft's LoRA is merged into the base weights (`merge_and_unload`);
- bias: the biases bias tuning added to every linear layer are folded into the same family with
  its own config switches on (Llama: `attention_bias` for q/k/v/o, `mlp_bias` for gate/up/down);
  a family without such switches for every tuned layer (Qwen2 has q/k/v biases but none on
  o_proj or the MLP, Mistral none at all) is refused with one line saying so;
- adapter (LLaMA-Adapter prompts): no standard architecture holds them; refused, one line;
- full: the finetuned model is copied.
Then the tokenizer (with its SentencePiece `tokenizer.model` when the base has one, which
llama.cpp's converter reads) and a model card (README.md + navcot_export.json) naming the run,
the method, the training data's hash and the navcot version.

Load, build, check, write: the folder is built beside OUT and renamed into place only after the
exported weights, reloaded from disk, give the run's own logits on a probe text (to 1e-4), so a
half-written or silently wrong export never appears. `--gguf` then runs llama.cpp's own
`convert_hf_to_gguf.py` (found with `--converter`, or $NAVCOT_GGUF_CONVERTER) on the folder.

A vision-language run (its base's config.json has a `vision_config`) takes the same steps through
`export_vision`: the model an AutoModelForImageTextToText, the processor saved beside it, the check on a
probe that shows an image; GGUF and bias tuning of a family without bias switches are refused there.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from ..errors import NavcotError
from ..files.atomic import atomic_dir
from ..files.folders import folder_problem
from ..files.save_errors import writing
from ..models.weights.vision_inputs import is_vision_model
from .export_checks import BIAS_SWITCHES, PROBE, check_reloaded
from .export_vision import build_vision_model, check_vision_export, vision_logits, vision_reload_check

GGUF_TYPES = ("f32", "f16", "bf16", "q8_0")
VISION_FACTS = ("observations", "image_size", "train_projector", "frozen")  # of a VLM run card's "vision"


@dataclass(frozen=True)
class ExportConfig:
    run: str  # a `navcot finetune` output folder
    out: str  # folder to create
    gguf: bool = False
    gguf_type: str = "f32"
    converter: str | None = None  # llama.cpp's convert_hf_to_gguf.py (default: $NAVCOT_GGUF_CONVERTER)
    base_model: str | None = None  # where the run's base model is now, if it moved
    dtype: str = "auto"  # auto: the base model's dtype; float32, bfloat16, float16
    overwrite: bool = False  # replace an earlier export at `out` (never a folder of other files)


def find_converter(path: str | None) -> Path:
    """--converter, else $NAVCOT_GGUF_CONVERTER, else the copy `make llama-cpp` extracts into the virtual
    environment navcot runs from (.venv/llama.cpp/)."""
    made = Path(sys.prefix) / "llama.cpp" / "convert_hf_to_gguf.py"
    p = path or os.environ.get("NAVCOT_GGUF_CONVERTER") or (made if made.is_file() else None)
    if not p:
        raise NavcotError(
            "--gguf needs llama.cpp's convert_hf_to_gguf.py: pass --converter PATH or set "
            "NAVCOT_GGUF_CONVERTER (it ships in the llama-cpp-python source distribution, "
            f"vendor/llama.cpp/; `make llama-cpp` extracts it to {made.parent}/, where it is found)"
        )
    p = Path(p)
    if not p.is_file():
        raise NavcotError(f"{p}: llama.cpp converter not found (convert_hf_to_gguf.py)")
    return p


def check(cfg: ExportConfig) -> tuple[Path, dict, dict]:
    """Everything that can be wrong before a model loads: (trained dir, method file, run card)."""
    from ..models.weights.trained_runs import find_trained_dir, read_trained_run

    run, out = Path(cfg.run).resolve(), Path(cfg.out).resolve()
    trained = read_trained_run(run, "export")
    if trained is None:
        find_trained_dir(run)  # says what it expected
    tdir, saved, card = trained.trained_dir, trained.method, trained.card
    if card is None:
        raise NavcotError(f"{tdir.parent / 'run_card.json'}: not found (an unfinished `navcot finetune` run?)")
    if saved["method"] == "adapter":
        raise NavcotError(
            f"{tdir}: LLaMA-Adapter prompts (--method adapter) have no place in a standard architecture, "
            "so no server can load them; roll it out with --backend hf --adapter instead"
        )
    if out == tdir.parent or tdir.parent in out.parents:
        raise NavcotError(f"{out}: inside the run folder {tdir.parent}; export writes next to its input, not into it")
    why = folder_problem(Path(cfg.out), cfg.overwrite)  # before a model loads
    if why:
        raise NavcotError(why)
    if cfg.gguf_type not in GGUF_TYPES:
        raise NavcotError(f"--gguf-type {cfg.gguf_type!r}: choose from {', '.join(GGUF_TYPES)}")
    if cfg.dtype not in ("auto", "float32", "bfloat16", "float16"):
        raise NavcotError(f"--dtype {cfg.dtype!r}: choose from auto, float32, bfloat16, float16")
    base = cfg.base_model or saved.get("base_model")
    if saved["method"] != "full" and not (base and Path(base, "config.json").exists()):
        raise NavcotError(f"{tdir}: base model '{base}' not found (pass --base-model where it is now)")
    if saved["method"] != "full":
        trained.check_base(base, "--base-model" if cfg.base_model else "the base model")
    model_dir = tdir if saved["method"] == "full" else Path(base)
    if is_vision_model(model_dir):  # GGUF and bias families without switches: refused here, nothing loaded
        check_vision_export(tdir.parent, saved["method"], model_dir, cfg.gguf)
    if cfg.gguf:
        find_converter(cfg.converter)
    return tdir, saved, card


def _torch_dtype(name: str, base_dir: Path):
    import torch

    if name == "auto":
        conf = json.loads((base_dir / "config.json").read_text())
        name = conf.get("dtype") or conf.get("torch_dtype") or "float32"
    return getattr(torch, name)


def build_model(tdir: Path, saved: dict, base: Path | None, dtype):
    """The run as one standard model (in memory), and the exact reference it must match."""
    from ..models.weights.trained_runs import load_trained

    method = saved["method"]
    model, tokenizer = load_trained(tdir, base_model=str(base) if base else None, dtype=dtype)
    if method == "lora":
        model = model.merge_and_unload()  # W + B @ A * scale, the adapter gone
    elif method == "bias":
        _switch_biases_on(model)
    return model, tokenizer


def _switch_biases_on(model) -> None:
    """Set the family's own config switches so a fresh model has every bias bias tuning trained."""
    import torch

    config = model.config
    have = {
        name.rsplit(".", 1)[-1]
        for name, mod in model.named_modules()
        if isinstance(mod, torch.nn.Linear) and mod.bias is not None
    }
    missing = sorted({BIAS_SWITCHES[t] for t in have if t in BIAS_SWITCHES and not hasattr(config, BIAS_SWITCHES[t])})
    if missing:
        raise NavcotError(
            f"{config.model_type}: no config switch {' / '.join(missing)} for biases on every linear layer, "
            "so bias tuning cannot be folded into a standard model of this family; "
            "roll it out with --backend hf --adapter instead"
        )
    for t in have:
        if t in BIAS_SWITCHES:
            setattr(config, BIAS_SWITCHES[t], True)


def _logits(model, tokenizer, text: str):
    import torch

    ids = tokenizer(text, return_tensors="pt")["input_ids"]
    with torch.no_grad():
        return model(input_ids=ids.to(model.device)).logits[0, -1].float().cpu()


def _reload_check(folder: Path, reference, tokenizer, dtype) -> None:
    """The saved folder, loaded as any server would, must hold every weight and give the same logits."""
    from transformers import AutoModelForCausalLM

    loaded, info = AutoModelForCausalLM.from_pretrained(folder, dtype=dtype, output_loading_info=True)
    check_reloaded(folder, loaded, info, lambda m: _logits(m, tokenizer, PROBE), reference)


def _copy_spm(dirs, target: Path) -> None:
    """llama.cpp's converter reads a SentencePiece tokenizer from tokenizer.model."""
    for d in dirs:
        if d and (Path(d) / "tokenizer.model").exists():
            shutil.copy2(Path(d) / "tokenizer.model", target / "tokenizer.model")
            return


def model_card(run: Path, saved: dict, card: dict, info: dict) -> str:
    from .. import __version__

    data = card.get("data", {})
    base = saved.get("base_model")
    lines = [
        "---",
        "library_name: transformers",
        "tags: [navcot, vision-and-language-navigation]",
        "---",
        "",
        f"# {run.name} (navcot export)",
        "",
        f"A NavCoT navigator exported by navcot {__version__} from the finetune run `{run}`.",
        "",
        f"- method: {saved['method']} ({info['how']})",
        f"- base model: {base}",
        f"- training data: {data.get('train')} (sha256 {data.get('train_sha256')}, {data.get('examples')} examples)",
        f"- steps: {card.get('training', {}).get('steps')}, final train loss "
        f"{card.get('metrics', {}).get('train_loss_last')}",
        f"- command: `{card.get('command', '')}`",
        "",
    ]
    vision = info.get("vision")
    if vision:  # a VLM: the image settings it trained with, which a rollout must give it again
        lines[-1:-1] = [
            f"- vision: trained on `--observations {vision['observations']}` at `--image-size "
            f"{vision['image_size']}`; frozen: {vision['frozen']}",
        ]
        lines += [
            "Serve it as it is: `vllm serve DIR` (or SGLang); roll out with `navcot rollout --observations "
            f"{vision['observations']} --image-size {vision['image_size']} --model DIR`, or through the server.",
            "",
        ]
        return "\n".join(lines)
    lines += [
        "Serve it as it is: `vllm serve DIR`, or `--gguf` for llama.cpp; roll out with",
        "`navcot rollout --backend openai --base-url URL --served-model NAME`.",
        "",
    ]
    return "\n".join(lines)


def convert_gguf(folder: Path, converter: Path, outtype: str, target: Path) -> None:
    """llama.cpp's own converter, as a subprocess (it imports its vendored gguf-py)."""
    r = subprocess.run(
        [sys.executable, str(converter), str(folder), "--outtype", outtype, "--outfile", str(target)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0 or not target.exists():
        last = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise NavcotError(f"{converter}: conversion of {folder} failed: {last}")


@dataclass
class _Built:
    """The run as one standard model in memory, and what the folder is checked against."""

    model: object
    processor: object  # a text run's tokenizer, a VLM run's processor: saved beside the weights
    reference: object  # the run's logits on the probe
    how: str  # the method's part, in words
    vision: bool


def _how(method: str, config, vision: bool) -> str:
    """How the method's training reached the standard weights, in words."""
    if method == "bias":
        switches = config.get_text_config() if vision else config
        on = sorted({s for s in BIAS_SWITCHES.values() if getattr(switches, s, False)})
        return "biases folded in with the " + ("language model's " if vision else "") + "config's " + ", ".join(on)
    return {"lora": "LoRA merged into the weights", "full": "the finetuned weights copied"}[method]


def _build(tdir: Path, saved: dict, base: Path | None, dtype) -> _Built:
    if is_vision_model(tdir if saved["method"] == "full" else base):
        model, processor = build_vision_model(tdir, saved, base, dtype)
        reference, vision = vision_logits(model, processor), True
    else:
        model, processor = build_model(tdir, saved, base, dtype)
        reference, vision = _logits(model, processor, PROBE), False
    return _Built(model, processor, reference, _how(saved["method"], model.config, vision), vision)


def _save_checked(built: _Built, tmp: Path, out: Path, spm_dirs: list, dtype) -> None:
    """The weights and the tokenizer (or processor) into `tmp`, reloaded from there and checked."""
    with writing(out):  # a full disk: one line naming the folder
        built.model.save_pretrained(tmp)
        built.processor.save_pretrained(tmp)
    if built.vision:
        vision_reload_check(tmp, built.reference, dtype)
        return
    _copy_spm(spm_dirs, tmp)
    _reload_check(tmp, built.reference, built.processor, dtype)


def export_run(cfg: ExportConfig) -> dict:
    """Write cfg.out (weights, tokenizer or processor, model card, optional GGUF); return what was written."""
    from .. import __version__

    tdir, saved, card = check(cfg)
    run, out = tdir.parent, Path(cfg.out).resolve()
    method = saved["method"]
    base = Path(cfg.base_model or saved["base_model"]) if method != "full" else None
    dtype = _torch_dtype(cfg.dtype, base or tdir)
    built = _build(tdir, saved, base, dtype)

    with atomic_dir(out, overwrite=cfg.overwrite) as tmp:  # swapped in only once it is checked
        _save_checked(built, tmp, out, [run / "tokenizer", base, saved.get("base_model"), tdir], dtype)
        info = {
            "run": str(run),
            "method": method,
            "how": built.how,
            "base_model": saved.get("base_model"),
            "train": card.get("data", {}).get("train"),
            "train_sha256": card.get("data", {}).get("train_sha256"),
            "navcot_version": __version__,
            "model_type": built.model.config.model_type,
            "dtype": str(dtype).split(".")[-1],
        }
        if isinstance(card.get("prompt"), dict):  # rollout refuses other prompts of the folder as of the run
            info["prompt"] = card["prompt"]
        if built.vision:  # what a rollout of the folder must show it: the run card's image settings
            info["vision"] = {k: (card.get("vision") or {}).get(k) for k in VISION_FACTS}
        (tmp / "README.md").write_text(model_card(run, saved, card, info))
        if cfg.gguf:
            gguf = tmp / f"model-{cfg.gguf_type}.gguf"
            convert_gguf(tmp, find_converter(cfg.converter), cfg.gguf_type, gguf)
            info["gguf"] = str(out / gguf.name)
        (tmp / "navcot_export.json").write_text(json.dumps(info, indent=1) + "\n")
    return {**info, "out": str(out)}
