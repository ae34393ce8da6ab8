"""Trajectory files: extended XYZ, LAMMPS text dumps and (optionally) GSD, written and read.

Everything here exchanges :class:`md.core.frame.Frame` (paper Sec. II conventions: cubic box of side
L, positions in [-L/2, L/2)^3, flow along y, gradient along z, lab-frame velocities, Lees-Edwards
offset ``shear_offset`` = delta = LAMMPS's yz tilt; the sheared cell is a = (L, 0, 0),
b = (0, L, 0), c = (0, delta, L)). docs/formats.md describes every format and convention.

* :func:`write_xyz`, :func:`iter_xyz`, :func:`read_xyz` -- extended XYZ with
  ``Lattice="L 0 0 0 L 0 0 0 delta L"``, ``Origin``, ``Properties=species:S:1:pos:R:3:velo:R:3``
  (species ``Ar``, the type's name in ``type_name``) and ``Time``, ``Step``, ``shear_offset``,
  ``shear_rate`` in the comment line; by default the cell's corner is the origin and every
  particle lies inside the tilted cell (OVITO, ASE).
* :func:`write_lammps_dump`, :func:`iter_lammps_dump`, :func:`read_lammps_dump` -- ``dump
  custom`` text with ``id type x y z vx vy vz``, orthogonal (``ITEM: BOX BOUNDS pp pp pp``) or
  triclinic (``ITEM: BOX BOUNDS xy xz yz pp pp pp``, whose first two columns are LAMMPS's
  *bounding box* ``xlo_bound = xlo + min(0, xy, xz, xy + xz)`` etc., not the box itself), with
  the nine header lines MDAnalysis expects (no ``ITEM: TIME`` unless asked for).
* :func:`write_gsd`, :func:`iter_gsd` -- HOOMD's GSD (package ``gsd``): HOOMD's centred box
  with tilt factors, single precision, as the HOOMD schema prescribes.
* :class:`TrajectoryWriter` -- open once, ``write(frame)`` (or call it as an observer with a
  frame or anything that has ``.frame()``), ``flush()``, ``close()``. Each frame goes to the
  file in one ``write`` followed by flush and fsync, so after a crash at most the last frame is
  incomplete; the readers detect an incomplete last frame and raise, or drop it when asked
  (``drop_truncated=True``); appending to a file with a torn tail first cuts the tail off.

Readers stream (one frame in memory at a time). A malformed or truncated file raises
:class:`powdershear.ParameterError` naming the file and the line number.
"""

from __future__ import annotations

import functools
import math
import os
import re
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from md.core.frame import Frame
from powdershear import ParameterError, check_choice, check_int

__all__ = [
    "FORMATS",
    "guess_format",
    "write_xyz",
    "iter_xyz",
    "read_xyz",
    "write_lammps_dump",
    "iter_lammps_dump",
    "read_lammps_dump",
    "dump_box_bounds",
    "write_gsd",
    "iter_gsd",
    "have_gsd",
    "iter_trajectory",
    "read_trajectory",
    "TrajectoryWriter",
    "trajectory_index",
    "rewind_trajectory",
    "to_cube",
    "TruncatedFrameWarning",
]

FORMATS = ("xyz", "lammps-dump", "gsd")
_SUFFIX = {".xyz": "xyz", ".extxyz": "xyz", ".dump": "lammps-dump", ".lammpstrj": "lammps-dump",
           ".gsd": "gsd"}


#: what a truncation error suggests (the CLI flag; in Python: drop_truncated)
_DROP_HINT = "an incomplete last frame, e.g. of a run still writing; md analyze --drop-truncated skips it"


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


def _bad(path, lineno: int | None, valid: str, detail: str = "") -> ParameterError:
    where = f"{path}:{lineno}" if lineno is not None else str(path)
    return ParameterError("file", where, valid, detail)


def _reader_errors(valid: str):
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
                        raise _bad(path, None, f"{valid} with the same atoms in every frame",
                                   f"frame {k} (step {frame.step}) has {frame.N} atoms, frame 1 "
                                   f"has {n0}")
                    yield frame
            except ParameterError:
                raise
            except IsADirectoryError:
                raise _bad(path, None, valid, "a folder, not a file") from None
            except UnicodeDecodeError as e:
                raise _bad(path, None, valid, f"binary or not UTF-8 text (byte {e.start})") from None
            except (OSError, EOFError) as e:
                raise _bad(path, None, valid, f"cannot read it: {e}") from None

        return wrapper

    return deco


# --------------------------------------------------------------------------------------------
# geometry: Lees-Edwards wrapping
# --------------------------------------------------------------------------------------------
def _wrap_offset(delta: float, L: float) -> float:
    d = delta - L * math.floor(delta / L + 0.5)
    return d - L if d >= 0.5 * L else d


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


def _in_cell(positions: np.ndarray, L: float, delta: float, centred: bool = False) -> np.ndarray:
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


def _to_cell(positions: np.ndarray, L: float, delta: float) -> np.ndarray:
    """Cube coordinates to the sheared parallelepiped with origin (-L/2)^3 (shift y by +-L)."""
    return _in_cell(positions, L, delta, centred=False)


