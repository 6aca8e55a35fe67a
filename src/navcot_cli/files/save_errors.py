"""Savers' write failures as OSErrors naming the file: a full disk is one line, not a library's traceback."""

from __future__ import annotations

import errno
import os
import re
from contextlib import contextmanager


@contextmanager
def writing(path: str | os.PathLike):
    """Savers that report a refused write in their own exception (safetensors' `I/O error: No space
    left on device (os error 28)`, torch's `PytorchStreamWriter failed writing file`) raise an OSError
    naming `path` instead, which the CLI prints as one line (a full disk was a traceback)."""
    try:
        yield
    except OSError:
        raise
    except Exception as e:  # only the write failures below are turned, the rest re-raised
        text = str(e)
        m = re.search(r"os error (\d+)", text)
        if m:
            n = int(m.group(1))
            raise OSError(n, os.strerror(n), str(path)) from None
        if "failed writing file" in text or "file write failed" in text:
            raise OSError(errno.EIO, "the write failed (disk full?)", str(path)) from None
        raise
