"""The view images of a visual rollout's options, as `navcot report`'s step cards show them.

A rollout with `--observations images|both` writes each option's view into its prompt as a marker,
`<|view:SCAN/VIEWPOINT/VIEW|>` (`text.observations`), one per move in the options' order (the report's step
analysis pairs them: `report_analysis._options_with_views`), and its run card (`OUT.episodes.jsonl.run.json`) names
the folder of views and the image size the model was shown (`settings.views`, `settings.image_size`). A text
rollout's prompts hold no marker: its report shows no image.

Each marker becomes an `<img>` whose source is a PNG data URL of the view at the rollout's image size (its
longer side capped at THUMB_SIDE), so the page stays one file that opens anywhere: relative links to the views
folder would break as soon as report.html leaves the machine that holds the views. Size guard: a view is
encoded once however often it is shown, and when the page's images would pass IMAGE_BUDGET bytes the report is
refused in one line that says to show fewer episodes, rather than written as a page a browser chokes on.

The folder of views: `report --views`, else the run card's, else DATA/views. A missing view image is one line
naming the file, before anything is written, as every other missing input of the report is.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass
from pathlib import Path

from ..errors import NavcotError

THUMB_SIDE = 224  # a thumbnail's longer side at most (the default --image-size; a larger rollout is shrunk)
IMAGE_BUDGET = 32 * 2**20  # bytes of data URLs one page may hold


@dataclass(frozen=True)
class ReportViews:
    """What the report page needs to show a visual rollout's views (thumbnails as data URLs)."""

    views: Path  # the folder of views the thumbnails came from
    image_size: int  # the rollout's --image-size (the thumbnails' longer side, up to THUMB_SIDE)
    observations: str  # images | both (the run card's; "images" without a card)
    urls: dict[tuple[str, str, int], str]  # (scan, viewpoint, view) -> its data URL


def _rollout_settings(predictions: Path) -> dict:
    """The settings of the rollout's run card beside its predictions ({} for standard input or no card)."""
    from ..files.fingerprint import card_path
    from ..files.reads import load_json

    if str(predictions) == "-":
        return {}
    card = card_path(Path(str(predictions) + ".episodes.jsonl"))
    obj = load_json(card) if card.is_file() else {}
    settings = obj.get("settings") if isinstance(obj, dict) else None
    return settings if isinstance(settings, dict) else {}


def shown_views(rows: list[dict]) -> dict[tuple[str, str, int], int]:
    """Every view the shown steps' options name -> how many times it is shown, in first-seen order."""
    counts: dict[tuple[str, str, int], int] = {}
    for r in rows:
        for s in r["chain"]:
            for o in s["options"]:
                if o.get("view"):
                    ref = tuple(o["view"])
                    counts[ref] = counts.get(ref, 0) + 1
    return counts


def view_images(predictions: Path, rows: list[dict], data_dir: Path, views: Path | None) -> ReportViews | None:
    """The thumbnails of every view the shown steps offer (None: a text rollout, no view markers)."""
    from ..env.views import check_views
    from ..text.observations import DEFAULT_IMAGE_SIZE

    counts = shown_views(rows)
    if not counts:
        return None
    settings = _rollout_settings(predictions)
    folder = Path(views or settings.get("views") or Path(data_dir) / "views")
    size = settings.get("image_size")
    size = size if isinstance(size, int) and size > 0 else DEFAULT_IMAGE_SIZE
    check_views(folder, counts)  # a missing image: one line naming it, nothing written yet
    urls, total = {}, 0
    for ref, n in counts.items():
        urls[ref] = _data_url(folder, ref, min(size, THUMB_SIDE))
        total += n * len(urls[ref])
        if total > IMAGE_BUDGET:
            raise NavcotError(
                f"{folder}: the view images of these {len(rows)} episodes would put more than {IMAGE_BUDGET:,} "
                "bytes into report.html (its limit for images); show fewer episodes with --sample N or --episodes"
            )
    return ReportViews(folder, size, str(settings.get("observations") or "images"), urls)


def _data_url(folder: Path, ref: tuple[str, str, int], side: int) -> str:
    from ..env.views import load_view

    buf = io.BytesIO()
    load_view(folder, *ref, size=side).save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