def _rel_close(a: float, b: float, tol: float = 1e-9) -> bool:
    return abs(a - b) <= tol * max(abs(a), abs(b), 1.0)


# --------------------------------------------------------------------------------------------
# line reader with line numbers
# --------------------------------------------------------------------------------------------
class _Lines:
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


def _floats(lines: list[str], ncol: int, cols: slice | list[int], path, first_lineno: int,
            what: str) -> np.ndarray:
    """Parse whitespace-separated rows with exactly ``ncol`` tokens into floats of ``cols``."""
    tokens = " ".join(lines).split()
    if len(tokens) != ncol * len(lines):
        for i, line in enumerate(lines):
            if len(line.split()) != ncol:
                raise _bad(path, first_lineno + i, f"{what} with {ncol} columns",
                           f"found {len(line.split())}: {line.strip()[:60]!r}")
    arr = np.array(tokens, dtype=object).reshape(len(lines), ncol)[:, cols]
    try:
        return arr.astype(np.float64)
    except ValueError:
        for i, row in enumerate(arr):
            try:
                np.asarray(row, dtype=np.float64)
            except ValueError:
                raise _bad(path, first_lineno + i, f"{what} with numeric columns",
                           f"cannot read {lines[i].strip()[:60]!r}") from None
        raise  # pragma: no cover


def _check_finite(arr, path, first_lineno, what):
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise _bad(path, first_lineno + i, f"{what} with finite numbers", "NaN or infinity")


# --------------------------------------------------------------------------------------------
# extended XYZ
# --------------------------------------------------------------------------------------------
_KV = re.compile(r'([A-Za-z_][\w-]*)\s*=\s*("([^"]*)"|\S+)')


def _fmt(x: float) -> str:
    return repr(float(x))


XYZ_SPECIES = "Ar"
"""The element symbol written as ``species`` (ASE needs an element; LJ units are argon's)."""
XYZ_TYPE = "A"
"""The particle type's name, in the ``type_name`` column (as GSD's ``particles.types``)."""


def _below(x: np.ndarray, hi: float) -> np.ndarray:
    """``x`` with values that rounded up to ``hi`` moved one ulp below it."""
    return np.where(x >= hi, np.nextafter(hi, -np.inf), x)


def xyz_frame_text(frame: Frame, wrap: str = "cell", species: str = XYZ_SPECIES) -> str:
    """One extended-XYZ frame as text (see :func:`write_xyz`)."""
    check_choice("wrap", wrap, ("none", "cell"))
    L, d = float(frame.box_length), float(frame.shear_offset)
    if wrap == "cell":
        # the tilted cell with its corner at the origin (ASE has no cell origin): every
        # coordinate + L/2, y moved into the parallelepiped by multiples of L
        pos = _in_cell(frame.positions, L, d) + 0.5 * L
        pos[:, 0] = _below(np.maximum(pos[:, 0], 0.0), L)
        pos[:, 2] = _below(np.maximum(pos[:, 2], 0.0), L)
        h = 0.0
    else:
        pos, h = frame.positions, -0.5 * L
    props = "species:S:1:pos:R:3:velo:R:3"
    data = np.hstack([pos, frame.velocities])
    fmt = f"{species} %r %r %r %r %r %r"
    if frame.ids is not None:
        props += ":id:I:1"
        fmt += " %d"
        rows = [fmt % (*row, i) for row, i in zip(data.tolist(), np.asarray(frame.ids).tolist(),
                                                   strict=True)]
    else:
        rows = [fmt % tuple(row) for row in data.tolist()]
    props += ":type_name:S:1"
    comment = (f'Lattice="{_fmt(L)} 0 0 0 {_fmt(L)} 0 0 {_fmt(d)} {_fmt(L)}" '
               f'Origin="{_fmt(h)} {_fmt(h)} {_fmt(h)}" Properties={props} '
               f'Time={_fmt(frame.time)} Step={int(frame.step)} shear_offset={_fmt(d)} '
               f'shear_rate={_fmt(frame.shear_rate)} pbc="T T T"')
    return f"{frame.N}\n{comment}\n" + "".join(f"{r} {XYZ_TYPE}\n" for r in rows)


def write_xyz(path: str | os.PathLike, frames: Frame | Iterable[Frame], append: bool = False,
              wrap: str = "cell") -> Path:
    """Write frames as extended XYZ (multi-frame, back to back) that OVITO and ASE read.

    ``wrap="cell"`` (default): the cell's corner is the origin (``Origin="0 0 0"``; ASE has no
    cell origin) and every particle lies inside the tilted cell: file coordinates are the
    Frame's + L/2, with y moved by multiples of L into the parallelepiped. ``"none"``: the
    Frame's cube coordinates with ``Origin`` = (-L/2)^3 (an exact round trip; the particles
    near the tilted faces lie outside the declared cell).
    """
    with TrajectoryWriter(path, fmt="xyz", append=append, wrap=wrap) as w:
        for f in [frames] if isinstance(frames, Frame) else frames:
            w.write(f)
    return Path(path)


