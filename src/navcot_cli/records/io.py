"""Reading and writing records: JSON lines through `jsonlines`, our records and error messages on top.

`-` is standard input for every reader and standard output for every writer. Writes to a file
are atomic (a temp file renamed into place); `RecordWriter` appends one record at a time and
resumes (`files.resumable.ResumableWriter`), except on standard output, where there is nothing to resume.
"""

from __future__ import annotations

import io
import json
import sys
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Generic, TypeVar

from ..errors import NavcotError, where
from ..files.reads import TOO_DEEP, not_utf8, open_text_file, parse_json, path_problem
from .base import Record
from .values import Bad

R = TypeVar("R", bound=Record)
STDIO = "-"


def is_stdio(path) -> bool:
    return path is not None and str(path) == STDIO


def display(path) -> str:
    return "<stdin>" if is_stdio(path) else str(path)


@contextmanager
def open_text(path) -> Iterator[io.TextIOBase]:
    """A text stream to read: standard input for '-', gzip for '.gz', else the file."""
    if is_stdio(path):
        yield sys.stdin
        return
    path = Path(path)
    if (problem := path_problem(path)) is not None:
        raise NavcotError(problem)
    with open_text_file(path) as f:
        try:
            yield f
        except UnicodeDecodeError as e:  # raised while the caller reads: name the file
            raise not_utf8(path, e) from None


class _CountedLines:
    """The lines of a text stream, counting them (jsonlines does not say which line it read)."""

    def __init__(self, f, name: str):
        self.f, self.n, self.name = f, 0, name

    def __iter__(self):
        it = iter(self.f)
        while True:
            try:
                line = next(it)
            except StopIteration:
                return
            except UnicodeDecodeError as e:  # e.g. a gzip file without .gz
                raise not_utf8(self.name, e, self.n + 1) from None
            self.n += 1
            yield line


def _read_all(f, name: str) -> str:
    try:
        return f.read()
    except UnicodeDecodeError as e:
        raise not_utf8(name, e) from None


def _json_lines(f, name: str, on_error: Callable[[str], None] | None = None) -> Iterator[tuple[int, object]]:
    """(line number, decoded value) of each non-empty line; an undecodable line raises, or goes to
    `on_error` and reading goes on."""
    import jsonlines  # here, not at import: the rollout path runs where only torch/transformers are installed

    lines = _CountedLines(f, name)
    reader = jsonlines.Reader(lines)
    while True:
        try:
            value = reader.read(skip_empty=True, allow_none=True)
        except EOFError:
            return
        except (jsonlines.InvalidLineError, RecursionError) as e:
            if isinstance(e, RecursionError):
                msg = f"{where(name, lines.n)}: not valid JSON ({TOO_DEEP})"
            else:
                why = getattr(e.__cause__, "msg", None) or str(e)
                msg = f"{where(name, e.lineno)}: not valid JSON ({why})"
            if on_error is None:
                raise NavcotError(msg) from None
            on_error(msg)
            continue
        yield lines.n, value


def read_records(path, cls: type[R]) -> Iterator[tuple[int, R]]:
    """(line number, record) for each line of a JSONL file (or '-'); the first bad line raises, and so does
    a line repeating an earlier one's UNIQUE fields."""
    name = display(path)
    with open_text(path) as f:
        yield from unique_records(
            ((line, cls.from_json(value, name, line)) for line, value in _json_lines(f, name)), name
        )


def unique_records(records: Iterable[tuple[int, R]], name: str) -> Iterator[tuple[int, R]]:
    """The (line, record) pairs as they come; the first whose UNIQUE fields an earlier one had raises."""
    first: dict = {}  # unique key -> its first line
    for line, rec in records:
        key = rec.unique_key()
        if key:
            if key in first:
                raise NavcotError(rec.duplicate_message(name, line, first[key]))
            first[key] = line
        yield line, rec


def read_json_document(path):
    """One JSON document (a list or an object) from a file or '-'."""
    name = display(path)
    with open_text(path) as f:
        text = _read_all(f, name)
    return parse_json(text, name)


def read_record_list(path, cls: type[R]) -> list[tuple[int, R]]:
    """Records of a JSON list (line = item number) or of JSON lines, whichever the file holds."""
    name = display(path)
    with open_text(path) as f:
        text = _read_all(f, name)
    if text.lstrip().startswith("["):
        items = parse_json(text, name)
        return [(k, cls.from_json(v, name, k)) for k, v in enumerate(items, 1)]
    values = list(_json_lines(io.StringIO(text), name))  # a line that is not JSON first, as for a JSON list
    return [(line, cls.from_json(v, name, line)) for line, v in values]


def read_record(path, cls: type[R]) -> R:
    """The one record a JSON file holds (a run card)."""
    return cls.from_json(read_json_document(path), display(path))


# --------------------------------------------------------------------------- writing


@contextmanager
def open_output(path):
    """A text stream to write: standard output for '-' (flushed, not closed), else an atomic file."""
    if is_stdio(path):
        yield sys.stdout
        sys.stdout.flush()
        return
    from ..files.atomic import atomic_open

    with atomic_open(path) as f:
        yield f


