"""build-sft with --observations images|both: which views its prompts show, and the records that name them.

The views are known before a record is written: teacher forcing stands on the expert path's viewpoints,
and an option's view (the one that looks at a neighbour) does not depend on where the agent faces. So
build-sft checks every image up front (`env.views.check_views`) and fails in one line, not halfway.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

from ..records import SFTSample, ViewRef
from ..records.view_markers import prompt_views


def shown_views(builder, episodes) -> Iterator[tuple[str, str, int]]:
    """(scan, viewpoint, view) of every option view the episodes' expert steps show (`TeacherForcing`)."""
    seen = set()
    for ep in episodes:
        for vp in ep.path:
            if (ep.scan, vp) in seen:
                continue
            seen.add((ep.scan, vp))
            for c in builder.candidates_at(ep.scan, vp):
                yield ep.scan, vp, c.view_index


def checked_views(cfg, data_dir: Path, builder, episodes):
    """A `BuildSFTConfig` showing images with its folder of views resolved (--views, else DATA/views), once
    every view the episodes show is in it (else one NavcotError line); a captions config as it is."""
    from ..env.views import check_views, resolved_views

    if cfg.observations == "captions":
        return cfg
    views = resolved_views(cfg.views or Path(data_dir) / "views")
    check_views(views, shown_views(builder, episodes))
    return replace(cfg, views=views)


def with_views(rec: SFTSample) -> SFTSample:
    """The record with `images`: the views its prompt's markers name, in order."""
    return replace(rec, images=tuple(ViewRef(*v) for v in prompt_views(rec.prompt)))