def _parse_properties(spec: str, path, lineno) -> tuple[list[tuple[str, str, int]], int]:
    parts = spec.split(":")
    if len(parts) % 3:
        raise _bad(path, lineno, "Properties=name:type:count:...", f"got {spec!r}")
    props, ncol = [], 0
    for i in range(0, len(parts), 3):
        name, kind, cnt = parts[i], parts[i + 1].upper(), parts[i + 2]
        if kind not in ("S", "R", "I", "L") or not cnt.isdigit():
            raise _bad(path, lineno, "Properties=name:type:count:...", f"got {spec!r}")
        props.append((name, kind, int(cnt)))
        ncol += int(cnt)
    return props, ncol


def _parse_xyz_comment(text: str, path, lineno) -> dict:
    kv = {}
    for m in _KV.finditer(text):
        kv[m.group(1)] = m.group(3) if m.group(3) is not None else m.group(2)
    return kv


@_reader_errors("an extended XYZ file")
def iter_xyz(path: str | os.PathLike, drop_truncated: bool = False,
             shear_rate: float | None = None) -> Iterator[Frame]:
    """Stream the frames of an extended-XYZ file as Frames (cube convention, lab velocities).

    Needs ``Lattice`` of a cubic Lees-Edwards cell (a = (L,0,0), b = (0,L,0), c = (0,delta,L))
    and ``pos``; ``velo`` (or ``vel``/``velocities``) is read when present, else zeros with
    ``frame.extra["velocities_missing"] = True``. ``shear_rate`` overrides the file's value.
    """
    path = Path(path)
    try:
        fh = open(path, encoding="utf-8")  # noqa: SIM115
    except FileNotFoundError:
        raise _bad(path, None, "an existing extended XYZ file") from None
    with fh:
        rd = _Lines(fh, path)
        while True:
            start = rd.lineno + 1
            first = rd.next()
            if first is None:
                return
            if not first.strip():
                # blank lines between frames or at the end are tolerated
                continue
            if not first.endswith("\n"):
                if drop_truncated:
                    warnings.warn(f"{path}: incomplete last frame from line {start} dropped",
                                  TruncatedFrameWarning, stacklevel=2)
                    return
                raise _bad(path, start, "a complete frame", "file ends inside the frame: "
                           f"truncated ({_DROP_HINT})")
            try:
                n = int(first.split()[0])
                if n < 0 or len(first.split()) != 1:
                    raise ValueError
            except ValueError:
                raise _bad(path, start, "an atom count (a non-negative integer) opening a frame",
                           f"got {first.strip()[:60]!r}") from None
            header = rd.next()
            lines, complete = rd.take(n) if header is not None else ([], False)
            if header is None or not header.endswith("\n") or not complete:
                if drop_truncated:
                    warnings.warn(f"{path}: incomplete last frame from line {start} dropped",
                                  TruncatedFrameWarning, stacklevel=2)
                    return
                raise _bad(path, rd.lineno if rd.lineno >= start else start,
                           f"a complete frame of {n} atoms (from line {start})",
                           f"file ends inside the frame: truncated ({_DROP_HINT})")
            kv = _parse_xyz_comment(header, path, start + 1)
            yield _xyz_frame(kv, lines, n, path, start, shear_rate)


def _xyz_frame(kv: dict, lines: list[str], n: int, path, start: int, shear_rate) -> Frame:
    hl = start + 1
    if "Lattice" not in kv:
        raise _bad(path, hl, 'a comment line with Lattice="ax ay az bx by bz cx cy cz"')
    try:
        lat = np.array(kv["Lattice"].split(), dtype=np.float64)
        if lat.shape != (9,):
            raise ValueError
    except ValueError:
        raise _bad(path, hl, "Lattice with 9 numbers", f"got {kv['Lattice']!r}") from None
    a, b, c = lat[0:3], lat[3:6], lat[6:9]
    L = float(a[0])
    if not (L > 0 and _rel_close(b[1], L) and _rel_close(c[2], L)
            and max(abs(a[1]), abs(a[2]), abs(b[0]), abs(b[2]), abs(c[0])) <= 1e-9 * L):
        raise _bad(path, hl, "a cubic Lees-Edwards cell a=(L,0,0) b=(0,L,0) c=(0,delta,L)",
                   f"got Lattice={kv['Lattice']!r}")
    try:
        delta = float(kv.get("shear_offset", c[1]))
        gdot = float(kv.get("shear_rate", 0.0)) if shear_rate is None else float(shear_rate)
        time = float(kv.get("Time", 0.0))
        step = int(kv.get("Step", 0))
        origin = (np.array(kv["Origin"].split(), dtype=np.float64) if "Origin" in kv
                  else np.zeros(3))
        if origin.shape != (3,):
            raise ValueError
    except ValueError:
        raise _bad(path, hl, "numbers for shear_offset, shear_rate, Time, Step, Origin",
                   header_excerpt(kv)) from None
    props, ncol = _parse_properties(kv.get("Properties", "species:S:1:pos:R:3"), path, hl)
    col, cols = 0, {}
    for name, kind, cnt in props:
        cols[name.lower()] = (col, kind, cnt)
        col += cnt
    if "pos" not in cols or cols["pos"][2] != 3:
        raise _bad(path, hl, "Properties with pos:R:3", f"got {kv.get('Properties')!r}")
    vkey = next((k for k in ("velo", "vel", "velocities") if k in cols), None)
    want = list(range(cols["pos"][0], cols["pos"][0] + 3))
    if vkey is not None:
        want += list(range(cols[vkey][0], cols[vkey][0] + 3))
    if "id" in cols:
        want.append(cols["id"][0])
    data = _floats(lines, ncol, want, path, start + 2, "atom lines") if n else np.zeros((0, len(want)))
    _check_finite(data, path, start + 2, "atom lines")
    pos = data[:, 0:3] - (origin + 0.5 * L)  # cell [origin, origin + L) -> cube (exact if origin = -L/2)
    vel = data[:, 3:6] if vkey is not None else np.zeros_like(pos)
    pos, vel = to_cube(pos, vel, L, delta, gdot)
    ids = data[:, -1].astype(np.int64) if "id" in cols else None
    extra = {} if vkey is not None else {"velocities_missing": True}
    return Frame(pos, vel, L, shear_offset=_wrap_offset(delta, L), shear_rate=gdot, time=time,
                 step=step, ids=ids, extra=extra)