def write_records(path, records: Iterable[Record]) -> int:
    """Write records as JSON lines, all or nothing (to '-': as they come); return how many."""
    import jsonlines

    n = 0
    with open_output(path) as f, jsonlines.Writer(f) as w:
        for rec in records:
            w.write(rec.to_json())
            n += 1
    return n


def write_record_list(path, records: Iterable[Record], indent: int | None = None) -> int:
    """Write records as one JSON list (the R2R submission format); return how many."""
    items = [r.to_json() for r in records]
    with open_output(path) as f:
        json.dump(items, f, ensure_ascii=False, indent=indent)
        f.write("\n")
    return len(items)


def write_record(path, record: Record, indent: int | None = 1) -> None:
    with open_output(path) as f:
        json.dump(record.to_json(), f, ensure_ascii=False, indent=indent)
        f.write("\n")


class RecordWriter(Generic[R]):
    """Append records one at a time and resume after a kill: the typed layer over
    `files.resumable.ResumableWriter` (which owns locking, torn lines, settings cards and --overwrite;
    `settings` and `overwrite` go to it). `done` holds `key(record)` of every record already in
    the file; a line there that is not a `cls` record is an error naming file:line.
    On standard output ('-') nothing is resumed: `done` starts empty."""

    def __init__(
        self, path, cls: type[R], key: Callable[[R], object], settings: dict | None = None, overwrite: bool = False
    ):
        self.path, self.cls, self.key = path, cls, key
        if is_stdio(path):
            import jsonlines

            self._w, self._raw, self.done = jsonlines.Writer(sys.stdout, flush=True), None, set()
            return
        from ..files.resumable import ResumableWriter

        bad: list[Bad] = []

        def key_of(obj: dict):
            try:
                return key(cls._parse(obj))
            except Bad as e:  # reported below, once the writer has checked the settings card
                bad.append(e)
                return (Bad, len(bad))

        self._raw = ResumableWriter(path, key_fn=key_of, settings=settings, overwrite=overwrite)
        self.done = self._raw.done
        if bad:  # same settings, but a line that is not a `cls` record: name it, touch nothing
            self._raw.close()
            raise NavcotError(
                f"{_first_bad_record(path, cls)}; the file is left as it is: fix or delete that line, "
                "or rerun with --overwrite"
            )

    @property
    def resumed(self) -> int:
        return self._raw.resumed if self._raw is not None else 0

    def write(self, rec: R) -> None:
        if self._raw is None:
            self._w.write(rec.to_json())
            self.done.add(self.key(rec))
        else:
            self._raw.write(rec.to_json())

    def close(self) -> None:
        if self._raw is not None:
            self._raw.close()
        else:
            sys.stdout.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._raw is not None:
            return self._raw.__exit__(*exc)
        self.close()


def _first_bad_record(path, cls: type[Record]) -> str:
    """The error of the first line of `path` that is not a `cls` record."""
    _, errors = validate_file(path, cls)
    return errors[0] if errors else f"{path}: a line is not a {cls.FORMAT or cls.__name__} record"


# --------------------------------------------------------------------------- checking a whole file


def validate_file(path, cls: type[Record], document: str = "lines") -> tuple[int, list[str]]:
    """(records read, one message per bad line) for a whole file; nothing raises for a bad record.

    `document`: "lines" (JSON lines), "list" (a JSON list, or JSON lines), or "object" (one record).
    """
    name = display(path)
    errors: list[str] = []
    n = 0
    with open_text(path) as f:
        text = _read_all(f, name)
    if document == "object" or (
        document == "list" and text.lstrip().startswith(("[", "{")) and not _looks_like_lines(text)
    ):
        try:
            doc = parse_json(text, name)
        except NavcotError as e:
            return 0, [str(e)]
        if cls.FORMAT == "run-card" and isinstance(doc, dict) and "settings" in doc and "command" not in doc:
            return 0, [  # OUT.run.json beside a stage's output: what its resume compares, not a finetune run
                f"{name}: a stage's settings card (OUT.run.json: 'settings', what a rerun compares), not a "
                "finetune run card (run_card.json, which --format run-card checks)"
            ]
        items = [(None, doc)] if document == "object" else (list(enumerate(doc, 1)) if isinstance(doc, list) else None)
        if items is None:
            return 0, [f"{name}: expected a JSON list, got {type(doc).__name__}"]
    else:
        items = _json_lines(io.StringIO(text), name, on_error=errors.append)
    first: dict = {}  # UNIQUE value -> its first line
    for line, value in items:
        n += 1
        try:
            rec = cls.from_json(value, name, line)
        except NavcotError as e:
            errors.append(str(e))
            continue
        key = rec.unique_key()
        if key:
            if key in first:
                errors.append(rec.duplicate_message(name, line, first[key]))
            else:
                first[key] = line
    errors.sort(key=lambda m: _line_of(m, name))
    return n, errors


def _looks_like_lines(text: str) -> bool:
    first = text.lstrip().split("\n", 1)[0]
    try:
        return isinstance(json.loads(first), dict)
    except (json.JSONDecodeError, RecursionError):
        return False


def _line_of(msg: str, name: str) -> int:
    rest = msg[len(name) + 1 :] if msg.startswith(name + ":") else ""
    digits = rest.split(":", 1)[0]
    return int(digits) if digits.isdigit() else 0
