"""Validation of every input: ParameterError (one line naming the parameter, the value and the
valid range), numeric and choice checks, seeds, output paths, non-finite results."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "NumericalError",
    "ParameterError",
    "SEED_MAX",
    "check_choice",
    "check_finite_result",
    "check_int",
    "check_output_dir",
    "check_output_file",
    "check_real",
    "check_seed",
]


class ParameterError(ValueError):
    """Bad input. ``str(err)`` is one line naming the parameter, the value and the valid range."""

    def __init__(self, name: str, value: Any, valid: str, detail: str = ""):
        self.name, self.value, self.valid = name, value, valid
        msg = f"parameter '{name}': got {value!r}; valid: {valid}"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)


def _num(v) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def _range_text(lo, hi, lo_open, hi_open) -> str:
    if lo is None and hi is None:
        return "any finite number"
    if hi is None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    if lo is None:
        return f"{'<' if hi_open else '<='} {_num(hi)}"
    return f"{'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"


def check_real(name: str, value: Any, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, hi_open: bool = False) -> float:
    """Return ``float(value)`` if it is a finite real number in the given range, else raise."""
    valid = "a finite number " + _range_text(lo, hi, lo_open, hi_open)
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not _is_np_real(value):
        raise ParameterError(name, value, valid, "wrong type")
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(name, value, valid)
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ParameterError(name, value, valid)
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise ParameterError(name, value, valid)
    return x


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """Return ``int(value)`` if it is an integer in ``[lo, hi]``, else raise."""
    valid = "an integer " + _range_text(lo, hi, False, False)
    if isinstance(value, bool):
        raise ParameterError(name, value, valid, "wrong type")
    if isinstance(value, float) or _is_np_real(value):
        if not (math.isfinite(float(value)) and float(value).is_integer()):
            raise ParameterError(name, value, valid, "wrong type")
        value = int(value)
    if not isinstance(value, int) and not _is_np_int(value):
        raise ParameterError(name, value, valid, "wrong type")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ParameterError(name, value, valid)
    return v


#: Seeds of every command: [0, 2^32 - 1] (what every random generator here and in LAMMPS can
#: take without folding the value).
SEED_MAX = 2**32 - 1


def check_seed(name: str, value: Any) -> int:
    """A random seed: an integer in [0, SEED_MAX]."""
    return check_int(name, value, 0, SEED_MAX)


class NumericalError(ParameterError):
    """A result came out non-finite (overflow, a diverging solve): the inputs named are outside
    what the numerics can represent. Exit status 2, like any bad input."""


def check_finite_result(what: str, values: Any, name: str, value: Any, valid: str) -> None:
    """Raise :class:`NumericalError` blaming parameter ``name`` unless every number in ``values``
    (a number, an array, or nested dicts/lists of them) is finite; ``what`` names the result."""
    import numpy as np

    def bad(v) -> bool:
        if isinstance(v, Mapping):
            return any(bad(x) for x in v.values())
        if isinstance(v, (list, tuple)):
            return any(bad(x) for x in v)
        if isinstance(v, np.ndarray):
            return v.dtype.kind in "fc" and not bool(np.all(np.isfinite(v)))
        if isinstance(v, (bool, np.bool_)) or v is None or isinstance(v, str):
            return False
        if isinstance(v, (int, float, np.integer, np.floating)):
            return not math.isfinite(float(v))
        return False

    if bad(values):
        raise NumericalError(name, value, valid, f"{what} is not finite")


def _first_existing(p: Path) -> Path:
    q = p
    while not q.exists() and q != q.parent:
        q = q.parent
    return q


def _probe_writable(d: Path, name: str, value: Any, valid: str) -> None:
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-test.", dir=d)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise ParameterError(name, str(value), valid, f"cannot write in {d}: "
                             f"{e.strerror or e}") from None


#: folders made by check_output_dir/check_output_file in this process, newest last; the command
#: line removes those still empty when the command fails
_CREATED_DIRS: list[Path] = []


def _make_dir(d: Path, name: str, value: Any, valid: str) -> None:
    base = _first_existing(d)
    if not base.is_dir():
        raise ParameterError(name, str(value), valid, f"{base} is a file, not a folder")
    missing = []
    q = d
    while q != base:
        missing.append(q)
        q = q.parent
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ParameterError(name, str(value), valid, f"cannot create {d}: "
                             f"{e.strerror or e}") from None
    _CREATED_DIRS.extend(reversed(missing))
    _probe_writable(d, name, value, valid)


def check_output_dir(name: str, path: str | os.PathLike) -> Path:
    """Make sure ``path`` is (or can be made) a writable folder; create it. Raise otherwise."""
    valid = "a writable folder (existing, or one that can be created)"
    if isinstance(path, str) and not path.strip():
        raise ParameterError(name, path, valid, "empty path")
    p = Path(path)
    try:
        if p.exists() and not p.is_dir():
            raise ParameterError(name, str(path), valid, "an existing file, not a folder")
        _make_dir(p, name, path, valid)
    except OSError as e:  # a name too long, a folder that cannot be searched
        raise ParameterError(name, short_path(path), valid, e.strerror or str(e)) from None
    return p


def check_output_file(name: str, path: str | os.PathLike) -> Path:
    """Make sure a file can be written at ``path`` (its folder is created). Raise otherwise."""
    valid = "a file path in a writable folder"
    if isinstance(path, str) and not path.strip():
        raise ParameterError(name, path, valid, "empty path")
    p = Path(path)
    try:
        if p.is_dir():
            raise ParameterError(name, str(path), valid, "an existing folder, not a file")
        if p.exists() and not os.access(p, os.W_OK):
            raise ParameterError(name, str(path), valid, "an existing file that cannot be written")
        if len(p.name.encode()) > _NAME_MAX:
            raise ParameterError(name, short_path(path), valid,
                                 f"a file name of {len(p.name.encode())} bytes; at most {_NAME_MAX}")
        _make_dir(p.parent if str(p.parent) else Path("."), name, path, valid)
    except OSError as e:  # a name too long, a folder that cannot be searched
        raise ParameterError(name, short_path(path), valid, e.strerror or str(e)) from None
    return p


#: the longest file name most file systems take (bytes)
_NAME_MAX = 255


def short_path(path, limit: int = 200) -> str:
    """``path`` as text, its middle elided beyond ``limit`` characters (messages stay readable)."""
    s = str(path)
    if len(s) <= limit:
        return s
    return f"{s[:limit // 2]}...({len(s)} characters)...{s[-limit // 4:]}"


def _remove_created_dirs() -> None:
    """Remove the folders the output checks made that are still empty (a refused command
    leaves nothing behind)."""
    while _CREATED_DIRS:
        d = _CREATED_DIRS.pop()
        try:
            d.rmdir()
        except OSError:
            pass


def check_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ParameterError(name, value, "one of " + ", ".join(map(str, choices)))
    return value


def _is_np_real(v) -> bool:
    try:
        import numpy as np
    except ImportError:  # pragma: no cover
        return False
    return isinstance(v, (np.floating, np.integer)) and not isinstance(v, np.bool_)


def _is_np_int(v) -> bool:
    import numpy as np

    return isinstance(v, np.integer)


