"""A finished `navcot finetune` run: how its trained part is saved, found, checked against a base, and loaded back.

Saved layout inside a run folder: `adapter/` (bias: `bias_tuning.safetensors`; adapter/lora:
peft's own `adapter_model.safetensors` + `adapter_config.json`) or `model/` (full), plus
`adapter/navcot_method.json` naming the method and the base model, so `load_trained(run_dir)`
rebuilds the model for rollout.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from ...errors import NavcotError
from .peft_methods import METHODS, MethodConfig, apply_method, load_trainable_state, trainable_state

METHOD_FILE = "navcot_method.json"


def save_trained(model, out_dir: Path, cfg: MethodConfig, base_model: str, extra: dict | None = None) -> Path:
    """Write the trained part into `out_dir` (`adapter/` or `model/`); return that folder. `extra`: more
    facts for its navcot_method.json (a VLM run's `train_projector`)."""
    from safetensors.torch import save_file

    from ...files.save_errors import writing

    target = out_dir / ("model" if cfg.method == "full" else "adapter")
    with writing(target):  # a full disk: one line naming the folder
        if cfg.method == "full":
            model.save_pretrained(target)
        else:
            target.mkdir(parents=True, exist_ok=True)
            if cfg.method == "bias":
                save_file(
                    {k: v.contiguous() for k, v in trainable_state(model).items()},
                    str(target / "bias_tuning.safetensors"),
                )
            else:
                model.save_pretrained(target)
    method = {**asdict(cfg), "base_model": base_model, **(extra or {})}
    (target / METHOD_FILE).write_text(json.dumps(method, indent=1) + "\n")
    return target


def read_method(trained_dir: Path) -> dict:
    from ...files.reads import load_json

    f = Path(trained_dir) / METHOD_FILE
    if not f.exists():
        raise NavcotError(
            f"{trained_dir}: no {METHOD_FILE} (not an adapter/ or model/ folder written by navcot finetune)"
        )
    saved = load_json(f)
    if not isinstance(saved, dict) or saved.get("method") not in METHODS:
        raise NavcotError(f"{f}: field 'method': expected one of {', '.join(METHODS)} (a navcot finetune method file)")
    return saved


RUN_SIGNS = (
    "tokenizer",
    "checkpoints",
    "loss_curve.png",
)  # what a finetune run folder holds besides adapter/ or model/


@dataclass(frozen=True)
class TrainedRun:
    """A finished `navcot finetune` run as every reader (rollout, export, finetune --init-from) takes it."""

    trained_dir: Path  # adapter/ or model/
    method: dict  # its navcot_method.json
    card_path: Path | None  # run_card.json (None: an adapter/ or model/ folder kept on its own)
    card: dict | None

    @property
    def base_hash(self) -> str | None:
        """The content hash of the base model it was trained on (None: a full finetune, or not recorded)."""
        if self.method.get("method") == "full" or not self.card:
            return None
        base = self.card.get("base_model")  # (cards written before the field have none: nothing to check)
        h = base.get("sha256") if isinstance(base, dict) else None
        return h if isinstance(h, str) and h.startswith("sha256:") else None

    def check_base(self, base: str | Path, option: str = "--model") -> None:
        """Refuse a base other than the one the adapter was trained on (same shape or not): by content,
        so a base re-initialised in place is refused too."""
        from ...files.fingerprint import model_ref

        want = self.base_hash
        if want is None:  # an adapter/ kept without its run card, or a card older than the field
            self.check_shapes(base, option)
            return
        got = model_ref(base)
        if got != want:
            raise NavcotError(
                f"{self.card_path}: field 'base_model': trained on the base with content {want[:19]}…, "
                f"but {option} {base} holds {str(got)[:19]}… (another model, or one re-initialised or "
                "retrained since); give the base the run was trained on"
            )

    def check_shapes(self, base: str | Path, option: str = "--model") -> None:
        """Without a recorded base: every saved tensor has the shape the method gives it on `base`
        (the model built on the meta device from its config.json alone: no weights read), so an
        adapter of another base is one line here instead of a `size mismatch` traceback after the load."""
        method = self.method.get("method")
        saved_file = self.trained_dir / ("bias_tuning.safetensors" if method == "bias" else "adapter_model.safetensors")
        if method == "full" or not saved_file.is_file() or not (Path(base) / "config.json").is_file():
            return
        saved = _saved_shapes(saved_file)
        want = _method_shapes(Path(base), self.method)
        named = f"; its {METHOD_FILE} names {self.method['base_model']}" if self.method.get("base_model") else ""
        for name, shape in saved.items():
            if name in want and want[name] != shape:
                raise NavcotError(
                    f"{saved_file}: tensor '{name}' has shape {list(shape)}, but {option} {base} gives it "
                    f"{list(want[name])}: the adapter was trained on another base model{named}; "
                    "give the base it was trained on"
                )
        if saved and want and not set(saved) & set(want):
            raise NavcotError(
                f"{saved_file}: none of its tensors (e.g. '{next(iter(saved))}') is a trainable parameter "
                f"of {option} {base} (another architecture){named}; give the base it was trained on"
            )


def _saved_shapes(file: Path) -> dict[str, tuple]:
    """Tensor name -> shape from a safetensors file's header (nothing else is read)."""
    import struct

    try:
        with open(file, "rb") as f:
            n = struct.unpack("<Q", f.read(8))[0]
            header = json.loads(f.read(n)) if 0 < n < 1 << 28 else None
    except (struct.error, ValueError, UnicodeDecodeError):
        header = None
    if not isinstance(header, dict):
        raise NavcotError(f"{file}: not a safetensors file (a cut or damaged copy?)")
    return {k: tuple(v.get("shape", ())) for k, v in header.items() if k != "__metadata__" and isinstance(v, dict)}


def _method_shapes(base: Path, method: dict) -> dict[str, tuple]:
    """The names and shapes the trained part of `method` has on `base`, as saved (meta device)."""
    from accelerate import init_empty_weights
    from transformers import AutoConfig, AutoModelForCausalLM

    cfg = MethodConfig(**{k: v for k, v in method.items() if k in MethodConfig.__dataclass_fields__})
    try:
        with init_empty_weights():
            model = apply_method(AutoModelForCausalLM.from_config(AutoConfig.from_pretrained(base)), cfg)
    except (OSError, ValueError, KeyError):  # the model's own check reports an unloadable base
        return {}
    if cfg.method == "bias":
        return {n: tuple(p.shape) for n, p in model.named_parameters() if p.requires_grad}
    from peft import get_peft_model_state_dict

    return {n: tuple(t.shape) for n, t in get_peft_model_state_dict(model).items()}


def read_trained_run(path: str | Path, option: str = "--adapter") -> TrainedRun | None:
    """The finetune run `path` is (or is the adapter/ or model/ folder of); None when it holds no
    navcot_method.json (not a navcot run). A run folder without its run card stopped before the end
    (killed, a full disk): refused in one line, as is a card that is not a JSON object."""
    from ...files.reads import load_json

    try:
        tdir = find_trained_dir(Path(path))
    except NavcotError:
        return None
    method = read_method(tdir)
    run_dir = tdir.parent
    card_path = run_dir / "run_card.json"
    if not card_path.exists():
        if tdir.name in ("adapter", "model") and any((run_dir / s).exists() for s in RUN_SIGNS):
            raise NavcotError(
                f"{option} {path}: an unfinished `navcot finetune` run (no {card_path}: training stopped "
                "before the end); finish it with `navcot finetune --resume` or train it again"
            )
        return TrainedRun(tdir, method, None, None)
    card = load_json(card_path)
    if not isinstance(card, dict):
        raise NavcotError(
            f"{card_path}: expected a JSON object (a navcot finetune run card), got {type(card).__name__}"
        )
    return TrainedRun(tdir, method, card_path, card)


def is_navcot_run(path: Path) -> bool:
    """Whether a folder is a `navcot finetune` run or its adapter/ or model/ (a navcot_method.json there)."""
    path = Path(path)
    return any((d / METHOD_FILE).exists() for d in (path, path / "adapter", path / "model"))


def find_trained_dir(path: Path) -> Path:
    """Accept a run folder or its adapter/ / model/ subfolder."""
    path = Path(path)
    for cand in (path, path / "adapter", path / "model"):
        if (cand / METHOD_FILE).exists():
            return cand
    raise NavcotError(f"{path}: no trained adapter or model found (expected {METHOD_FILE} in it, adapter/ or model/)")


def load_trained_into(model, trained_dir: Path, cfg: MethodConfig) -> None:
    """Load a saved run's trained part into a model already prepared with `apply_method(cfg)`."""
    from safetensors.torch import load_file

    trained_dir = Path(trained_dir)
    saved = read_method(trained_dir)
    if saved["method"] != cfg.method:
        raise NavcotError(f"{trained_dir}: trained with --method {saved['method']}, this run uses {cfg.method}")
    if cfg.method == "bias":
        state = load_file(str(trained_dir / "bias_tuning.safetensors"))
    elif cfg.method == "full":
        from transformers import AutoModelForCausalLM

        state = {n: p for n, p in AutoModelForCausalLM.from_pretrained(trained_dir).named_parameters()}
    else:
        from peft import set_peft_model_state_dict

        set_peft_model_state_dict(model, load_file(str(trained_dir / "adapter_model.safetensors")))
        return
    load_trainable_state(model, state, str(trained_dir))


def load_trained(path, base_model: str | None = None, dtype=None, device: str = "cpu"):
    """(model, tokenizer) ready for generation from a `navcot finetune` output folder."""
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from .hub import resolve_model

    tdir = find_trained_dir(Path(path))
    saved = read_method(tdir)
    cfg = MethodConfig(**{k: v for k, v in saved.items() if k in MethodConfig.__dataclass_fields__})
    run_dir = tdir.parent
    base = (
        None
        if cfg.method == "full"
        else resolve_model(base_model or saved["base_model"], f"{tdir / METHOD_FILE}: base model")
    )
    tok_dir = run_dir / "tokenizer" if (run_dir / "tokenizer").exists() else base
    tokenizer = AutoTokenizer.from_pretrained(tok_dir)
    if cfg.method == "full":
        model = AutoModelForCausalLM.from_pretrained(tdir, dtype=dtype, device_map={"": device})
    else:
        model = apply_method(AutoModelForCausalLM.from_pretrained(base, dtype=dtype, device_map={"": device}), cfg)
        load_trained_into(model, tdir, cfg)
    model.eval()
    return model, tokenizer


# ---------------------------------------------------------------- rollout's trained inputs


def check_trained_runs(
    model: str | Path | None, adapter: str | Path | None, flags: tuple[str, str] = ("--model", "--adapter")
) -> list[str]:
    """rollout's --model and --adapter, before anything loads: a finetune run among them is finished,
    and an adapter's run was trained on this --model. Returns warnings to show: a full finetune given
    as --adapter runs on its own weights, so --model is not what runs. `flags`: the options that named
    them (the verifier's are --verifier-model and --verifier-adapter)."""
    from .hub import resolve_model

    model_flag, adapter_flag = flags
    if model is not None and Path(model).exists():
        read_trained_run(model, model_flag)  # a full finetune's model/ (or its run folder)
    run = read_trained_run(adapter, adapter_flag) if adapter is not None else None
    if run is not None and run.method.get("method") == "full":
        unused = f"; {model_flag} {model} is not used" if model is not None else ""
        return [
            (
                f"{adapter_flag} {adapter} is a full finetune ({run.trained_dir} holds every weight): the model that "
                f"runs is {run.trained_dir}{unused}"
            )
        ]
    if run is not None and model is not None:
        run.check_base(resolve_model(model, model_flag), model_flag)
    if run is None and adapter is not None and model is not None:
        a = Path(adapter)
        if a.is_dir() and (a / "config.json").is_file() and not (a / "adapter_config.json").is_file():
            return [
                (
                    f"{adapter_flag} {adapter} is a whole model (config.json, no adapter_config.json): the model that "
                    f"runs is {adapter}; {model_flag} {model} is not used"
                )
            ]
    return []
