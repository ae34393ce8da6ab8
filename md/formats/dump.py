"""LAMMPS text dumps (``dump custom`` with ``id type x y z vx vy vz``): orthogonal
(``ITEM: BOX BOUNDS pp pp pp``) or triclinic (``ITEM: BOX BOUNDS xy xz yz pp pp pp``, whose first
two columns are LAMMPS's *bounding box* ``xlo_bound = xlo + min(0, xy, xz, xy + xz)`` etc., not the
box itself), with the nine header lines MDAnalysis expects (no ``ITEM: TIME`` unless asked for).
Writing goes through :class:`md.formats.writer.TrajectoryWriter`
(:func:`md.formats.writer.write_lammps_dump`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from md.core.box import wrap_offset
from md.core.frame import Frame
from md.formats.common import (
    DROP_HINT,
    Lines,
    TruncatedFrameWarning,
    bad_file,
    check_finite,
    parse_floats,
    reader_errors,
    rel_close,
    to_cell,
    to_cube,
)
from powdershear import ParameterError, check_choice

__all__ = ["dump_box_bounds", "lammps_dump_frame_text", "iter_lammps_dump", "read_lammps_dump"]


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
    pos = to_cell(frame.positions, L, d) if (wrap == "cell" and triclinic) else frame.positions
    ids = (np.asarray(frame.ids, dtype=np.int64) if frame.ids is not None
           else np.arange(1, frame.N + 1, dtype=np.int64))
    data = np.hstack([pos, frame.velocities]).tolist()
    atoms = "".join(f"{i} {atom_type} %r %r %r %r %r %r\n" % tuple(r)
                    for i, r in zip(ids.tolist(), data, strict=True))
    head = f"ITEM: TIME\n{float(frame.time)!r}\n" if time else ""
    tag = (f" time={float(frame.time)!r} shear_rate={float(frame.shear_rate)!r}" if meta else "")
    return (f"{head}ITEM: TIMESTEP{tag}\n{int(frame.step)}\n"
            f"ITEM: NUMBER OF ATOMS\n{frame.N}\n{box}ITEM: ATOMS id type x y z vx vy vz\n{atoms}")


_NEEDED = ("id", "x", "y", "z")


@reader_errors("a LAMMPS text dump")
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
        raise bad_file(path, None, "an existing LAMMPS dump file") from None
    with fh:
        rd = Lines(fh, path)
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
                raise bad_file(path, t.lineno, f"a complete dump frame (from line {start})",
                           f"file ends inside the frame: truncated ({t.what}; {DROP_HINT})") from None
            yield frame


class _Truncated(Exception):
    def __init__(self, lineno, what):
        super().__init__(what)
        self.lineno, self.what = lineno, what


def _need(rd: Lines, what: str, start: int) -> str:
    line = rd.next()
    if line is None or not line.endswith("\n"):
        raise _Truncated(max(rd.lineno, start), what)
    return line


def _dump_frame(rd: Lines, line: str, start: int, path, shear_rate, dt):
    time = step = n = bounds = tilt = columns = None
    tagged: dict[str, float] = {}
    while True:
        if not line.endswith("\n"):
            raise _Truncated(rd.lineno, "a torn header line")
        if not line.startswith("ITEM:"):
            raise bad_file(path, rd.lineno, "an 'ITEM: ...' line of a LAMMPS dump",
                       f"got {line.strip()[:60]!r}")
        item = line[5:].strip()
        if item == "TIMESTEP" or item.startswith("TIMESTEP "):
            tagged = _timestep_tags(item, path, rd.lineno)
            s = _need(rd, "TIMESTEP value", start)
            try:
                step = int(s)
            except ValueError:
                raise bad_file(path, rd.lineno, "an integer timestep", repr(s.strip())) from None
        elif item == "TIME":
            s = _need(rd, "TIME value", start)
            try:
                time = float(s)
            except ValueError:
                raise bad_file(path, rd.lineno, "a number (time)", repr(s.strip())) from None
        elif item == "UNITS":
            u = _need(rd, "UNITS value", start).strip()
            if u != "lj":
                raise bad_file(path, rd.lineno, "units lj", f"got {u!r}")
        elif item == "NUMBER OF ATOMS":
            s = _need(rd, "atom count", start)
            try:
                n = int(s)
                if n < 0:
                    raise ValueError
            except ValueError:
                raise bad_file(path, rd.lineno, "a non-negative atom count", repr(s.strip())) from None
        elif item.startswith("BOX BOUNDS"):
            flags = item.split()[2:]
            tri = flags[:3] == ["xy", "xz", "yz"]
            if tri:
                flags = flags[3:]
            if flags != ["pp", "pp", "pp"]:
                raise bad_file(path, rd.lineno, "periodic boundaries 'pp pp pp'", f"got {item!r}")
            rows = []
            for _ in range(3):
                s = _need(rd, "BOX BOUNDS rows", start)
                try:
                    r = [float(t) for t in s.split()]
                    if len(r) != (3 if tri else 2):
                        raise ValueError
                except ValueError:
                    raise bad_file(path, rd.lineno, f"{3 if tri else 2} numbers per BOX BOUNDS row",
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
            raise bad_file(path, rd.lineno, "a known dump item (TIME, TIMESTEP, UNITS, NUMBER OF "
                       "ATOMS, BOX BOUNDS, ATOMS)", f"got {line.strip()[:60]!r}")
        line = _need(rd, "the rest of the frame header", start)
    atoms_line = rd.lineno
    for name, val in (("TIMESTEP", step), ("NUMBER OF ATOMS", n), ("BOX BOUNDS", bounds)):
        if val is None:
            raise bad_file(path, atoms_line, f"an 'ITEM: {name}' before 'ITEM: ATOMS' (frame from "
                       f"line {start})")
    pos_cols = ("x", "y", "z") if "x" in columns else ("xs", "ys", "zs")
    for c in ("id",) + pos_cols:
        if c not in columns:
            raise bad_file(path, atoms_line, "ATOMS columns with id and x y z (or xs ys zs)",
                       f"got {' '.join(columns)!r}")
    has_v = all(c in columns for c in ("vx", "vy", "vz"))
    want = [columns.index(c) for c in ("id",) + pos_cols]
    if has_v:
        want += [columns.index(c) for c in ("vx", "vy", "vz")]
    lines, complete = rd.take(n)
    if not complete or len(lines) < n:
        raise _Truncated(max(rd.lineno, atoms_line), f"{len(lines)} of {n} atom lines")
    data = (parse_floats(lines, len(columns), want, path, atoms_line + 1, "atom lines") if n
            else np.zeros((0, len(want))))
    check_finite(data, path, atoms_line + 1, "atom lines")
    (xlo, xhi), (ylo, yhi), (zlo, zhi) = bounds
    L = xhi - xlo
    xy, xz, yz = tilt
    if not (L > 0 and rel_close(yhi - ylo, L) and rel_close(zhi - zlo, L)
            and abs(xy) <= 1e-12 * L and abs(xz) <= 1e-12 * L):
        raise bad_file(path, box_line, "a cubic box with only a yz tilt (Lees-Edwards)",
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
    frame = Frame(pos[order], vel[order], L, shear_offset=wrap_offset(yz, L),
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
                raise bad_file(path, lineno, f"a number after {key}=", repr(value)) from None
            if not math.isfinite(out[key]):
                raise bad_file(path, lineno, f"a finite number after {key}=", repr(value))
    return out


def read_lammps_dump(path, shear_rate: float | None = None, drop_truncated: bool = False,
                     dt: float | None = None) -> list[Frame]:
    """All frames of a LAMMPS text dump (see :func:`iter_lammps_dump`)."""
    return list(iter_lammps_dump(path, shear_rate=shear_rate, drop_truncated=drop_truncated,
                                 dt=dt))
