"""A finetune run's checkpoints and `--resume`: what must match to continue a run, and the state saved.

checkpoints/step-N/state.pt holds the trainable tensors, the optimizer state, the torch RNG state,
the loss history and the run's fingerprint key; the batch of step s is a pure function of (seed, s),
so resuming from it reproduces the unbroken run. The two newest checkpoints are kept.
"""

from __future__ import annotations

import shutil
import sys
from dataclasses import asdict
from pathlib import Path

from ..errors import NavcotError
from ..files.atomic import atomic_open
from ..files.fingerprint import first_difference, normalise
from ..files.folders import all_files, ensure_navcot_dir, foreign_files
from ..models.weights.hub import resolve_model
from ..models.weights.peft_methods import load_trainable_state, trainable_state

# What a run writes into its folder before it is finished (the marker lists its files only at the end):
# the checkpoints, then the trained model or adapter, the tokenizer, the plot and the card.
RUN_GROWS = ("checkpoints", "model", "adapter", "tokenizer", "loss_curve.png", "run_card.json", "logs")


def local_model(spec: str):
    """A hub id's cached snapshot (so its content is what is fingerprinted), a folder as it is."""
    try:
        return resolve_model(spec)
    except NavcotError:
        return spec


def resume_key(cfg, precision: str | None = None, device: str | None = None, vision=None) -> dict:
    """What must match for a resumed run to continue the same run (not e.g. --quiet or --eval): the
    training settings (of a `FinetuneConfig`), and the base model, train data and --init-from run by
    content hash (a changed train file or a model replaced in the same folder is another run); a VLM's
    (`vision_sft.VisionInputs`) also what its records show, the image size, the shown views by content
    and whether the projector trains (a text run's key is as it was)."""
    from ..files.fingerprint import content_hash, model_ref

    keep = (
        "lr",
        "min_lr",
        "weight_decay",
        "warmup_frac",
        "grad_clip",
        "max_length",
        "global_batch",
        "epochs",
        "max_steps",
        "max_episodes",
        "seed",
        "hf_split",
        "precision",
    )
    d = {
        "stage": "finetune",
        "model": model_ref(local_model(cfg.model)),
        "train": content_hash(cfg.train) if cfg.train else None,
        "hf_dataset": model_ref(cfg.hf_dataset) if cfg.hf_dataset else None,
        "init_from": model_ref(local_model(cfg.init_from)) if cfg.init_from else None,
        "tasks": list(cfg.tasks) if cfg.tasks else None,
    }
    d.update({k: getattr(cfg, k) for k in keep})
    if precision is not None:  # what --precision auto resolved to on this machine
        d["precision"] = precision
    if device is not None:  # what --device auto resolved to
        d["device"] = device
    if vision is not None:
        d["vision"] = {**vision.card(), "train_projector": cfg.train_projector}
        d["vision"].pop("views")  # where the views are is not what they are (their content is)
    return {**d, "method": asdict(cfg.method)}


def latest_checkpoint(out: Path) -> Path | None:
    ck = sorted((out / "checkpoints").glob("step-*/state.pt"), key=lambda p: int(p.parent.name[5:]))
    return ck[-1] if ck else None


def save_checkpoint(
    out: Path, step: int, model, optimizer, history: list, key: dict | None = None, keep: int = 2
) -> None:
    import torch

    ensure_navcot_dir(out, grows=RUN_GROWS)
    d = out / "checkpoints" / f"step-{step}"
    d.mkdir(parents=True, exist_ok=True)
    from ..files.save_errors import writing

    with writing(d / "state.pt"), atomic_open(d / "state.pt", "wb") as f:  # a kill leaves a temp file
        torch.save(
            {
                "step": step,
                "trainable": trainable_state(model),
                "optimizer": optimizer.state_dict(),
                "rng": torch.get_rng_state(),
                "history": history,
                "key": key,
            },
            f,
        )
    for old in sorted((out / "checkpoints").glob("step-*"), key=lambda p: int(p.name[5:]))[:-keep]:
        shutil.rmtree(old, ignore_errors=True)


def no_checkpoint_problem(out: Path) -> str | None:
    """Why --resume cannot continue the run in `out` when it holds no checkpoint (one line), or None when `out`
    holds nothing of a run yet (absent, empty, or only files navcot did not write): such a run just starts, so
    a job that always passes --resume can be started and restarted with the same line."""
    if not out.is_dir() or not set(all_files(out)) - set(foreign_files(out)):
        return None
    what = (
        "a finished run (run_card.json) whose checkpoints are gone"
        if (out / "run_card.json").is_file()
        else "a run that saved none yet: --save-every N saves them"
    )
    return (
        f"--resume {out}: no checkpoint to continue from (no {out / 'checkpoints'}/step-N/state.pt; {what}); "
        "pass --overwrite to train it anew, or choose another --out"
    )


def check_latest_checkpoint(out: Path) -> None:
    """--resume, before the model loads: there is a checkpoint to continue from (unless `out` holds nothing of
    a run yet), and it is a whole torch archive (a zip whose directory, at its end, a file cut short lacks)."""
    import zipfile

    out = Path(out)
    ck = latest_checkpoint(out)
    if ck is None:
        why = no_checkpoint_problem(out)
        if why:  # it used to train from step 0 and replace the run it was asked to continue
            raise NavcotError(why)
        return
    try:
        with zipfile.ZipFile(ck) as z:
            bad = z.testzip() if ck.stat().st_size < 64 * 2**20 else None  # CRCs of small ones; big ones load
    except (zipfile.BadZipFile, OSError) as e:
        bad = str(e) or type(e).__name__
    if bad:
        raise _torn(ck, bad)


def _torn(ck: Path, reason: str) -> NavcotError:
    """The one line for a checkpoint file that is not whole, found before loading or while loading."""
    return NavcotError(
        f"{ck}: not a whole checkpoint (cut short or overwritten: {reason}); delete its folder "
        f"{ck.parent.name} to resume from the one before, or use another --out to train anew"
    )


def _load_state(ck: Path) -> dict:
    """A checkpoint's saved state; one line for a file cut short or overwritten (torch's own error was a
    traceback, or a bare "Invalid argument")."""
    import torch

    try:
        state = torch.load(ck, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - torch raises RuntimeError, OSError, pickle and EOF errors alike
        raise _torn(ck, (str(e).splitlines() or [type(e).__name__])[0][:120]) from None
    if not isinstance(state, dict) or not {"step", "trainable", "optimizer", "rng"} <= state.keys():
        raise NavcotError(f"{ck}: not a navcot checkpoint (no step, trainable, optimizer and rng state in it)")
    return state


def resume(cfg, out: Path, model, optimizer, key: dict, main: bool) -> tuple[int, list]:
    """(first step, loss history so far): with --resume, the newest checkpoint in `out` loaded into the
    model, the optimizer and the torch RNG (refused when its key differs from `key`); else (0, [])."""
    import torch

    if cfg.resume and (ck := latest_checkpoint(out)) is not None:
        state = _load_state(ck)
        diff = first_difference(state.get("key") or {}, normalise(key))
        if diff:
            raise NavcotError(
                f"{ck}: checkpoint of a run with other settings (fingerprint): {diff}; use another --out to train anew"
            )
        load_trainable_state(model, state["trainable"], str(ck))
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["rng"])
        return state["step"], state["history"]
    if cfg.resume and main:
        print(f"--resume: {cfg.out} holds no run yet; training from step 0", file=sys.stderr)
    return 0, []