def header_excerpt(kv: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in kv.items() if k != "Properties")[:80]


def read_xyz(path, drop_truncated: bool = False, shear_rate: float | None = None) -> list[Frame]:
    """All frames of an extended-XYZ file (see :func:`iter_xyz`)."""
    return list(iter_xyz(path, drop_truncated=drop_truncated, shear_rate=shear_rate))


# --------------------------------------------------------------------------------------------
# LAMMPS text dump (dump custom id type x y z vx vy vz)
# --------------------------------------------------------------------------------------------
def dump_box_bounds(L: float, delta: float, triclinic: bool) -> list[tuple[float, ...]]:
    """The three BOX BOUNDS rows LAMMPS writes for our box [-L/2, L/2)^3 with yz tilt delta.

    Triclinic rows are (xlo_bound, xhi_bound, xy), (ylo_bound, yhi_bound, xz),
    (zlo_bound, zhi_bound, yz) with xlo_bound = xlo + min(0, xy, xz, xy + xz),
    xhi_bound = xhi + max(0, xy, xz, xy + xz), ylo_bound = ylo + min(0, yz),
    yhi_bound = yhi + max(0, yz), zlo_bound = zlo, zhi_bound = zhi (LAMMPS "Triclinic boxes").
    """
    lo, hi = -0.5 * L, 0.5 * L
    if not triclinic:
        return [(lo, hi), (lo, hi), (lo, hi)]
    xy = xz = 0.0
    yz = float(delta)
    return [(lo + min(0.0, xy, xz, xy + xz), hi + max(0.0, xy, xz, xy + xz), xy),
            (lo + min(0.0, yz), hi + max(0.0, yz), xz),
            (lo, hi, yz)]


def lammps_dump_frame_text(frame: Frame, triclinic: bool | None = None, wrap: str = "cell",
                           atom_type: int = 1, time: bool = False, meta: bool = False) -> str:
    """One ``dump custom`` frame: TIMESTEP, NUMBER OF ATOMS, BOX BOUNDS, ATOMS.

    ``time=True`` puts LAMMPS's ``ITEM: TIME`` block (``dump_modify time yes``) first, as LAMMPS
    does; MDAnalysis cannot read such a file (it expects exactly nine header lines).
    ``meta=True`` appends the frame's time and shear rate to the TIMESTEP item line
    (``ITEM: TIMESTEP time=T shear_rate=G``), which OVITO, MDAnalysis and ASE read past and
    LAMMPS's own dump reader (``rerun``, ``read_dump``) refuses.
    """
    check_choice("wrap", wrap, ("none", "cell"))
    L, d = float(frame.box_length), float(frame.shear_offset)
    if triclinic is None:
        triclinic = bool(d != 0.0 or frame.shear_rate != 0.0)
    if not triclinic and d != 0.0:
        raise ParameterError("triclinic", triclinic, "True for a frame with shear_offset != 0",
                             f"shear_offset = {d!r}")
    rows = dump_box_bounds(L, d, triclinic)
    box = ("ITEM: BOX BOUNDS xy xz yz pp pp pp\n" if triclinic else "ITEM: BOX BOUNDS pp pp pp\n")
    box += "".join(" ".join(f"{x:.16e}" for x in r) + "\n" for r in rows)
    pos = _to_cell(frame.positions, L, d) if (wrap == "cell" and triclinic) else frame.positions
    ids = (np.asarray(frame.ids, dtype=np.int64) if frame.ids is not None
           else np.arange(1, frame.N + 1, dtype=np.int64))
    data = np.hstack([pos, frame.velocities]).tolist()
    atoms = "".join(f"{i} {atom_type} %r %r %r %r %r %r\n" % tuple(r)
                    for i, r in zip(ids.tolist(), data, strict=True))
    head = f"ITEM: TIME\n{float(frame.time)!r}\n" if time else ""
    tag = (f" time={float(frame.time)!r} shear_rate={float(frame.shear_rate)!r}" if meta else "")
    return (f"{head}ITEM: TIMESTEP{tag}\n{int(frame.step)}\n"
            f"ITEM: NUMBER OF ATOMS\n{frame.N}\n{box}ITEM: ATOMS id type x y z vx vy vz\n{atoms}")


