"""What the running command holds on its outputs: a lock on each, the grants to replace its folders, and
its name (the stage that a folder's marker and a whole file's run card record as their writer).

Every output of a command (file, appended file, folder) is locked for the whole command, so a
second navcot process on the same output fails at once instead of replacing the first one's work.
The lock is an `fcntl.flock` (as ResumableWriter's) on a lock file named by the output's resolved
path in a per-user folder (nothing is created beside the output, which need not exist yet).
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..errors import NavcotError

# Folders the running command may replace: check_outputs grants it (the user said --overwrite,
# all checks passed); atomic_dir(path) without an explicit `overwrite` asks here.
_GRANTED: set[str] = set()


def grant_replace(path: str | os.PathLike) -> None:
    _GRANTED.add(os.path.realpath(path))


def may_replace(path: str | os.PathLike) -> bool:
    return os.path.realpath(path) in _GRANTED


_LOCKS: dict[str, tuple[Path, int]] = {}


def launched_rank() -> tuple[int, int]:
    """(rank, world) of a process started by `accelerate launch` / `torchrun` (their RANK and WORLD_SIZE),
    (0, 1) otherwise: rank 0 holds the locks and writes the folders."""
    try:
        world = int(os.environ.get("WORLD_SIZE") or 1)  # empty is unset
        return (int(os.environ.get("RANK") or 0) if world > 1 else 0), world
    except ValueError:
        raise NavcotError(
            f"RANK={os.environ.get('RANK')!r} / WORLD_SIZE={os.environ.get('WORLD_SIZE')!r}: not integers"
        ) from None


# How to find the running command's context (its name, a hook for when it ends) and the options it was given
# (what a run card's `options` hold): the command line registers both (`set_context_lookup`); navcot called
# from Python has neither.
_context_lookup: Callable[[], object] | None = None
_config_lookup: Callable[[], dict | None] | None = None


def set_context_lookup(context: Callable[[], object], config: Callable[[], dict | None]) -> None:
    global _context_lookup, _config_lookup
    _context_lookup, _config_lookup = context, config


def command_context():
    """The running CLI command's click context (None outside a command: navcot called from Python)."""
    return _context_lookup() if _context_lookup is not None else None


def command_config() -> dict | None:
    """The options the running command was given, as `--config` reads them back (None outside a command)."""
    return _config_lookup() if _config_lookup is not None else None


def current_stage() -> str | None:
    """The running command as the user types it after `navcot` ("build-sft", "data oracle"), None outside
    one. It names the writer in folder markers and run cards, so --overwrite replaces only its own stage's."""
    ctx = command_context()
    if ctx is None:
        return None
    return " ".join(ctx.command_path.split()[1:]) or None


def lock_dir() -> Path:
    d = Path(os.environ.get("NAVCOT_LOCK_DIR") or Path(tempfile.gettempdir()) / f"navcot-locks-{os.getuid()}")
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    return d


def lock_output(path: str | os.PathLike, flag: str = "--out") -> None:
    """Hold the lock of output `path` until `release_outputs` (or the process ends); NavcotError at once
    when another process holds it."""
    import hashlib

    key = os.path.realpath(path)
    if key in _LOCKS:
        return
    lp = lock_dir() / (hashlib.sha256(key.encode()).hexdigest()[:32] + ".lock")
    while True:
        fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise NavcotError(
                f"{flag} {path}: another navcot process is writing it (it is locked); wait for it to "
                f"finish or choose another {flag}"
            ) from None
        try:  # the file locked must still be the one named (a releasing process may have unlinked it)
            same = os.stat(lp).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()} {key}\n".encode())
    _LOCKS[key] = (lp, fd)


def release_outputs() -> None:
    """Give back every output lock and replace grant this process holds."""
    for lp, fd in _LOCKS.values():
        try:
            os.unlink(lp)  # while still locked: a waiter then sees another file and retries
        except OSError:
            pass
        os.close(fd)
    _LOCKS.clear()
    _GRANTED.clear()
