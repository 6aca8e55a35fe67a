"""JSON-lines I/O: checked reads, atomic writes, and append-and-resume writers.

Every stage passes JSONL between steps. Reads name the file, line and field of
a bad record; whole-file writes go to a temp file and are renamed into place;
long stages append one record at a time and, on a rerun, skip the keys that
are already there (a torn last line from a kill is dropped and redone).
"""

from __future__ import annotations

import gzip
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from .errors import NavcotError, where


def _open_text(path: Path, mode: str = "rt"):
    if str(path).endswith(".gz"):
        return gzip.open(path, mode, encoding="utf-8")
    return open(path, mode, encoding="utf-8")


def read_jsonl(path: str | os.PathLike, required: Iterable[str] = ()) -> Iterator[tuple[int, dict]]:
    """Yield (line number, record) for each non-empty line; check `required` fields exist."""
    path = Path(path)
    if not path.exists():
        raise NavcotError(f"{path}: file not found")
    required = tuple(required)
    with _open_text(path) as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as e:
                raise NavcotError(f"{where(path, lineno)}: not valid JSON ({e.msg})") from None
            if not isinstance(rec, dict):
                raise NavcotError(f"{where(path, lineno)}: expected a JSON object, got {type(rec).__name__}")
            for field in required:
                if field not in rec:
                    raise NavcotError(f"{where(path, lineno, field)} is missing")
            yield lineno, rec


def read_json_or_jsonl(path: str | os.PathLike) -> list[tuple[int, Any]]:
    """A JSON list (line numbers are item indices + 1) or JSON lines."""
    path = Path(path)
    if not path.exists():
        raise NavcotError(f"{path}: file not found")
    with _open_text(path) as f:
        text = f.read()
    stripped = text.lstrip()
    if stripped.startswith("["):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise NavcotError(f"{where(path, e.lineno)}: not valid JSON ({e.msg})") from None
        return list(enumerate(data, 1))
    out = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append((lineno, json.loads(line)))
        except json.JSONDecodeError as e:
            raise NavcotError(f"{where(path, lineno)}: not valid JSON ({e.msg})") from None
    return out


def load_json(path: str | os.PathLike) -> Any:
    path = Path(path)
    if not path.exists():
        raise NavcotError(f"{path}: file not found")
    try:
        with _open_text(path) as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise NavcotError(f"{where(path, e.lineno)}: not valid JSON ({e.msg})") from None


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w"):
    """Write to a temp file beside `path` and rename it over `path` only on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, encoding=None if "b" in mode else "utf-8") as f:
            yield f
        # mkstemp makes the file 0600; give it the permissions a plain open() would.
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_jsonl(path: str | os.PathLike, records: Iterable[dict]) -> int:
    """Atomically write all records; return how many."""
    n = 0
    with atomic_open(path) as f:
        for rec in records:
            f.write(json.dumps(rec, ensure_ascii=False) + "\n")
            n += 1
    return n


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = None) -> None:
    with atomic_open(path) as f:
        json.dump(obj, f, ensure_ascii=False, indent=indent)
        f.write("\n")


class ResumableWriter:
    """Append records to a JSONL file one at a time, resuming after a kill.

    On open, complete lines already in the file are read and their keys
    (`key_fn(record)`) collected in `done`; a torn last line is cut off. Each
    `write` appends one line and flushes, so a kill loses at most the record in
    flight and never duplicates one.
    """

    def __init__(self, path: str | os.PathLike, key_fn: Callable[[dict], Any]):
        self.path = Path(path)
        self.key_fn = key_fn
        self.done: set = set()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        good_bytes = 0
        if self.path.exists():
            with open(self.path, "rb") as f:
                for raw in f:
                    if not raw.endswith(b"\n"):
                        break  # torn last line from a kill: drop it
                    try:
                        rec = json.loads(raw)
                    except json.JSONDecodeError:
                        break
                    self.done.add(key_fn(rec))
                    good_bytes += len(raw)
            with open(self.path, "r+b") as f:
                f.truncate(good_bytes)
        self._f = open(self.path, "a", encoding="utf-8")

    def write(self, rec: dict) -> None:
        self._f.write(json.dumps(rec, ensure_ascii=False) + "\n")
        self._f.flush()
        self.done.add(self.key_fn(rec))

    def close(self) -> None:
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
