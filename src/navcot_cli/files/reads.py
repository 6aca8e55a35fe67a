"""Checked reads: a path that is no file named as such, UTF-8 text through gzip or a pipe, and JSON and JSONL
records whose errors name the file, line and field."""

from __future__ import annotations

import gzip
import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from ..errors import NavcotError, where

_PIPES: dict[str, bytes] = {}  # a pipe path's bytes, read once: a second reader gets the same bytes


def is_pipe(path) -> bool:
    """A named pipe or `<(cat file)` (/dev/fd/N): a stream that can be read only once."""
    import stat

    try:
        return stat.S_ISFIFO(os.stat(path).st_mode)
    except (OSError, ValueError):
        return False


def pipe_bytes(path) -> bytes:
    key = str(path)
    if key not in _PIPES:
        with open(path, "rb") as f:
            _PIPES[key] = f.read()
    return _PIPES[key]


def path_problem(path) -> str | None:
    """Why `path` cannot be read as a file (`path: ...`), or None: a file or a pipe. A symbolic link loop or
    a link to nothing is called that, not "file not found"."""
    path = Path(path)
    if path.is_file() or is_pipe(path):
        return None
    if path.is_symlink():
        return link_problem(path) or f"{path}: not a file"
    if path.is_dir():
        return f"{path}: is a directory, expected a file"
    if not path.exists():
        return f"{path}: file not found"
    return f"{path}: not a file"


def link_problem(path: Path) -> str | None:
    """Why a symbolic link leads nowhere (a loop, or a link to nothing), or None when it leads somewhere."""
    try:
        path.resolve(strict=True)
    except RuntimeError:  # (Python < 3.13 raises RuntimeError for a loop)
        return f"{path}: a symbolic link loop (it leads back to itself)"
    except OSError as e:
        import errno

        if e.errno == errno.ELOOP:
            return f"{path}: a symbolic link loop (it leads back to itself)"
        return f"{path}: a symbolic link to {os.readlink(path)}, which does not exist"
    return None


def open_text_file(path: Path, mode: str = "rt"):
    """Open a file as UTF-8 text (a leading byte-order mark dropped on reading), through gzip when its name
    ends in .gz; gzip bytes under a plain name are one error naming the file (not a decode error later).
    A pipe (`<(cat file)`) is read once into memory."""
    # reading, a byte-order mark some editors put first is no part of the JSON ("utf-8-sig" drops it)
    encoding = "utf-8-sig" if "r" in mode else "utf-8"
    if "r" in mode and is_pipe(path):
        import io

        data = pipe_bytes(path)
        if data[:2] == b"\x1f\x8b":
            data = gzip.decompress(data)
        return io.TextIOWrapper(io.BytesIO(data), encoding=encoding)
    if str(path).endswith(".gz"):
        return gzip.open(path, mode, encoding=encoding)
    if "r" in mode and Path(path).is_file():
        with open(path, "rb") as f:
            magic = f.read(2)
        if magic == b"\x1f\x8b":  # a gzip file under a plain name: say so instead of a decode error
            raise NavcotError(f"{path}: holds gzip bytes but its name does not end in .gz (rename it or gunzip it)")
    return open(path, mode, encoding=encoding)


def _check_file(path: Path) -> None:
    if (problem := path_problem(path)) is not None:
        raise NavcotError(problem)


def not_utf8(path, e: UnicodeDecodeError, line: int | None = None) -> NavcotError:
    """The one error for bytes that do not decode: the file and the byte, or with `line` the file and line
    (a line reader's byte offset counts from its own buffer, not the file)."""
    if line is None:
        return NavcotError(f"{path}: not UTF-8 text (byte {e.start}: {e.reason})")
    return NavcotError(f"{where(path, line)}: not UTF-8 text ({e.reason})")


def read_jsonl(path: str | os.PathLike, required: Iterable[str] = ()) -> Iterator[tuple[int, dict]]:
    """Yield (line number, record) for each non-empty line; check `required` fields exist."""
    path = Path(path)
    _check_file(path)
    required = tuple(required)
    with open_text_file(path) as f:
        yield from _checked_lines(path, f, required)


def parse_json(text: str, name, line: int | None = None):
    """json.loads, where text that is not JSON is one NavcotError naming the file (and the line: `line`
    for a JSONL line, else the decoder's); so is a document nested deeper than Python's stack (`[` x
    100,000 was a RecursionError traceback)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise NavcotError(f"{where(name, line or e.lineno)}: not valid JSON ({e.msg})") from None
    except RecursionError:
        raise NavcotError(f"{where(name, line)}: not valid JSON ({TOO_DEEP})") from None


TOO_DEEP = "nested deeper than navcot reads"


def _checked_lines(path: Path, f, required: tuple) -> Iterator[tuple[int, dict]]:
    lineno = 0
    try:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            rec = parse_json(line, path, lineno)
            if not isinstance(rec, dict):
                raise NavcotError(f"{where(path, lineno)}: expected a JSON object, got {type(rec).__name__}")
            for field in required:
                if field not in rec:
                    raise NavcotError(f"{where(path, lineno, field)} is missing")
            yield lineno, rec
    except UnicodeDecodeError as e:
        raise not_utf8(path, e, lineno + 1) from None


def load_json(path: str | os.PathLike) -> Any:
    path = Path(path)
    _check_file(path)
    try:
        with open_text_file(path) as f:
            text = f.read()
    except UnicodeDecodeError as e:
        raise not_utf8(path, e) from None
    return parse_json(text, path)
