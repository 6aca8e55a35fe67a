"""`Record`: a frozen dataclass that reads itself from JSON, writes itself back, and states its schema.

One declaration per file format: the dataclass's type hints (str, int, float, bool, None, unions,
`Literal[...]` choices, `tuple[T, ...]`, fixed `tuple[A, B]`, `dict[str, T]`, `Any`, nested records)
and a few per-field constraints (`spec(...)`) are compiled once into a checker (`hints.compile_hint`),
which `from_json` runs and `json_schema` turns into JSON Schema. Nothing is written twice.

    @dataclass(frozen=True)
    class Landmarks(Record):
        FORMAT = "landmarks"
        instr_id: str
        landmarks: tuple[str, ...]

    Landmarks.from_json({"instr_id": "1_0", "landmarks": ["door"]}, "lm.jsonl", 3)
    # bad input -> NavcotError("lm.jsonl:3: field 'landmarks' must be a list of strings, got str")

Reading turns JSON arrays into tuples (records are frozen all the way down); `to_json` gives the
JSON value back with the fields in declaration order, so a record written after reading is the
same line. Keys a record does not declare are ignored on read (other tools may add their own),
unless the record has an `extras: dict` field, which then keeps them.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import ClassVar

from ..errors import NavcotError, where
from .hints import compile_hint
from .values import Bad, json_type

MISSING = dataclasses.MISSING


def spec(
    doc: str = "",
    *,
    default=MISSING,
    default_factory=MISSING,
    min: float | None = None,
    max: float | None = None,
    nonempty: bool = False,
    omit_none: bool = False,
    empty_msg: str | None = None,
    kw_only: bool = False,
):
    """A dataclass field with its constraints: bounds of a number, a non-empty string or array,
    `omit_none` (left out of `to_json` when None), and a description for the schema."""
    meta = {"doc": doc, "min": min, "max": max, "nonempty": nonempty, "omit_none": omit_none, "empty_msg": empty_msg}
    kw: dict = {"metadata": meta}
    if kw_only:  # an optional field before required ones: keyword-only, still in declaration order in the file
        kw["kw_only"] = True
    if default is not MISSING:
        kw["default"] = default
    if default_factory is not MISSING:
        kw["default_factory"] = default_factory
    return dataclasses.field(**kw)


def _to_json(v):
    if isinstance(v, Record):
        return v.to_json()
    if isinstance(v, (tuple, list)):
        return [_to_json(x) for x in v]
    if isinstance(v, dict):
        return {k: _to_json(x) for k, x in v.items()}
    return v


# --------------------------------------------------------------------------- the base class


class Record:
    """Base of every file format's frozen dataclass (see the module docstring)."""

    FORMAT: ClassVar[str] = ""  # the name `navcot schema` and `navcot data validate --format` know it by
    # fields whose values no two records of one file may share (its readers refuse that): one name or a tuple
    UNIQUE: ClassVar[str | tuple[str, ...] | None] = None
    _fields: ClassVar[list]  # (name, check, required, default factory, omit_none), compiled lazily
    _keep_extras: ClassVar[bool]

    @classmethod
    def _compiled(cls) -> list:
        got = cls.__dict__.get("_fields_cache")
        if got is None:
            hints = typing.get_type_hints(cls)
            got = []
            for f in dataclasses.fields(cls):
                if f.name == "extras":
                    continue
                required = f.default is MISSING and f.default_factory is MISSING
                if f.default is not MISSING:

                    def make(d=f.default):
                        return d
                elif f.default_factory is not MISSING:
                    make = f.default_factory
                else:
                    make = None
                check = compile_hint(hints[f.name], dict(f.metadata))[0]
                got.append((f.name, check, required, make, bool(f.metadata.get("omit_none"))))
            cls._fields_cache = got
            cls._keep_extras = any(f.name == "extras" for f in dataclasses.fields(cls))
        return got

    @classmethod
    def _parse(cls, obj):
        fields = cls._compiled()
        if type(obj) is not dict:
            raise Bad(f"must be an object, got {json_type(obj)}")
        kw = {}
        for name, check, required, make, _ in fields:
            if name in obj:
                try:
                    kw[name] = check(obj[name])
                except Bad as e:
                    raise e.under(name) from None
            elif required:
                raise Bad("is missing", name)
            else:
                kw[name] = make()
        if cls._keep_extras:
            known = {f[0] for f in fields}
            kw["extras"] = {k: v for k, v in obj.items() if k not in known}
        rec = cls(**kw)
        rec.check()
        return rec

    def check(self) -> None:
        """Rules across fields; raise `Bad(msg, field)`. Subclasses override."""

    def unique_key(self) -> tuple:
        """The values of the UNIQUE fields (() when the format has none)."""
        fields = (self.UNIQUE,) if isinstance(self.UNIQUE, str) else self.UNIQUE or ()
        return tuple(getattr(self, f) for f in fields)

    def duplicate_message(self, path, line, first_line) -> str:
        """The one message for a record whose UNIQUE fields an earlier line of the file already had."""
        if isinstance(self.UNIQUE, str):
            f = self.UNIQUE
            return f"{where(path, line, f)}: duplicate {f} {getattr(self, f)!r} (first at line {first_line})"
        named = " ".join(f"{f} {getattr(self, f)!r}" for f in self.UNIQUE)
        return f"{where(path, line)}: duplicate {named} (first at line {first_line})"

    @classmethod
    def from_json(cls, obj, path="<input>", line: int | None = None):
        """The record in `obj` (a decoded JSON value), or a `NavcotError` naming path, line and field."""
        try:
            return cls._parse(obj)
        except Bad as e:
            if not e.field:
                raise NavcotError(f"{where(path, line)}: expected a JSON object, got {json_type(obj)}") from None
            raise NavcotError(f"{where(path, line, e.field)} {e.msg}") from None

    def to_json(self) -> dict:
        out = {}
        for name, _, _, _, omit_none in self._compiled():
            v = getattr(self, name)
            if omit_none and v is None:
                continue
            out[name] = _to_json(v)
        if self._keep_extras:
            out.update(self.extras)  # type: ignore[attr-defined]
        return out

    @classmethod
    def json_schema(cls) -> dict:
        """JSON Schema (draft 2020-12) of one record, nested records under $defs."""
        defs: dict[str, dict] = {}
        body = cls._object_schema(defs)
        schema = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": cls.FORMAT or cls.__name__,
            **body,
        }
        if defs:
            schema["$defs"] = defs
        return schema

    @classmethod
    def _object_schema(cls, defs: dict) -> dict:
        hints = typing.get_type_hints(cls)
        props, required = {}, []
        for f in dataclasses.fields(cls):
            if f.name == "extras":
                continue
            hint = hints[f.name]
            for sub in _records_in(hint):
                if sub.__name__ not in defs:
                    defs[sub.__name__] = {}  # placeholder against cycles
                    defs[sub.__name__] = sub._object_schema(defs)
            prop = dict(compile_hint(hint, dict(f.metadata))[1])
            if f.metadata.get("doc"):
                prop["description"] = f.metadata["doc"]
            if f.default is not MISSING and f.default is not None:
                prop["default"] = _to_json(f.default)
            props[f.name] = prop
            if f.default is MISSING and f.default_factory is MISSING:
                required.append(f.name)
        doc = (cls.__doc__ or "").strip().split("\n\n")[0]
        out = {"description": " ".join(doc.split()), "type": "object", "properties": props, "required": required}
        if not any(f.name == "extras" for f in dataclasses.fields(cls)):
            out["additionalProperties"] = True  # other tools may add keys; navcot ignores them
        return out


def _records_in(hint) -> list[type]:
    if isinstance(hint, type) and issubclass(hint, Record):
        return [hint]
    return [r for a in typing.get_args(hint) if a is not Ellipsis for r in _records_in(a)]
