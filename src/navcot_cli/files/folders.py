"""navcot's folders: the marker that lists the files navcot wrote in a folder, and whether a folder may be written.

Every folder navcot writes carries MARKER, a small JSON file listing the files navcot put there and
the stage that made it. An existing folder is replaced only when it is empty, or when navcot made it
(MARKER), every file in it is one navcot listed, and the user said --overwrite to the stage that made
it: no file navcot did not write is removed, and one stage never replaces another's folder (a model,
a finetune run).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .locks import current_stage

MARKER = ".navcot"


def all_files(root: Path) -> list[str]:
    """Every file under `root` (hidden ones too), as sorted relative POSIX paths, the marker left out."""
    out = []
    for d, _, names in os.walk(root):
        for n in names:
            rel = (Path(d) / n).relative_to(root).as_posix()
            if rel != MARKER:
                out.append(rel)
    return sorted(out)


def write_marker(folder: str | os.PathLike, files: list[str] | None = None, grows: tuple[str, ...] = ()) -> None:
    """Mark `folder` as navcot's: `files` it wrote (None: all files in it now); `grows`, the sub-folders
    (and files) whose whole content is navcot's while it is still being written (a finetune run's
    checkpoints/, and what its end writes: a disk that fills there leaves files no list names yet)."""
    from .. import __version__

    folder = Path(folder)
    files = all_files(folder) if files is None else sorted(files)
    marker = {"navcot": __version__, "files": files, "grows": list(grows)}
    stage = current_stage()
    if stage:  # navcot called from Python leaves it out: no stage to compare with
        marker["stage"] = stage
    with open(folder / MARKER, "w", encoding="utf-8") as f:
        json.dump(marker, f, indent=0)
        f.write("\n")


def ensure_navcot_dir(folder: str | os.PathLike, grows: tuple[str, ...] = ()) -> Path:
    """Create `folder` (or adopt it while empty) and mark it as navcot's; a marked folder is left as it is."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / MARKER).is_file():
        write_marker(folder, files=[], grows=grows)
    return folder


def _marker(folder: Path) -> dict | None:
    try:
        m = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    return m if isinstance(m, dict) else None


def foreign_files(folder: str | os.PathLike) -> list[str]:
    """The files in `folder` that navcot did not write (all of them when it carries no marker)."""
    folder = Path(folder)
    have = all_files(folder)
    m = _marker(folder)
    if m is None:
        return have
    listed = set(m.get("files") or [])
    growing = m.get("grows") or []
    listed |= set(growing)  # a file being written (run_card.json)
    grows = tuple(f"{g.rstrip('/')}/" for g in growing)
    return [f for f in have if f not in listed and not f.startswith(grows)]


def is_empty_dir(folder: Path) -> bool:
    return all(e.name == MARKER for e in folder.iterdir())


def other_stage(folder: Path) -> str | None:
    """The stage that made navcot folder `folder` when it is not the running one (None when it is, or when
    either is unknown: a folder of an older navcot, or navcot called from Python)."""
    made_by = (_marker(folder) or {}).get("stage")
    now = current_stage()
    return made_by if isinstance(made_by, str) and now and made_by != now else None


def folder_problem(path: str | os.PathLike, overwrite: bool, flag: str = "--out", resume: bool = False) -> str | None:
    """Why a navcot folder may not be written at `path` now (one line), or None.

    Absent or empty: fine. Otherwise it must be navcot's (MARKER) and hold only files navcot wrote, and
    then `overwrite` (replace it) or `resume` (a command that continues its own folder) must be given."""
    path = Path(path)
    if not path.exists():
        return None
    if not path.is_dir():
        return f"{flag} {path}: is a file, expected a folder"
    if is_empty_dir(path):
        return None
    if not (path / MARKER).is_file():
        first = min(e.name for e in path.iterdir())
        return (
            f"{flag} {path}: holds files navcot did not write ({first}); navcot writes a new folder and would "
            "replace this one: choose a new or empty folder"
        )
    made_by = other_stage(path)
    if made_by:
        return (
            f"{flag} {path}: holds the output of `navcot {made_by}` (its {MARKER} marker), which "
            f"`navcot {current_stage()}` never replaces, --overwrite or not: choose another folder"
        )
    if resume:  # it continues its own folder, removing nothing
        return None
    foreign = foreign_files(path)
    if foreign:
        return (
            f"{flag} {path}: holds {foreign[0]}, which navcot did not write; move it away or choose another "
            "folder (--overwrite never removes files navcot did not write)"
        )
    if overwrite:
        return None
    if (path / "checkpoints").is_dir() and not (path / "run_card.json").exists():  # a finetune run cut short
        return (
            f"{flag} {path}: holds an unfinished navcot run; pass --resume to continue it, --overwrite to "
            "replace it, or choose another folder"
        )
    return f"{flag} {path}: holds an earlier navcot output; pass --overwrite to replace it, or choose another folder"
