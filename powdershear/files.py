"""Atomic files: every result is written to a temporary file and renamed, so a kill never leaves a
torn file (the JSON form and its write: powdershear.jsonfiles)."""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

__all__ = [
    "atomic_savez",
    "atomic_write_bytes",
    "atomic_write_text",
]


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    except OSError as e:  # name the file asked for, not a temporary name (or none)
        raise OSError(e.errno, e.strerror, str(p)) from e
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError):  # a full disk leaves the old file (or none), never a torn one
            raise OSError(e.errno, e.strerror, str(p)) from e
        raise
    return p


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_savez(path: str | os.PathLike, **arrays) -> Path:
    """``numpy.savez`` through a temporary file (no pickled objects: load with allow_pickle=False)."""
    import numpy as np

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


