"""The one error type for the user's mistakes (bad input, missing data).

The CLI turns it into a one-line `Error: ...` message and exit code 1; anything
else that escapes is a bug in navcot and keeps its traceback.
"""


class NavcotError(Exception):
    """A problem with the user's input or data, explained in one line."""


def where(path, line: int | None = None, field: str | None = None) -> str:
    """Format a location as `file:line: field 'x'` for error messages."""
    out = str(path)
    if line is not None:
        out += f":{line}"
    if field is not None:
        out += f": field '{field}'"
    return out