def write_lammps_dump(path, frames: Frame | Iterable[Frame], append: bool = False,
                      triclinic: bool | None = None, wrap: str = "cell", time: bool = False) -> Path:
    """Write frames as a LAMMPS ``dump custom`` text file (id type x y z vx vy vz).

    ``triclinic=None`` chooses the triclinic header when the frame is sheared (shear_rate or
    shear_offset non-zero). Positions go into the sheared cell (``wrap="cell"``, as LAMMPS
    writes them) or stay in the cube (``"none"``). The frame's time is not in the file (read
    it back as ``step * dt`` with ``dt=``) unless ``time=True`` writes ``ITEM: TIME``, which
    MDAnalysis cannot read.
    """
    with TrajectoryWriter(path, fmt="lammps-dump", append=append, triclinic=triclinic,
                          wrap=wrap, time=time) as w:
        for f in [frames] if isinstance(frames, Frame) else frames:
            w.write(f)
    return Path(path)


_NEEDED = ("id", "x", "y", "z")


@_reader_errors("a LAMMPS text dump")
def iter_lammps_dump(path, shear_rate: float | None = None, drop_truncated: bool = False,
                     dt: float | None = None) -> Iterator[Frame]:
    """Stream a LAMMPS text dump (``dump custom``/``atom``) as Frames, sorted by atom id.

    Columns: ``id`` and positions ``x y z`` (or scaled ``xs ys zs``); velocities ``vx vy vz``
    when present (with ``fix deform ... remap v`` they are lab-frame, as Frame wants), else
    zeros with ``extra["velocities_missing"]``. The box must be cubic with only a yz tilt.
    A LAMMPS dump does not store the shear rate: pass it (needed to fold atoms that sit outside
    the box in z, as LAMMPS leaves them between reneighbourings); the engine's own dumps carry
    it, and the time, on the TIMESTEP line (``meta``, :func:`lammps_dump_frame_text`), used when
    ``shear_rate`` is None (else 0). The time is ``ITEM: TIME``'s, else the TIMESTEP line's, else
    ``step * dt`` when ``dt`` is given, else NaN.
    """
    path = Path(path)
    try:
        fh = open(path, encoding="utf-8")  # noqa: SIM115
    except FileNotFoundError:
        raise _bad(path, None, "an existing LAMMPS dump file") from None
    with fh:
        rd = _Lines(fh, path)
        pending = rd.next()
        while True:
            while pending is not None and not pending.strip():
                pending = rd.next()
            if pending is None:
                return
            start = rd.lineno
            try:
                frame, pending = _dump_frame(rd, pending, start, path, shear_rate, dt)
            except _Truncated as t:
                if drop_truncated:
                    warnings.warn(f"{path}: incomplete last frame from line {start} dropped",
                                  TruncatedFrameWarning, stacklevel=2)
                    return
                raise _bad(path, t.lineno, f"a complete dump frame (from line {start})",
                           f"file ends inside the frame: truncated ({t.what}; {_DROP_HINT})") from None
            yield frame


class _Truncated(Exception):
    def __init__(self, lineno, what):
        super().__init__(what)
        self.lineno, self.what = lineno, what


def _need(rd: _Lines, what: str, start: int) -> str:
    line = rd.next()
    if line is None or not line.endswith("\n"):
        raise _Truncated(max(rd.lineno, start), what)
    return line


