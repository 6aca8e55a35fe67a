"""The records that pass between stages: one frozen dataclass per file format, and their I/O.

    from navcot_cli.records import Landmarks, read_records
    for line, rec in read_records("landmarks.jsonl", Landmarks):
        rec.landmarks            # a tuple of strings, checked

Formats by name (`navcot schema NAME`, `navcot data validate FILE --format NAME`): see `FORMATS`.
"""

from .base import Record, spec
from .formats import (
    FORMATS, JSON_LIST_FORMATS, JSON_OBJECT_FORMATS, Caption, ImaginationLabel, Landmarks, ParsedAnswer, Prediction,
    R2REntry, RolloutEpisode, RolloutStep, RunCard, RxREntry, ScoreRow, SFTSample, StepOption,
)
from .io import (
    RecordWriter, display, is_stdio, open_output, open_text, read_json_document, read_record, read_record_list,
    read_records, validate_file, write_record, write_record_list, write_records,
)

__all__ = [
    "Record", "spec", "FORMATS", "JSON_LIST_FORMATS", "JSON_OBJECT_FORMATS", "Caption", "ImaginationLabel",
    "Landmarks", "ParsedAnswer", "Prediction", "R2REntry", "RolloutEpisode", "RolloutStep", "RunCard", "RxREntry",
    "ScoreRow", "SFTSample", "StepOption", "RecordWriter", "display", "is_stdio", "open_output", "open_text",
    "read_json_document", "read_record", "read_record_list", "read_records", "validate_file", "write_record",
    "write_record_list", "write_records", "document_kind",
]


def document_kind(name: str) -> str:
    """How a format's file is laid out: "lines", "list" (JSON list or lines) or "object"."""
    if name in JSON_OBJECT_FORMATS:
        return "object"
    return "list" if name in JSON_LIST_FORMATS or name == "predictions" else "lines"
