"""One type hint of a `Record` field -> (check(value) -> value, JSON Schema, words for messages).

`compile_hint` picks the compiler of the hint's kind: `Any`, a nested record, None, str, bool, int or
float (with `spec` bounds), `Literal[...]` choices, unions (and Optional), a fixed `tuple[A, B]`, a list
`tuple[T, ...]`, an object `dict[str, T]`. A check raises `values.Bad` naming what is wrong with the value.
"""

from __future__ import annotations

import math
import types
import typing
from collections.abc import Callable
from typing import Any, Literal, Union

from .values import Bad, json_type


def compile_hint(hint, meta: dict | None = None) -> tuple[Callable, dict, str]:
    """(check, schema, words) of one type hint: picks the compiler of its kind below."""
    meta = meta or {}
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is Any:
        return (lambda v: v), {}, "any JSON value"
    if isinstance(hint, type) and hasattr(hint, "_parse"):  # a nested `base.Record`
        return hint._parse, {"$ref": f"#/$defs/{hint.__name__}"}, "an object"
    if hint is type(None) or hint is None:
        return _compile_null()
    if hint is str:
        return _compile_string(meta)
    if hint is bool:
        return _compile_boolean()
    if hint in (int, float):
        return _compile_number(hint is int, meta)
    if origin is Literal:
        return _compile_choice(tuple(args))
    if origin in (Union, types.UnionType):
        return _compile_union(args, meta)
    if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):  # fixed tuple [A, B, C]
        return _compile_fixed_tuple(args)
    if origin in (tuple, list):
        return _compile_list(args, meta)
    if origin is dict or hint is dict:
        return _compile_object(args)
    raise TypeError(f"records: unsupported type hint {hint!r}")


def _compile_null():
    def check_none(v):
        if v is not None:
            raise Bad(f"must be null, got {json_type(v)}")
        return v

    return check_none, {"type": "null"}, "null"


def _compile_string(meta: dict):
    nonempty = meta.get("nonempty")

    def check_str(v):
        if type(v) is not str:
            raise Bad(f"must be {'a non-empty' if nonempty else 'a'} string, got {json_type(v)}")
        if nonempty and not v.strip():
            raise Bad("must be a non-empty string")
        return v

    return check_str, {"type": "string", **({"minLength": 1} if nonempty else {})}, "a string"


def _compile_boolean():
    def check_bool(v):
        if type(v) is not bool:
            raise Bad(f"must be true or false, got {json_type(v)}")
        return v

    return check_bool, {"type": "boolean"}, "a boolean"


