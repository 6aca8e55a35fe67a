"""Bad input to the commands shown view images (build-sft, finetune, rollout).

Each case: one line, nothing touched (the rule: bad_input_world.py).
"""

from __future__ import annotations

import pytest
from bad_input_world import (
    VISUAL,
    check_one_line,
)

# (id, argv(p, out) -> tuple, a needle the one line must contain)
CASES = [
    *[  # what an option shows: images from a folder of views (--observations images), a VLM's training
        (f"{cmd}-{name}", lambda p, o, c=cmd, f=flags: VISUAL[c](p, o) + f(p), needle)
        for cmd in ("build-sft", "finetune", "rollout")
        for name, flags, needle in (
            ("view-missing", lambda p: ("--views", p.views_missing), "view image missing"),
            ("views-flat", lambda p: ("--views", p.views_flat), "not in viewpoint folders"),
            ("views-link-loop", lambda p: ("--views", p.views_loop), "views_loop: a symbolic link loop"),
            ("views-unscanned", lambda p: ("--views", p.views_unscanned), "not a folder of views laid out by scan"),
            ("view-bomb", lambda p: ("--views", p.views_bomb), "more pixels than navcot decodes"),
            ("view-truncated", lambda p: ("--views", p.views_truncated), "not a readable image"),
            ("jpeg-view-truncated", lambda p: ("--views", p.views_jpeg_cut), "image file is truncated"),
            ("view-not-an-image", lambda p: ("--views", p.views_text), "not a readable image"),
        )
    ],
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_touches_nothing(navcot, inputs, tmp_path, monkeypatch, case):
    check_one_line(navcot, inputs, tmp_path, monkeypatch, case)
