"""The marker a prompt names a view's image by: `<|view:scan/viewpoint/view|>` (a prompt never holds pixels).

A record format's fact (`formats.SFTSample.images` lists the views its prompt's markers name, in order), so
it sits with the records; `text.observations` writes the markers into options, a vision backend swaps each
for its processor's image tokens.
"""

from __future__ import annotations

import re

MARKER = re.compile(r"<\|view:([A-Za-z0-9_.-]+)/([A-Za-z0-9_.-]+)/(\d+)\|>")


def view_marker(scan: str, viewpoint: str, view: int) -> str:
    return f"<|view:{scan}/{viewpoint}/{view}|>"


def prompt_views(prompt: str) -> list[tuple[str, str, int]]:
    """(scan, viewpoint, view) of every view marker in `prompt`, in order."""
    return [(m.group(1), m.group(2), int(m.group(3))) for m in MARKER.finditer(prompt)]


def split_at_views(prompt: str) -> tuple[list[str], list[tuple[str, str, int]]]:
    """The text around the markers (one piece more than views) and the views: what a backend rebuilds."""
    pieces = MARKER.split(prompt)  # text, scan, vp, view, text, ...
    return pieces[::4], [(pieces[i], pieces[i + 1], int(pieces[i + 2])) for i in range(1, len(pieces), 4)]
