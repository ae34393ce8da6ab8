"""Any trajectory format: reading by format or suffix, and the index of the complete frames
of a text trajectory, by which a resumed run cuts a file back to a checkpoint's step.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

from md.core.frame import Frame
from md.formats.common import guess_format
from md.formats.dump import iter_lammps_dump
from md.formats.gsdfile import iter_gsd
from md.formats.xyz import iter_xyz
from powdershear import ParameterError

__all__ = ["iter_trajectory", "read_trajectory", "complete_text_length", "trajectory_index",
           "rewind_trajectory"]


def iter_trajectory(path, fmt: str | None = None, drop_truncated: bool = False,
                    shear_rate: float | None = None) -> Iterator[Frame]:
    """Stream any supported trajectory (format from ``fmt`` or the suffix)."""
    kind = guess_format(path, fmt)
    if kind == "xyz":
        return iter_xyz(path, drop_truncated=drop_truncated, shear_rate=shear_rate)
    if kind == "lammps-dump":
        return iter_lammps_dump(path, shear_rate=shear_rate, drop_truncated=drop_truncated)
    return iter_gsd(path)


def read_trajectory(path, fmt: str | None = None, drop_truncated: bool = False,
                    shear_rate: float | None = None) -> list[Frame]:
    return list(iter_trajectory(path, fmt, drop_truncated, shear_rate))


def complete_text_length(path: Path, kind: str) -> int:
    """Byte length of the complete frames at the start of a text trajectory."""
    good = 0
    with open(path, "rb") as fh:
        if kind == "xyz":
            while True:
                line = fh.readline()
                if not line:
                    return good
                if not line.strip():
                    good = fh.tell()
                    continue
                try:
                    n = int(line.split()[0])
                except ValueError:
                    return good
                ok = True
                for _ in range(n + 1):
                    ln = fh.readline()
                    if not ln.endswith(b"\n"):
                        ok = False
                        break
                if not ok:
                    return good
                good = fh.tell()
        else:
            n = None
            while True:
                line = fh.readline()
                if not line:
                    return good
                if not line.endswith(b"\n"):
                    return good
                if line.startswith(b"ITEM: NUMBER OF ATOMS"):
                    nl = fh.readline()
                    try:
                        n = int(nl)
                    except ValueError:
                        return good
                elif line.startswith(b"ITEM: ATOMS"):
                    if n is None:
                        return good
                    for _ in range(n):
                        ln = fh.readline()
                        if not ln.endswith(b"\n"):
                            return good
                    good, n = fh.tell(), None


def trajectory_index(path, fmt: str | None = None) -> list[tuple[int, int]]:
    """(step, end byte offset) of each complete frame of a text trajectory (xyz or LAMMPS dump),
    in file order; an incomplete last frame is left out. Reads headers only."""
    path = Path(path)
    kind = guess_format(path, fmt)
    if kind not in ("xyz", "lammps-dump"):
        raise ParameterError("trajectory", str(path), "an xyz or LAMMPS dump text trajectory",
                             f"format {kind} cannot be indexed")
    out: list[tuple[int, int]] = []
    step_re = re.compile(rb"\bStep=(-?\d+)")
    with open(path, "rb") as fh:
        if kind == "xyz":
            while True:
                line = fh.readline()
                if not line or not line.endswith(b"\n"):
                    return out
                if not line.strip():
                    continue
                try:
                    n = int(line.split()[0])
                except ValueError:
                    return out
                comment = fh.readline()
                if not comment.endswith(b"\n"):
                    return out
                m = step_re.search(comment)
                for _ in range(n):
                    if not fh.readline().endswith(b"\n"):
                        return out
                out.append((int(m.group(1)) if m else -1, fh.tell()))
        step, n = -1, None
        while True:
            line = fh.readline()
            if not line or not line.endswith(b"\n"):
                return out
            if line.startswith(b"ITEM: TIMESTEP"):
                try:
                    step = int(fh.readline())
                except ValueError:
                    return out
            elif line.startswith(b"ITEM: NUMBER OF ATOMS"):
                try:
                    n = int(fh.readline())
                except ValueError:
                    return out
            elif line.startswith(b"ITEM: ATOMS"):
                if n is None:
                    return out
                for _ in range(n):
                    if not fh.readline().endswith(b"\n"):
                        return out
                out.append((step, fh.tell()))
                step, n = -1, None


def rewind_trajectory(path, step: int, fmt: str | None = None) -> int:
    """Cut a text trajectory back to its frames of steps <= ``step``, keeping the leading run of
    frames with strictly increasing steps (a frame written again after a kill, or any torn
    tail, is cut). Returns the number of frames kept; a missing file keeps 0."""
    path = Path(path)
    if not path.exists():
        return 0
    keep, end, last = 0, 0, None
    for s, off in trajectory_index(path, fmt):
        if s > step or (last is not None and s <= last):
            break
        keep, end, last = keep + 1, off, s
    if end < path.stat().st_size:
        with open(path, "r+b") as fh:
            fh.truncate(end)
            fh.flush()
            os.fsync(fh.fileno())
    return keep
