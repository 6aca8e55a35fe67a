"""The records that pass between stages: one frozen dataclass per file format, and their I/O.

    from navcot_cli.records import Landmarks, read_records
    for line, rec in read_records("landmarks.jsonl", Landmarks):
        rec.landmarks            # a tuple of strings, checked

Formats by name (`navcot schema NAME`, `navcot data validate FILE --format NAME`): see `FORMATS`.
"""

from .base import Record, spec
from .formats import (
    FORMATS,
    JSON_LIST_FORMATS,
    JSON_OBJECT_FORMATS,
    SFT_TASKS,
    Caption,
    ImaginationLabel,
    Landmarks,
    ParsedAnswer,
    Prediction,
    R2REntry,
    REVERIEEntry,
    RolloutEpisode,
    RolloutStep,
    RunCard,
    RxREntry,
    SampledChain,
    ScoreRow,
    Selection,
    SFTSample,
    StepOption,
    VerifierCheck,
    ViewRef,
)
from .io import (
    RecordWriter,
    display,
    is_stdio,
    open_output,
    open_text,
    read_json_document,
    read_record,
    read_record_list,
    read_records,
    unique_records,
    validate_file,
    write_record,
    write_record_list,
    write_records,
)

__all__ = [
    "Record",
    "spec",
    "FORMATS",
    "JSON_LIST_FORMATS",
    "JSON_OBJECT_FORMATS",
    "SFT_TASKS",
    "Caption",
    "ImaginationLabel",
    "Landmarks",
    "ParsedAnswer",
    "Prediction",
    "R2REntry",
    "REVERIEEntry",
    "RolloutEpisode",
    "RolloutStep",
    "RunCard",
    "RxREntry",
    "SampledChain",
    "ScoreRow",
    "Selection",
    "VerifierCheck",
    "SFTSample",
    "StepOption",
    "ViewRef",
    "RecordWriter",
    "display",
    "is_stdio",
    "open_output",
    "open_text",
    "read_json_document",
    "read_record",
    "read_record_list",
    "read_records",
    "unique_records",
    "validate_file",
    "write_record",
    "write_record_list",
    "write_records",
    "document_kind",
    "schema_of",
    "validate",
]


def document_kind(name: str) -> str:
    """How a format's file is laid out: "lines", "list" (JSON list or lines) or "object"."""
    if name in JSON_OBJECT_FORMATS:
        return "object"
    return "list" if name in JSON_LIST_FORMATS or name == "predictions" else "lines"


def schema_of(name: str | None = None) -> dict:
    """The JSON Schema of format `name`, or {name: schema} of every format."""
    from ..errors import NavcotError

    if name is None:
        return {n: c.json_schema() for n, c in FORMATS.items()}
    if name not in FORMATS:
        raise NavcotError(f"unknown record format {name!r} (choose from {', '.join(FORMATS)})")
    return FORMATS[name].json_schema()


def validate(path, name: str) -> tuple[int, list[str]]:
    """(records read, one message per bad line) of a file in format `name` ('-': standard input)."""
    from ..errors import NavcotError

    if name not in FORMATS:
        raise NavcotError(f"unknown record format {name!r} (choose from {', '.join(FORMATS)})")
    return validate_file(path, FORMATS[name], document_kind(name))