def _compile_number(is_int: bool, meta: dict):
    lo, hi = meta.get("min"), meta.get("max")
    schema = {"type": "integer" if is_int else "number"}
    if lo is not None:
        schema["minimum"] = lo
    if hi is not None:
        schema["maximum"] = hi

    def check(v):
        if type(v) is bool or not isinstance(v, int if is_int else (int, float)):
            raise Bad(f"must be {'an integer' if is_int else 'a number'}{_bounds(lo, hi)}, got {json_type(v)}")
        if not is_int and not math.isfinite(v):  # json reads NaN and Infinity; no field means them
            got = "NaN" if math.isnan(v) else "Infinity" if v > 0 else "-Infinity"
            raise Bad(f"must be a finite number{_bounds(lo, hi)}, got {got}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise Bad(f"must be {'an integer' if is_int else 'a number'}{_bounds(lo, hi)}, got {v!r}")
        return v

    return check, schema, "an integer" if is_int else "a number"


def _bounds(lo, hi) -> str:
    if lo is not None and hi is not None:
        return f" {lo}..{hi}"
    if lo is not None:
        return " >= 0" if lo == 0 else f" >= {lo}"
    return f" <= {hi}" if hi is not None else ""


def _compile_choice(choices: tuple):
    def check_choice(v):
        if v not in choices or type(v) is bool:
            raise Bad(f"is {v!r}, expected one of {', '.join(map(str, choices))}")
        return v

    return check_choice, {"enum": list(choices)}, "one of " + ", ".join(map(str, choices))


def _compile_union(args: tuple, meta: dict):
    parts = [compile_hint(a, meta) for a in args]
    checks = [p[0] for p in parts]
    words = [p[2] for p in parts]
    if len(args) == 2 and type(None) in args:  # Optional[T]: report the T's problem
        inner = checks[0] if args[1] is type(None) else checks[1]

        def check_optional(v):
            return None if v is None else inner(v)

        return check_optional, {"anyOf": [p[1] for p in parts]}, " or ".join(words)

    kinds = [_JSON_KINDS.get(p[1].get("type"), object) for p in parts]

    def check_union(v):
        for c, kind in zip(checks, kinds):
            if not isinstance(v, kind):  # that member's check would fail: skip its exception (a hot path)
                continue
            try:
                return c(v)
            except Bad:
                pass
        # a list of a fixed form's length that is not all strings ([vp, NaN, 0], [vp, "north", 0]) is that
        # form with a bad item: name the item (a NaN heading is called NaN, not "must be a string or ...")
        fixed = [c for c, sch, _ in parts if type(v) in (list, tuple) and len(sch.get("prefixItems") or ()) == len(v)]
        if len(fixed) == 1 and not all(type(x) is str for x in v):
            fixed[0](v)
        raise Bad(f"must be {' or '.join(words)}, got {_short(v)}")

    return check_union, {"anyOf": [p[1] for p in parts]}, " or ".join(words)


# The Python values a member of each JSON Schema type can accept (a superset: its check decides).
_JSON_KINDS = {
    "string": str,
    "array": (list, tuple),
    "object": dict,
    "boolean": bool,
    "integer": int,
    "number": (int, float),
    "null": type(None),
}


def _compile_fixed_tuple(args: tuple):
    items = [compile_hint(a) for a in args]
    desc = "[" + ", ".join(p[2] for p in items) + "]"

    def check_fixed(v):
        if type(v) not in (list, tuple) or len(v) != len(items):
            raise Bad(f"must be {desc}, got {_short(v)}")
        out = []
        for k, (c, _, _) in enumerate(items):
            try:
                out.append(c(v[k]))
            except Bad as e:
                raise e.under(f"[{k}]") from None
        return tuple(out)

    schema = {"type": "array", "prefixItems": [p[1] for p in items], "minItems": len(items), "maxItems": len(items)}
    return check_fixed, schema, desc


def _compile_list(args: tuple, meta: dict):
    """`tuple[T, ...]` or `list[T]` (a bare one: any items)."""
    item_check, item_schema, item_desc = compile_hint(args[0]) if args else compile_hint(Any)
    if not args or args[0] is Any:
        desc = "a list"
    elif " or " in item_desc or item_desc.startswith("["):
        desc = f"a list, each item {item_desc}"
    else:
        desc = f"a list of {_plural(item_desc)}"
    nonempty, empty_msg = meta.get("nonempty"), meta.get("empty_msg")

    def check_list(v):
        if type(v) not in (list, tuple):
            raise Bad(f"must be {desc if desc.startswith('a list of') else 'a list'}, got {json_type(v)}")
        if nonempty and not v:
            raise Bad(empty_msg or "must be a non-empty list")
        out = []
        for k, x in enumerate(v):
            try:
                out.append(item_check(x))
            except Bad as e:
                raise e.under(f"[{k}]") from None
        return tuple(out)

    schema = {"type": "array", "items": item_schema} if args and args[0] is not Any else {"type": "array"}
    if nonempty:
        schema["minItems"] = 1
    return check_list, schema, desc


def _compile_object(args: tuple):
    """`dict[str, T]` (a bare `dict`: any values, kept as they are)."""
    val_check, val_schema, val_desc = compile_hint(args[1]) if args else compile_hint(Any)
    plain = not args or args[1] is Any

    def check_dict(v):
        if type(v) is not dict:
            raise Bad(f"must be an object, got {json_type(v)}")
        if plain:
            return v
        out = {}
        for k, x in v.items():
            try:
                out[k] = val_check(x)
            except Bad as e:
                raise e.under(f"[{k!r}]") from None
        return out

    schema = {"type": "object"} if plain else {"type": "object", "additionalProperties": val_schema}
    return check_dict, schema, "an object" if plain else f"an object of {_plural(val_desc)}"


def _plural(desc: str) -> str:
    for a in ("an ", "a "):
        if desc.startswith(a):
            return desc[len(a) :] + "s"
    return desc


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."
