"""What a value check raises (`Bad`, with the path to the value) and the JSON names of Python types."""

from __future__ import annotations


class Bad(Exception):
    """A problem inside one value: `field` is the path to it ('options[2].letter'), built on the way out."""

    def __init__(self, msg: str, field: str = ""):
        super().__init__(msg)
        self.msg, self.field = msg, field

    def under(self, part: str) -> Bad:
        if not self.field:
            self.field = part
        elif self.field.startswith("["):
            self.field = part + self.field
        else:
            self.field = f"{part}.{self.field}"
        return self


_JSON_NAMES = {
    dict: "object",
    list: "list",
    str: "string",
    int: "integer",
    float: "number",
    bool: "boolean",
    type(None): "null",
}


def json_type(value) -> str:
    return _JSON_NAMES.get(type(value), type(value).__name__)
