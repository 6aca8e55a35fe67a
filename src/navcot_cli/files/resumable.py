"""The appending writer of long stages: one JSONL record at a time, resumed after a kill, other settings refused."""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import NavcotError, where
from .atomic import clean_stale_tmp, write_json


class ResumableWriter:
    """Append records to a JSONL file one at a time; resume after a kill; refuse other settings.

        with ResumableWriter(out, key_fn=lambda r: r["instr_id"], settings=fp, overwrite=False) as w:
            todo = [e for e in episodes if e.instr_id not in w.done]
            for e in todo:
                w.write(make_record(e))

    On open:
    * an exclusive `fcntl` lock is taken on the file: a second process on the same file fails
      at once (NavcotError), so two runs never interleave or duplicate records;
    * every line already there is read and its key (`key_fn(record)`) collected in `done`.
      A torn LAST line (no newline after it and not JSON: a kill in the middle of a write) is
      cut off and redone; a complete line (its newline written) is never torn. Any other bad
      line (not JSON, not an object, no key) is an error naming file:line, and the file is left
      exactly as it was: no good record is ever deleted;
    * with `settings` (see `navcot_cli.files.fingerprint`), the run card `<path>.run.json` says what
      made the records. A file that holds records made with other settings (or without a
      card) is refused, naming the first setting that differs; `overwrite=True` starts the
      file again. A new or empty file gets the card written before the first record.

    Each `write` appends one line and flushes, so a kill loses at most the record in flight and
    never duplicates one. If the writer created the file and a stage fails before writing a
    record (a `with` block left by an exception), the file and its card are removed again.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        key_fn: Callable[[dict], Any],
        settings: dict | None = None,
        overwrite: bool = False,
    ):
        from . import fingerprint

        self.path = Path(path)
        self.key_fn = key_fn
        self.done: set = set()
        self.resumed = 0  # records kept from an earlier run
        self.dropped_torn = False  # a torn last line was cut off
        self.written = 0
        self.card = fingerprint.card_path(self.path) if settings is not None else None
        if self.path.is_dir():
            raise NavcotError(f"{self.path}: is a folder, expected a JSONL file to write")
        self.created = not self.path.exists()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o666)
        except OSError as e:
            raise NavcotError(f"{self.path}: cannot write here ({e.strerror or e})") from None
        try:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise NavcotError(
                    f"{self.path}: another navcot process is writing this file (it is locked); "
                    "wait for it to finish or choose another --out"
                ) from None
            keep = self._scan(overwrite)
            if settings is not None:
                old = _read_card(self.card)
                if self.resumed and not overwrite:
                    why = fingerprint.refusal(self.path, old, settings)
                    if why:
                        raise NavcotError(why)
                if overwrite or not self.resumed:
                    write_json(self.card, fingerprint.make_card(settings), indent=1)
            # from here on the file may change: cut a torn tail (or everything, for --overwrite)
            if keep != os.fstat(self._fd).st_size:
                os.ftruncate(self._fd, keep)
        except BaseException:
            self._abandon()
            raise
        clean_stale_tmp(self.path)
        self._f = os.fdopen(self._fd, "a", encoding="utf-8")

    def _scan(self, overwrite: bool) -> int:
        """Read the existing lines into `done`; return how many bytes to keep."""
        if overwrite:
            return 0
        with open(self.path, "rb") as f:
            lines = f.read().split(b"\n")
        # split() leaves b"" after a final newline; a non-empty last piece has no newline: torn
        tail_torn = lines[-1] != b""
        lines = lines[:-1] if not tail_torn else lines
        good = 0
        for lineno, raw in enumerate(lines, 1):
            last = lineno == len(lines)
            if not raw.strip():
                if last and tail_torn:
                    return good  # blanks a kill left: nothing to keep
                good += len(raw) + 1
                continue
            try:
                rec = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
                if last and tail_torn:  # torn by a kill (no newline after it): dropped, redone
                    self.dropped_torn = True
                    return good
                raise NavcotError(
                    f"{where(self.path, lineno)}: not valid JSON ({getattr(e, 'msg', e)}); the file "
                    "is left as it is: fix or delete that line, or rerun with --overwrite"
                ) from None
            if last and tail_torn and not isinstance(rec, dict):
                self.dropped_torn = True
                return good
            if not isinstance(rec, dict):
                raise NavcotError(
                    f"{where(self.path, lineno)}: expected a JSON object, got {type(rec).__name__}; "
                    "the file is left as it is"
                )
            try:
                key = self.key_fn(rec)
            except (KeyError, TypeError, ValueError) as e:
                raise NavcotError(
                    f"{where(self.path, lineno)}: not a record of this stage (no key: {e}); the file is "
                    "left as it is: choose another --out, or rerun with --overwrite"
                ) from None
            self.done.add(key)
            self.resumed += 1
            good += len(raw) + (0 if last and tail_torn else 1)
        if tail_torn and lines and lines[-1].strip():
            # a complete object whose newline the kill cut off: keep it, end the line first
            self._needs_newline = True
        return good

    _needs_newline = False

    def _remove_if_new_and_empty(self) -> None:
        """A file this writer created and wrote nothing to goes again (with its card); the lock is still held."""
        if self.created and self.written == 0:
            for p in (self.path, self.card):
                if p is not None:
                    try:
                        os.unlink(p)
                    except FileNotFoundError:
                        pass

    def _abandon(self) -> None:
        try:
            self._remove_if_new_and_empty()
        finally:
            os.close(self._fd)

    def write(self, rec: dict) -> None:
        line = json.dumps(rec, ensure_ascii=False) + "\n"
        if self._needs_newline:
            line, self._needs_newline = "\n" + line, False
        self._f.write(line)
        self._f.flush()
        self.done.add(self.key_fn(rec))
        self.written += 1

    def close(self, drop_if_new_and_empty: bool = False) -> None:
        if not self._f.closed:
            if drop_if_new_and_empty:
                self._remove_if_new_and_empty()  # (with its card) while the lock is still held
            self._f.close()  # closes the descriptor: the lock goes with it

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is not None and not self._f.closed:
            self._remove_if_new_and_empty()  # a stage that failed before its first record leaves nothing
        self.close()


def _read_card(path: Path) -> dict | None:
    if not path.exists():
        return None
    try:
        with open(path, encoding="utf-8") as f:
            card = json.load(f)
    except (OSError, ValueError, RecursionError):
        return {}
    return card if isinstance(card, dict) else {}
