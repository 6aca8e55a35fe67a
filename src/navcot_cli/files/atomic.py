"""Atomic writes: a file (`atomic_open`, `write_json`) or a folder (`atomic_dir`) is built beside its target and
renamed into place only on success; a killed write leaves a locked-then-stale temp file the next write removes."""

from __future__ import annotations

import fcntl
import glob
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..errors import NavcotError
from .folders import MARKER, folder_problem, is_empty_dir, write_marker
from .locks import may_replace

TMP_SUFFIX = ".navcot.tmp"  # `<name>.<random>.navcot.tmp` beside its target


def clean_stale_tmp(path: str | os.PathLike) -> int:
    """Remove the temp files a killed atomic write of `path` left beside it; return how many.

    A temp file is locked (`fcntl.flock`) by the process writing it, so one that can be
    locked belongs to a process that is gone.
    """
    path = Path(path)
    n = 0
    if not path.parent.is_dir():
        return 0
    for tmp in list(path.parent.glob(f"{glob.escape(path.name)}.*{TMP_SUFFIX}")):
        try:  # a temp folder (atomic_dir) is locked through its `.lock` file
            fd = os.open(tmp / ".lock" if tmp.is_dir() else tmp, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue  # a live writer holds it
        try:
            shutil.rmtree(tmp) if tmp.is_dir() else os.unlink(tmp)
            n += 1
        except OSError:
            pass
        finally:
            os.close(fd)
    return n


def replace_dir(tmp: Path, path: Path, overwrite: bool, flag: str = "--out") -> None:
    """Move the finished folder `tmp` to `path`. An empty `path` goes; a navcot one (see folder_problem)
    is moved aside first, and removed only once `tmp` is in its place."""
    why = folder_problem(path, overwrite, flag)  # again: it may have changed while `tmp` was built
    if why:
        raise NavcotError(why)
    if not path.exists():
        tmp.rename(path)
        return
    if is_empty_dir(path):
        try:
            os.unlink(path / MARKER)
        except FileNotFoundError:
            pass
        path.rmdir()
        tmp.rename(path)
        return
    aside = Path(tempfile.mkdtemp(prefix=f"{path.name}.", suffix=".navcot.old", dir=path.parent))
    os.rename(path, aside)  # onto the empty `aside`
    try:
        tmp.rename(path)
    except BaseException:
        os.rename(aside, path)
        raise
    shutil.rmtree(aside, ignore_errors=True)  # only navcot's files (checked above)


@contextmanager
def atomic_dir(path: str | os.PathLike, overwrite: bool | None = None, flag: str = "--out"):
    """Build a folder as `<name>.<random>.navcot.tmp` beside `path` and swap it in only on success.

    An existing `path` is replaced only as `folder_problem` allows: empty, or navcot's and
    `overwrite` (None: what the command's `check_outputs` granted). The new folder gets MARKER.
    Locked through its `.lock` file while built, so a kill leaves it for the next
    `clean_stale_tmp` of the same path to remove."""
    path = Path(path)
    if overwrite is None:
        overwrite = may_replace(path)
    why = folder_problem(path, overwrite, flag)
    if why:  # before anything is built
        raise NavcotError(why)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_tmp(path)
    tmp = Path(tempfile.mkdtemp(prefix=f"{path.name}.", suffix=TMP_SUFFIX, dir=path.parent))
    fd = os.open(tmp / ".lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield tmp
        os.unlink(tmp / ".lock")
        write_marker(tmp)
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it 0700; a plain mkdir would not
        replace_dir(tmp, path, overwrite, flag)
    finally:
        os.close(fd)
        shutil.rmtree(tmp, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w"):
    """Write to a temp file beside `path` and rename it over `path` only on success.

    The temp file is `<name>.<random>.navcot.tmp`, locked while written; a kill leaves it
    behind, and the next atomic write of the same path removes it (`clean_stale_tmp`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_tmp(path)
    fd, tmp = tempfile.mkstemp(prefix=f"{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # marks it live for clean_stale_tmp of another process
        with os.fdopen(fd, mode, encoding=None if "b" in mode else "utf-8") as f:
            yield f
            f.flush()
            # mkstemp makes the file 0600; give it the permissions a plain open() would.
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)
            os.replace(tmp, path)  # still locked: the lock goes with the file
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = None) -> None:
    with atomic_open(path) as f:
        json.dump(obj, f, ensure_ascii=False, indent=indent)
        f.write("\n")