def _dump_frame(rd: _Lines, line: str, start: int, path, shear_rate, dt):
    time = step = n = bounds = tilt = columns = None
    tagged: dict[str, float] = {}
    while True:
        if not line.endswith("\n"):
            raise _Truncated(rd.lineno, "a torn header line")
        if not line.startswith("ITEM:"):
            raise _bad(path, rd.lineno, "an 'ITEM: ...' line of a LAMMPS dump",
                       f"got {line.strip()[:60]!r}")
        item = line[5:].strip()
        if item == "TIMESTEP" or item.startswith("TIMESTEP "):
            tagged = _timestep_tags(item, path, rd.lineno)
            s = _need(rd, "TIMESTEP value", start)
            try:
                step = int(s)
            except ValueError:
                raise _bad(path, rd.lineno, "an integer timestep", repr(s.strip())) from None
        elif item == "TIME":
            s = _need(rd, "TIME value", start)
            try:
                time = float(s)
            except ValueError:
                raise _bad(path, rd.lineno, "a number (time)", repr(s.strip())) from None
        elif item == "UNITS":
            u = _need(rd, "UNITS value", start).strip()
            if u != "lj":
                raise _bad(path, rd.lineno, "units lj", f"got {u!r}")
        elif item == "NUMBER OF ATOMS":
            s = _need(rd, "atom count", start)
            try:
                n = int(s)
                if n < 0:
                    raise ValueError
            except ValueError:
                raise _bad(path, rd.lineno, "a non-negative atom count", repr(s.strip())) from None
        elif item.startswith("BOX BOUNDS"):
            flags = item.split()[2:]
            tri = flags[:3] == ["xy", "xz", "yz"]
            if tri:
                flags = flags[3:]
            if flags != ["pp", "pp", "pp"]:
                raise _bad(path, rd.lineno, "periodic boundaries 'pp pp pp'", f"got {item!r}")
            rows = []
            for _ in range(3):
                s = _need(rd, "BOX BOUNDS rows", start)
                try:
                    r = [float(t) for t in s.split()]
                    if len(r) != (3 if tri else 2):
                        raise ValueError
                except ValueError:
                    raise _bad(path, rd.lineno, f"{3 if tri else 2} numbers per BOX BOUNDS row",
                               repr(s.strip())) from None
                rows.append(r)
            if tri:
                xy, xz, yz = rows[0][2], rows[1][2], rows[2][2]
                bounds = [(rows[0][0] - min(0.0, xy, xz, xy + xz),
                           rows[0][1] - max(0.0, xy, xz, xy + xz)),
                          (rows[1][0] - min(0.0, yz), rows[1][1] - max(0.0, yz)),
                          (rows[2][0], rows[2][1])]
                tilt = (xy, xz, yz)
            else:
                bounds, tilt = [tuple(r) for r in rows], (0.0, 0.0, 0.0)
            box_line = rd.lineno - 3
        elif item.startswith("ATOMS"):
            columns = item.split()[1:]
            break
        else:
            raise _bad(path, rd.lineno, "a known dump item (TIME, TIMESTEP, UNITS, NUMBER OF "
                       "ATOMS, BOX BOUNDS, ATOMS)", f"got {line.strip()[:60]!r}")
        line = _need(rd, "the rest of the frame header", start)
    atoms_line = rd.lineno
    for name, val in (("TIMESTEP", step), ("NUMBER OF ATOMS", n), ("BOX BOUNDS", bounds)):
        if val is None:
            raise _bad(path, atoms_line, f"an 'ITEM: {name}' before 'ITEM: ATOMS' (frame from "
                       f"line {start})")
    pos_cols = ("x", "y", "z") if "x" in columns else ("xs", "ys", "zs")
    for c in ("id",) + pos_cols:
        if c not in columns:
            raise _bad(path, atoms_line, "ATOMS columns with id and x y z (or xs ys zs)",
                       f"got {' '.join(columns)!r}")
    has_v = all(c in columns for c in ("vx", "vy", "vz"))
    want = [columns.index(c) for c in ("id",) + pos_cols]
    if has_v:
        want += [columns.index(c) for c in ("vx", "vy", "vz")]
    lines, complete = rd.take(n)
    if not complete or len(lines) < n:
        raise _Truncated(max(rd.lineno, atoms_line), f"{len(lines)} of {n} atom lines")
    data = (_floats(lines, len(columns), want, path, atoms_line + 1, "atom lines") if n
            else np.zeros((0, len(want))))
    _check_finite(data, path, atoms_line + 1, "atom lines")
    (xlo, xhi), (ylo, yhi), (zlo, zhi) = bounds
    L = xhi - xlo
    xy, xz, yz = tilt
    if not (L > 0 and _rel_close(yhi - ylo, L) and _rel_close(zhi - zlo, L)
            and abs(xy) <= 1e-12 * L and abs(xz) <= 1e-12 * L):
        raise _bad(path, box_line, "a cubic box with only a yz tilt (Lees-Edwards)",
                   f"lengths {xhi - xlo:g} {yhi - ylo:g} {zhi - zlo:g}, tilts {xy:g} {xz:g}")
    if pos_cols[0] == "xs":
        s = data[:, 1:4]
        pos = np.column_stack([xlo + s[:, 0] * L + s[:, 1] * xy + s[:, 2] * xz,
                               ylo + s[:, 1] * L + s[:, 2] * yz, zlo + s[:, 2] * L])
    else:
        pos = data[:, 1:4].copy()
    # move the origin to the cube's corner (-L/2)^3; positions keep their image
    pos -= np.array([xlo, ylo, zlo]) + 0.5 * L
    vel = data[:, 4:7] if has_v else np.zeros_like(pos)
    if shear_rate is None:
        shear_rate = tagged.get("shear_rate", 0.0)
    pos, vel = to_cube(pos, vel, L, yz, shear_rate)
    ids = data[:, 0].astype(np.int64)
    order = np.argsort(ids, kind="stable")
    if time is None:
        time = tagged.get("time", step * dt if dt is not None else float("nan"))
    extra = {"columns": columns}
    if not has_v:
        extra["velocities_missing"] = True
    frame = Frame(pos[order], vel[order], L, shear_offset=_wrap_offset(yz, L),
                  shear_rate=float(shear_rate), time=float(time), step=step, ids=ids[order],
                  extra=extra)
    return frame, rd.next()


