"""The one progress bar every long stage shows (caption, landmarks, label, rollout, report)."""

from __future__ import annotations

from contextlib import contextmanager


@contextmanager
def progress(total: int, desc: str, quiet: bool = False):
    """A rich progress bar on stderr; yields `advance(n=1)`. Silent with quiet=True."""
    if quiet:
        yield lambda n=1: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=False,
    ) as bar:
        task = bar.add_task(desc, total=total)
        yield lambda n=1: bar.advance(task, n)
