"""Check a command's inputs and outputs before any work: no command writes onto one of its inputs.

Every command calls `check_outputs` once, right after parsing and before it loads a model or
creates a file. It refuses, in one line:
- an output that is a directory where a file is expected (or a file where a folder is expected),
  or that sits under a file, or whose folder cannot be written;
- an output that is the same file as an input (compared by resolved path and by inode, so a
  symlink or a hard link to the input is caught too), including the split, connectivity and
  caption files of the data folder when the command reads that folder;
- two outputs of one command that are the same file.
An input that is a directory where a file is expected is refused too (`check_inputs`).

It creates nothing: folders are made by the writers, after the checks passed.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Iterable

from .errors import NavcotError

# The data folder's files that stages read (official layout); one level deep is enough for
# the splits and connectivity, two for captions/<source>/<scan>.json.
DATA_SUBDIRS = ("connectivity", "R2R", "R4R", "RxR", "REVERIE", "captions")

PathLike = str | os.PathLike


def _paths(items: Iterable[PathLike | None]) -> list[Path]:
    return [Path(p) for p in items if p is not None and str(p) != "-"]


def _first_existing_parent(p: Path) -> Path:
    q = p.absolute().parent
    while not q.exists():
        q = q.parent
    return q


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _check_writable(p: Path, flag: str, folder: bool) -> None:
    if p.exists():
        if folder and not p.is_dir():
            raise NavcotError(f"{flag} {p}: is a file, expected a folder")
        if not folder and p.is_dir():
            raise NavcotError(f"{flag} {p}: is a directory, expected a file")
        if not os.access(p, os.W_OK):
            raise NavcotError(f"{flag} {p}: not writable")
        return
    parent = _first_existing_parent(p)
    if not parent.is_dir():
        raise NavcotError(f"{flag} {p}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise NavcotError(f"{flag} {p}: cannot create it, {parent} is not writable")


def data_files(data_dir: PathLike) -> list[Path]:
    """The files a stage may read from the data folder (splits, connectivity, captions)."""
    root = Path(data_dir)
    out = []
    for sub in DATA_SUBDIRS:
        d = root / sub
        if not d.is_dir():
            continue
        for p in d.iterdir():
            if p.is_file():
                out.append(p)
            elif sub == "captions" and p.is_dir():
                out.extend(q for q in p.iterdir() if q.is_file())
    return out


def check_inputs(files: Iterable[PathLike | None] = (), folders: Iterable[PathLike | None] = ()) -> None:
    """Inputs that exist must be of the right kind (a file, a folder). Missing ones are the stage's to report."""
    for p in _paths(files):
        if p.is_dir():
            raise NavcotError(f"{p}: is a directory, expected a file")
    for p in _paths(folders):
        if p.exists() and not p.is_dir():
            raise NavcotError(f"{p}: is a file, expected a folder")


def check_outputs(
    files: Iterable[PathLike | None] = (),
    folders: Iterable[PathLike | None] = (),
    inputs: Iterable[PathLike | None] = (),
    data_dir: PathLike | None = None,
    flag: str = "--out",
) -> None:
    """Refuse outputs that cannot be written or that are one of the inputs (see the module docstring).

    `files` are output files (for a folder output, name the files it will write there too),
    `folders` output folders; `inputs` the files and folders the command reads; `data_dir` the data folder
    it reads, whose split, connectivity and caption files then count as inputs.
    """
    out_files, out_folders = _paths(files), _paths(folders)
    ins = _paths(inputs)
    for p in out_folders:  # first, so a folder that is a file is named as such
        _check_writable(p, flag, folder=True)
    for p in out_files:
        _check_writable(p, flag, folder=False)
    check_inputs(files=[p for p in ins if not p.is_dir()])

    for i, a in enumerate(out_files):
        for b in out_files[i + 1 :]:
            if _same(a, b):
                raise NavcotError(f"{flag} {a}: the same file as another output of this command ({b})")

    existing = [p for p in out_files if p.exists()]
    for folder in out_folders:
        for inp in ins:
            if _same(folder, inp):
                raise NavcotError(f"{flag} {folder}: is an input of this command; choose another folder")
    if not existing:
        return  # a file that does not exist yet cannot be an input
    candidates = list(ins)
    if data_dir is not None and Path(data_dir).is_dir():
        candidates += data_files(data_dir)
    for out in existing:
        for inp in candidates:
            if inp.is_file() and _same(out, inp):
                what = "an input of this command" if inp in ins else "a file of the data folder this command reads"
                raise NavcotError(f"{flag} {out}: is {what} ({inp}); choose another output file")



_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")


def check_model(model: PathLike, flag: str = "--model") -> None:
    """A model argument is a folder holding config.json, or (when no such path exists) a hub id `org/name`."""
    p = Path(model)
    if p.exists():
        if not p.is_dir():
            raise NavcotError(f"{flag} {p}: is a file, expected a model folder")
        if not (p / "config.json").is_file() and not (p / "adapter_config.json").is_file():
            raise NavcotError(f"{flag} {p}: not a model folder (no config.json in it)")
    else:  # a hub id must be cached (offline) or fetchable: one line naming both tries otherwise
        from .models.hub import resolve_model

        resolve_model(str(model), flag)