def _timestep_tags(item: str, path, lineno: int) -> dict[str, float]:
    """``time=`` and ``shear_rate=`` after ``ITEM: TIMESTEP`` (the engine's dumps); other words
    are ignored, as other readers do."""
    out = {}
    for word in item.split()[1:]:
        key, eq, value = word.partition("=")
        if eq and key in ("time", "shear_rate"):
            try:
                out[key] = float(value)
            except ValueError:
                raise _bad(path, lineno, f"a number after {key}=", repr(value)) from None
            if not math.isfinite(out[key]):
                raise _bad(path, lineno, f"a finite number after {key}=", repr(value))
    return out


def read_lammps_dump(path, shear_rate: float | None = None, drop_truncated: bool = False,
                     dt: float | None = None) -> list[Frame]:
    """All frames of a LAMMPS text dump (see :func:`iter_lammps_dump`)."""
    return list(iter_lammps_dump(path, shear_rate=shear_rate, drop_truncated=drop_truncated,
                                 dt=dt))


# --------------------------------------------------------------------------------------------
# GSD (optional)
# --------------------------------------------------------------------------------------------
def have_gsd() -> bool:
    try:
        import gsd.hoomd  # noqa: F401
    except ImportError:
        return False
    return True


def _gsd_module():
    try:
        import gsd.hoomd
    except ImportError:
        raise ParameterError("format", "gsd", "xyz or lammps-dump",
                             "the optional package 'gsd' is not installed (pip install gsd)") from None
    return gsd.hoomd


def _gsd_positions(frame: Frame) -> tuple[np.ndarray, list[float]]:
    """float32 positions inside HOOMD's box (centred on 0, tilt yz = delta / L) and the box.

    The wrap is done in double precision against the float32 box that is stored; a particle
    that single-precision rounding leaves on or outside a face is moved one float32 ulp in.
    """
    L32 = np.float32(frame.box_length)
    t32 = np.float32(float(frame.shear_offset) / float(frame.box_length))
    L, t = float(L32), float(t32)
    r = _in_cell(frame.positions * (L / float(frame.box_length)), L, t * L, centred=True)
    r32 = r.astype(np.float32)
    for _ in range(4):
        x, y, z = (r32[:, k].astype(np.float64) for k in range(3))
        s = np.column_stack([(x + 0.5 * L) / L, (y - t * z + 0.5 * L) / L, (z + 0.5 * L) / L])
        lo, hi = s < 0.0, s >= 1.0
        if not (lo.any() or hi.any()):
            break
        r32 = np.where(lo, np.nextafter(r32, np.float32(np.inf)),
                       np.where(hi, np.nextafter(r32, np.float32(-np.inf)), r32))
    return r32, [L, L, L, 0.0, 0.0, t]


def _gsd_frame(hoomd, frame: Frame):
    L, d = float(frame.box_length), float(frame.shear_offset)
    f = hoomd.Frame()
    f.configuration.step = int(frame.step)
    f.configuration.dimensions = 3
    # HOOMD's box: centred on 0, dimensionless tilts, a3 = (xz Lz, yz Lz, Lz)
    pos, f.configuration.box = _gsd_positions(frame)
    f.particles.N = frame.N
    f.particles.types = [XYZ_TYPE]
    f.particles.typeid = np.zeros(frame.N, dtype=np.uint32)
    f.particles.position = pos
    f.particles.velocity = frame.velocities.astype(np.float32)
    f.log["md/time"] = np.array([frame.time], dtype=np.float64)
    f.log["md/shear_rate"] = np.array([frame.shear_rate], dtype=np.float64)
    f.log["md/shear_offset"] = np.array([d], dtype=np.float64)
    f.log["md/box_length"] = np.array([L], dtype=np.float64)
    if frame.ids is not None:
        f.log["md/ids"] = np.asarray(frame.ids, dtype=np.int64)
    return f


def write_gsd(path, frames: Frame | Iterable[Frame], append: bool = False) -> Path:
    """Write frames to HOOMD's GSD (positions and velocities in single precision)."""
    with TrajectoryWriter(path, fmt="gsd", append=append) as w:
        for f in [frames] if isinstance(frames, Frame) else frames:
            w.write(f)
    return Path(path)


