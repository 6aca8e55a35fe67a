"""`finetune --report-to`: the run's losses and metrics in an experiment tracker, through accelerate's own.

    navcot finetune ... --report-to tensorboard      # event files in OUT/logs/navcot-finetune/
    tensorboard --logdir OUT/logs

Every optimizer step logs `train/loss`, `train/lr` and `train/tokens` at its step; the end logs the held-out
metrics (`eval/...`) at the last step; the run's settings are the tracker's config. TensorBoard writes inside
the run folder (offline by nature); trackio keeps its local store, wandb honours WANDB_MODE=offline. A tracker
whose package is not installed is one line naming it, before anything loads.
"""

from __future__ import annotations

import importlib.util
from dataclasses import asdict
from pathlib import Path

from ..errors import NavcotError

TRACKERS = {"none": None, "tensorboard": "tensorboard", "trackio": "trackio", "wandb": "wandb"}  # name -> package
PROJECT = "navcot-finetune"  # the tracker's project (TensorBoard: the folder under OUT/logs)


def check_tracker(name: str) -> None:
    if name not in TRACKERS:
        raise NavcotError(f"--report-to {name!r}: expected one of {', '.join(TRACKERS)}")
    package = TRACKERS[name]
    if package is not None and importlib.util.find_spec(package) is None:
        raise NavcotError(f"--report-to {name}: the {package} package is not installed (pip install {package})")


def tracker_settings(cfg, out: Path) -> dict:
    """The Accelerator's tracker arguments: none, or the tracker with its files under OUT/logs."""
    if cfg.report_to == "none":
        return {}
    from accelerate.utils import ProjectConfiguration

    where = ProjectConfiguration(project_dir=str(out), logging_dir=str(Path(out) / "logs"))
    return {"log_with": cfg.report_to, "project_config": where}


def start_tracking(cfg, acc, out: Path) -> None:
    """The tracker's run, its config the run's settings."""
    if cfg.report_to == "none":
        return
    settings = {k: v for k, v in asdict(cfg).items() if isinstance(v, (int, float, str, bool))}
    acc.init_trackers(PROJECT, config=settings)


def end_tracking(cfg, acc, metrics: dict, step: int) -> None:
    """The held-out metrics at the last step; the tracker's files closed."""
    if cfg.report_to == "none":
        return
    numbers = {f"eval/{k}": v for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    if numbers:
        acc.log(numbers, step=step)
    acc.end_training()


def tracking_card(cfg) -> dict:
    """What the run card says of the tracker: which, and where its files are inside the run."""
    if cfg.report_to == "none":
        return {}
    where = {"logs": f"logs/{PROJECT}"} if cfg.report_to == "tensorboard" else {"project": PROJECT}
    return {"report_to": cfg.report_to, **where}
