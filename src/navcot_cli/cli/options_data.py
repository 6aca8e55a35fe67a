"""Options of what a command reads: dataset subsets and versions, captions, the prompt settings, and
each command's own input files (labels, landmarks, images, reasoning) and selections of episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from ..records.formats import FORMATS, SFT_TASKS
from .options import CaptionFormat, HistoryMode, ImageLayout, SplConvention, Style, TemplateName, check_tasks

# The names `navcot schema` lists: a Literal, so a typo fails at parse time, listing them.
RecordFormat = Literal[tuple(FORMATS)]  # type: ignore[valid-type]

Subset = Annotated[
    str | None,
    typer.Option(
        "--subset",
        help="A published evaluation subset by name (mapgpt72: NavGPT/MapGPT's 72 scenes, "
        "216 R2R instructions from train and val_unseen), or a subset .json file; with --split, only its "
        "episodes of that split.",
    ),
]
ReverieVersion = Annotated[
    Literal["v1", "v2"] | None,
    typer.Option(
        "--version",
        help="REVERIE only: v1 (the original release, the REVERIE paper's counts) or v2 "
        "(revised, has train). Default v2.",
        show_default=False,
    ),
]
R4RFile = Annotated[
    Path | None,
    typer.Option(
        "--r4r",
        help="R4R only: read this R4R file (as `navcot data make-r4r` writes it) instead of "
        "R4R/R4R_{split}.json under the data folder (generated in memory when that is absent too).",
    ),
]

# Prompt settings: the same four flags on build-sft and rollout (a finetuned model remembers them).
Template = Annotated[
    TemplateName | None, typer.Option("--template", help="Prompt template (default: navcot; rollout: from --mode).")
]
DirectionStyle = Annotated[Style, typer.Option("--style", help="Direction wording (mapgpt says 'turn around').")]
History = Annotated[HistoryMode, typer.Option("--history", help="History field: last (the released code) or full.")]
ReleasedStartBug = Annotated[
    bool, typer.Option("--released-start-bug", help="Measure step-0 directions from heading 0, as the released code.")
]
Tasks = Annotated[
    str | None, typer.Option("--tasks", help=f"Comma list of {', '.join(SFT_TASKS)}.", callback=check_tasks)
]
Captions = Annotated[
    str,
    typer.Option("--captions", help="Caption source: a canonical captions JSONL, 'langnav', 'navgpt' or 'navcot:DIR'."),
]
# What an option shows (text.observations): a prompt setting too, on build-sft and rollout.
Observations = Annotated[
    Literal["captions", "images", "both"],
    typer.Option(
        "--observations",
        help="What each option shows the model: its view's caption (NavCoT), the view's image (a vision "
        "model), or both. Images come from --views.",
    ),
]
ImageSize = Annotated[
    int,
    typer.Option("--image-size", min=8, max=4096, help="--observations images|both: a view's longer side in pixels."),
]
Views = Annotated[
    Path | None,
    typer.Option(
        "--views",
        help="--observations images|both: the folder of views, VIEWS/{scan}/{viewpoint}/{view}.png or .jpg "
        "(default DATA/views, as `navcot data synthetic --views` writes it).",
    ),
]
ReportViews = Annotated[
    Path | None,
    typer.Option(
        "--views",
        help="A visual rollout's folder of views, VIEWS/{scan}/{viewpoint}/{view}.png or .jpg, for the options' "
        "images (default: the one its run card names, else DATA/views).",
    ),
]


def caption_file(captions: str) -> Path | None:
    """The file --captions names, or None for a source read from the data folder (langnav, navgpt, navcot:DIR)."""
    return None if captions in ("langnav", "navgpt") or captions.startswith("navcot:") else Path(captions)


# build-sft
Labels = Annotated[
    Path | None,
    typer.Option(
        "--labels",
        help="Imagination labels JSONL {instr_id, step, label} (label-imagination; '-': standard input).",
    ),
]
ExtraEpisodes = Annotated[
    Path | None, typer.Option("--extra-episodes", help="More episodes in R2R format (augmentation data).")
]
NPaths = Annotated[
    int | None,
    typer.Option(
        "--n-paths", min=1, max=1_000_000_000, help="Low-resource: keep N trajectories (all their instructions)."
    ),
]
NScans = Annotated[
    int | None,
    typer.Option(
        "--n-scans", min=1, max=100_000, help="Low-resource, with --n-paths: draw the trajectories from M scans."
    ),
]

# score
ScoreSplit = Annotated[
    str | None,
    typer.Option(
        "--split", help="Split to score against, e.g. val_unseen. With --subset: narrow the subset to this split."
    ),
]
Partial = Annotated[
    bool,
    typer.Option(
        "--partial",
        help="Score only the episodes the file holds (a rollout's --limit or --shard) "
        "and say how many of the split that is.",
    ),
]
CollapseTurns = Annotated[
    bool,
    typer.Option(
        "--collapse-turns",
        help="Count a viewpoint repeated by turns in place once. Default: one DTW "
        "row per logged viewpoint, as HAMT and google-research r4r score simulator logs.",
    ),
]
SplRule = Annotated[
    SplConvention,
    typer.Option(
        "--spl-convention",
        help="hamt: L = ground-truth path length, max(TL, L, 0.01) (HAMT/DUET, NavCoT); "
        "anderson: L = shortest start-goal distance (Matterport3DSimulator eval.py).",
    ),
]
AllowTeleport = Annotated[bool, typer.Option("--allow-teleport", help="Accept moves between non-adjacent viewpoints.")]

# report
ReasoningIn = Annotated[
    Path, typer.Option("--reasoning", help="Rollout reasoning JSONL (one line per step; '-': standard input).")
]
ReportLandmarks = Annotated[
    Path | None,
    typer.Option(
        "--landmarks",
        help="extract-landmarks JSONL ('-': standard input); without it the imagination is matched against the "
        "instruction text.",
    ),
]
Episodes = Annotated[str | None, typer.Option("--episodes", help="Only these instr_ids, comma-separated.")]
Sample = Annotated[
    int | None,
    typer.Option("--sample", min=1, max=1_000_000_000, help="Only a random sample of N episodes (with --seed)."),
]

# caption and label-imagination: the view images
Images = Annotated[Path, typer.Option("--images", help="Folder of rendered views or of Matterport scans.")]
ViewLayout = Annotated[
    ImageLayout,
    typer.Option(
        "--layout",
        help="views: IMAGES/{scan}/{viewpoint}/{view}.jpg; skybox: IMAGES/{scan}/matterport_skybox_images/ "
        "holding {vp}_skybox{0..5}_sami.jpg (navcot renders the 36 views).",
    ),
]
Scans = Annotated[str | None, typer.Option("--scans", help="Comma-separated scan ids (default: every scan in IMAGES).")]
OnlyCandidateViews = Annotated[
    bool,
    typer.Option(
        "--only-candidate-views",
        help="Caption only the views that can become options: each viewpoint's views of its navigable neighbours.",
    ),
]
CaptionSplits = Annotated[
    str,
    typer.Option(
        "--split", help="Comma-separated splits: only scans with episodes in them (default: all scans in IMAGES)."
    ),
]
CaptionPrompt = Annotated[
    str,
    typer.Option(
        "--prompt",
        help="BLIP: the conditional prefix each caption starts with ('' for none, e.g. 'a photo of'). A "
        "vision-language model: the instruction asked about each view ('': 'Describe this view in one short "
        "phrase.').",
    ),
]
CaptionImageSize = Annotated[
    int,
    typer.Option(
        "--image-size",
        min=8,
        max=4096,
        help="A vision-language model (or --backend openai): a view's longer side in pixels (BLIP resizes itself).",
    ),
]
LandmarksIn = Annotated[
    Path, typer.Option("--landmarks", help="Landmarks JSONL from extract-landmarks ('-': standard input).")
]
LabelCaptions = Annotated[
    str,
    typer.Option("--captions", help="text mode: captions JSONL, or langnav / navgpt (read from the data folder)."),
]
LabelImages = Annotated[
    str | None, typer.Option("--images", help="image mode: folder of views or of Matterport scans.")
]
LabelViewLayout = Annotated[
    ImageLayout, typer.Option("--layout", help="image mode: views or skybox (see navcot caption).")
]

# navcot data ...
RequiredSplits = Annotated[
    list[str] | None, typer.Option("--split", help="A split that must be usable (repeatable), e.g. val_unseen.")
]
Deep = Annotated[bool, typer.Option("--deep", help="Read every caption file to count captioned views.")]
WorldOut = Annotated[Path, typer.Option("--out", "-o", help="Folder to write the synthetic data folder into.")]
WorldScans = Annotated[
    int,
    typer.Option(
        "--scans", min=3, max=1000, help="Number of scans, 3-1000 (the last --unseen-scans are val_unseen/test)."
    ),
]
UnseenScans = Annotated[
    int,
    typer.Option(
        "--unseen-scans", min=1, max=999, help="Scans kept for val_unseen/test (R2R: 11 of 72), fewer than --scans."
    ),
]
WorldViews = Annotated[
    bool,
    typer.Option(
        "--views/--no-views",
        help="Also draw OUT/views/{scan}/{viewpoint}/{view}.png: the image of every view that looks at a "
        "neighbour (its room's colour, its object's shape), for --observations images.",
    ),
]
TrainPaths = Annotated[
    int,
    typer.Option("--train-paths", min=1, max=100_000, help="R2R train paths, at most 100,000 (3 instructions each)."),
]
ValPaths = Annotated[
    int, typer.Option("--val-paths", min=1, max=10_000, help="Paths per validation/test split, at most 10,000.")
]
R2RSplit = Annotated[str, typer.Option("--split", help="R2R split to join: train, val_seen or val_unseen.")]
R4ROut = Annotated[Path, typer.Option("--out", "-o", help="Output JSON file (r4r format: indent 2, sorted keys).")]
SourceFormat = Annotated[CaptionFormat, typer.Option("--format", help="Source format.")]
CaptionsOut = Annotated[
    Path,
    typer.Option(
        "--out", "-o", help="Canonical captions JSONL {scan, viewpoint, view, caption} ('-': standard output)."
    ),
]
CaptionSource = Annotated[
    Path | None,
    typer.Option(
        "--source", help="The format's folder (file for jsonl). Default for langnav/navgpt: the data folder's copy."
    ),
]
SourceScans = Annotated[str | None, typer.Option("--scans", help="Comma list of scans (default: all in the source).")]
GroundTruthSplit = Annotated[str, typer.Option("--split", help="Split with ground truth, e.g. val_unseen.")]
FollowReference = Annotated[
    bool,
    typer.Option(
        "--follow-reference",
        help="Walk the annotated path instead of the shortest path to the "
        "nearest goal (every metric perfect, R4R and RxR included).",
    ),
]
Turns = Annotated[bool, typer.Option("--turns", help="Log a turn in place before each move, like simulator logs.")]
WalkSteps = Annotated[int, typer.Option("--steps", min=1, max=1000, help="Random moves before stopping, 1-1000.")]
FileToCheck = Annotated[Path, typer.Argument(help="The file to check ('-': standard input).")]
RecordFormatOption = Annotated[
    RecordFormat,
    typer.Option("--format", metavar="<format>", help="Its format: " + ", ".join(FORMATS) + " (see `navcot schema`)."),
]

# merge-rollouts, schema
RolloutParts = Annotated[
    list[Path],
    typer.Argument(
        help="Shard outputs: predictions files (their .episodes.jsonl beside them) or the .episodes.jsonl files."
    ),
]
SchemaName = Annotated[RecordFormat | None, typer.Argument(help="A format: " + ", ".join(FORMATS) + ". Default: all.")]