@_reader_errors("a GSD file")
def iter_gsd(path) -> Iterator[Frame]:
    """Stream a GSD file written by :func:`write_gsd` (or by HOOMD with a yz-tilted cube)."""
    hoomd = _gsd_module()
    path = Path(path)
    if not path.exists():
        raise _bad(path, None, "an existing GSD file")
    try:
        traj = hoomd.open(str(path), mode="r")
    except (RuntimeError, OSError, ValueError) as e:
        raise _bad(path, None, "a GSD file", f"cannot open: {e}") from None
    with traj:
        for k in range(len(traj)):
            g = traj[k]
            Lx, Ly, Lz, xy, xz, yz = (float(x) for x in g.configuration.box)
            if not (_rel_close(Lx, Ly, 1e-6) and _rel_close(Lx, Lz, 1e-6) and xy == 0 and xz == 0):
                raise _bad(path, None, "a cubic box with only a yz tilt",
                           f"frame {k}: box {g.configuration.box}")
            log = g.log
            L = float(log["md/box_length"][0]) if "md/box_length" in log else Lx
            d = float(log["md/shear_offset"][0]) if "md/shear_offset" in log else yz * Lz
            gdot = float(log["md/shear_rate"][0]) if "md/shear_rate" in log else 0.0
            t = float(log["md/time"][0]) if "md/time" in log else float("nan")
            pos, vel = to_cube(np.asarray(g.particles.position, dtype=np.float64),
                               np.asarray(g.particles.velocity, dtype=np.float64), L, d, gdot)
            ids = np.asarray(log["md/ids"], dtype=np.int64) if "md/ids" in log else None
            yield Frame(pos, vel, L, shear_offset=d, shear_rate=gdot, time=t,
                        step=int(g.configuration.step), ids=ids, extra={"precision": "float32"})


# --------------------------------------------------------------------------------------------
# any format
# --------------------------------------------------------------------------------------------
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


def _complete_text_length(path: Path, kind: str) -> int:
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


class TrajectoryWriter:
    """An appending trajectory writer, usable as a run-loop observer.

    ``TrajectoryWriter(path, fmt=None, append=False, every=1, fsync=True, **options)`` opens
    the file once; ``write(frame)`` adds one frame, which reaches the disk complete (one write,
    flush, fsync) before ``write`` returns; ``flush()`` and ``close()`` as usual; a context
    manager. Calling the writer, ``w(obj)``, writes ``obj`` if it is a Frame or ``obj.frame()``
    otherwise, on every ``every``-th call. With ``append=True`` an incomplete last frame left
    by a crash is cut off first. Options: ``wrap`` (xyz, dump), ``triclinic``, ``time`` and
    ``meta`` (dump: :func:`lammps_dump_frame_text`).
    """

    def __init__(self, path, fmt: str | None = None, append: bool = False, every: int = 1,
                 fsync: bool = True, **options):
        self.path = Path(path)
        self.format = guess_format(self.path, fmt)
        self.every = check_int("every", every, lo=1)
        self.fsync = bool(fsync)
        self.options = options
        self.frames_written = 0
        self.calls = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.format == "gsd":
            hoomd = _gsd_module()
            self._hoomd = hoomd
            mode = "a" if append and self.path.exists() else "w"
            self._fh = hoomd.open(str(self.path), mode=mode)
            return
        if append and self.path.exists():
            good = _complete_text_length(self.path, self.format)
            if good < self.path.stat().st_size:
                warnings.warn(f"{self.path}: cut an incomplete last frame at byte {good}",
                              TruncatedFrameWarning, stacklevel=2)
                with open(self.path, "r+b") as fh:
                    fh.truncate(good)
        self._fh = open(self.path, "ab" if append else "wb")  # noqa: SIM115

    def _text(self, frame: Frame) -> str:
        if self.format == "xyz":
            return xyz_frame_text(frame, wrap=self.options.get("wrap", "cell"))
        return lammps_dump_frame_text(frame, triclinic=self.options.get("triclinic"),
                                      wrap=self.options.get("wrap", "cell"),
                                      time=bool(self.options.get("time", False)),
                                      meta=bool(self.options.get("meta", False)))

    def write(self, frame: Frame) -> None:
        if self._fh is None:
            raise ParameterError("writer", str(self.path), "an open TrajectoryWriter", "closed")
        if not isinstance(frame, Frame):
            raise ParameterError("frame", type(frame).__name__, "an md.core.frame.Frame")
        try:
            if self.format == "gsd":
                self._fh.append(_gsd_frame(self._hoomd, frame))
                self._fh.flush()
            else:
                self._fh.write(self._text(frame).encode())
                self.flush()
        except OSError as e:  # a full disk: name the file (a torn last frame is cut on resume)
            raise OSError(e.errno, e.strerror, str(self.path)) from e
        self.frames_written += 1

    def __call__(self, obj, *args, **kwargs) -> None:
        self.calls += 1
        if (self.calls - 1) % self.every:
            return
        self.write(obj if isinstance(obj, Frame) else obj.frame())

    def flush(self) -> None:
        if self._fh is None:
            return
        try:
            self._fh.flush()
            if self.format != "gsd" and self.fsync:
                os.fsync(self._fh.fileno())
        except OSError as e:
            raise OSError(e.errno, e.strerror, str(self.path)) from e

    def close(self) -> None:
        if self._fh is not None:
            fh, self._fh = self._fh, None
            try:
                fh.flush()
                if self.format != "gsd" and self.fsync:
                    os.fsync(fh.fileno())
            except OSError as e:
                raise OSError(e.errno, e.strerror, str(self.path)) from e
            finally:
                try:
                    fh.close()
                except OSError:
                    pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass
