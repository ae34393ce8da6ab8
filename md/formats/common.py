"""What the trajectory formats share: the format names, the cube convention of
:class:`md.core.frame.Frame` and the sheared cells of the files, the streaming line reader and the
errors that name the file and the line.

Geometry: :func:`to_cube` maps any periodic image to [-L/2, L/2)^3 (Lees-Edwards aware);
:func:`in_cell` and :func:`to_cell` move cube coordinates into the sheared cell
a = (L,0,0), b = (0,L,0), c = (0,delta,L) of LAMMPS (corner at (-L/2)^3) or HOOMD (centred).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from powdershear import ParameterError, check_choice

__all__ = ["FORMATS", "DROP_HINT", "TruncatedFrameWarning", "guess_format", "bad_file",
           "reader_errors", "to_cube", "in_cell", "to_cell", "rel_close", "Lines", "parse_floats",
           "check_finite"]


FORMATS = ("xyz", "lammps-dump", "gsd")


_SUFFIX = {".xyz": "xyz", ".extxyz": "xyz", ".dump": "lammps-dump", ".lammpstrj": "lammps-dump",
           ".gsd": "gsd"}


#: what a truncation error suggests (the CLI flag; in Python: drop_truncated)
DROP_HINT = "an incomplete last frame, e.g. of a run still writing; md analyze --drop-truncated skips it"


class TruncatedFrameWarning(UserWarning):
    """An incomplete final frame was dropped (``drop_truncated=True``)."""


def guess_format(path: str | os.PathLike, fmt: str | None = None) -> str:
    """``fmt`` if given, else from the suffix (.xyz/.extxyz, .dump/.lammpstrj, .gsd)."""
    if fmt is not None:
        return check_choice("format", fmt, FORMATS)
    suffix = Path(path).suffix.lower()
    if suffix not in _SUFFIX:
        raise ParameterError("format", str(path), "a file ending in " + ", ".join(_SUFFIX)
                             + " or an explicit format: " + ", ".join(FORMATS))
    return _SUFFIX[suffix]


def bad_file(path, lineno: int | None, valid: str, detail: str = "") -> ParameterError:
    where = f"{path}:{lineno}" if lineno is not None else str(path)
    return ParameterError("file", where, valid, detail)


def reader_errors(valid: str):
    """Decorate a frame reader (a generator taking the path first): a folder, an unreadable
    file, binary or non-UTF-8 bytes become one ParameterError naming the file, and so does a
    frame whose atom count differs from the first frame's (every analysis here follows one set
    of particles)."""

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(path, *args, **kwargs):
            try:
                n0 = None
                for k, frame in enumerate(fn(path, *args, **kwargs), 1):
                    if n0 is None:
                        n0 = frame.N
                    elif frame.N != n0:
                        raise bad_file(path, None, f"{valid} with the same atoms in every frame",
                                       f"frame {k} (step {frame.step}) has {frame.N} atoms, frame 1 "
                                       f"has {n0}")
                    yield frame
            except ParameterError:
                raise
            except IsADirectoryError:
                raise bad_file(path, None, valid, "a folder, not a file") from None
            except UnicodeDecodeError as e:
                raise bad_file(path, None, valid, f"binary or not UTF-8 text (byte {e.start})") from None
            except (OSError, EOFError) as e:
                raise bad_file(path, None, valid, f"cannot read it: {e}") from None

        return wrapper

    return deco


def to_cube(positions: np.ndarray, velocities: np.ndarray, L: float, delta: float,
            shear_rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Map any periodic image to the Frame convention [-L/2, L/2)^3 (Lees-Edwards aware).

    Crossing the z boundary k times shifts y by -k delta and the velocity by -k gamma-dot L e_y
    (the image at z + L sits at y + delta and moves with +gamma-dot L); x and y wrap plainly.
    """
    r = np.array(positions, dtype=np.float64, copy=True)
    v = np.array(velocities, dtype=np.float64, copy=True)
    half = 0.5 * L
    k = np.floor((r[:, 2] + half) / L)
    if np.any(k):
        r[:, 2] -= k * L
        r[:, 1] -= k * delta
        v[:, 1] -= k * shear_rate * L
    for a in (0, 1, 2):
        r[:, a] -= L * np.floor((r[:, a] + half) / L)
        r[:, a] = np.where(r[:, a] >= half, r[:, a] - L, r[:, a])  # rounding at the edge
    return r, v


def in_cell(positions: np.ndarray, L: float, delta: float, centred: bool = False) -> np.ndarray:
    """Cube coordinates moved into the sheared cell a = (L,0,0), b = (0,L,0), c = (0,delta,L).

    Only y changes, by multiples of L (a lattice vector b: no velocity changes). ``centred=False``
    is LAMMPS's cell with the corner (-L/2)^3 (its lower y face at height z lies at
    -L/2 + delta (z + L/2) / L); ``centred=True`` is HOOMD's box, centred on 0, whose lower y face
    lies at -L/2 + delta z / L.
    """
    r = np.array(positions, dtype=np.float64, copy=True)
    half = 0.5 * L
    face = delta * (r[:, 2] / L) if centred else delta * ((r[:, 2] + half) / L)
    r[:, 1] -= L * np.floor((r[:, 1] + half - face) / L)
    lam = (r[:, 1] + half - face) / L  # one rounding may leave lam == 1 or a hair below 0
    r[:, 1] = np.where(lam >= 1.0, r[:, 1] - L, np.where(lam < 0.0, r[:, 1] + L, r[:, 1]))
    return r


def to_cell(positions: np.ndarray, L: float, delta: float) -> np.ndarray:
    """Cube coordinates to the sheared parallelepiped with origin (-L/2)^3 (shift y by +-L)."""
    return in_cell(positions, L, delta, centred=False)


def rel_close(a: float, b: float, tol: float = 1e-9) -> bool:
    return abs(a - b) <= tol * max(abs(a), abs(b), 1.0)


class Lines:
    """Iterate the lines of a text file, counting them and remembering byte offsets."""

    def __init__(self, fh, path):
        self.fh, self.path, self.lineno = fh, path, 0

    def tell(self) -> int:
        return self.fh.tell()

    def next(self) -> str | None:
        line = self.fh.readline()
        if not line:
            return None
        self.lineno += 1
        return line

    def take(self, n: int) -> tuple[list[str], bool]:
        """Up to ``n`` lines; the flag says whether all ``n`` complete lines were there."""
        out = []
        for _ in range(n):
            line = self.fh.readline()
            if not line:
                return out, False
            self.lineno += 1
            out.append(line)
        return out, bool(not out or out[-1].endswith("\n"))


def parse_floats(lines: list[str], ncol: int, cols: slice | list[int], path, first_lineno: int,
            what: str) -> np.ndarray:
    """Parse whitespace-separated rows with exactly ``ncol`` tokens into floats of ``cols``."""
    tokens = " ".join(lines).split()
    if len(tokens) != ncol * len(lines):
        for i, line in enumerate(lines):
            if len(line.split()) != ncol:
                raise bad_file(path, first_lineno + i, f"{what} with {ncol} columns",
                           f"found {len(line.split())}: {line.strip()[:60]!r}")
    arr = np.array(tokens, dtype=object).reshape(len(lines), ncol)[:, cols]
    try:
        return arr.astype(np.float64)
    except ValueError:
        for i, row in enumerate(arr):
            try:
                np.asarray(row, dtype=np.float64)
            except ValueError:
                raise bad_file(path, first_lineno + i, f"{what} with numeric columns",
                           f"cannot read {lines[i].strip()[:60]!r}") from None
        raise  # pragma: no cover


def check_finite(arr, path, first_lineno, what):
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise bad_file(path, first_lineno + i, f"{what} with finite numbers", "NaN or infinity")
