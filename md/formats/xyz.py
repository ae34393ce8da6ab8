"""Extended XYZ that OVITO and ASE read: ``Lattice="L 0 0 0 L 0 0 0 delta L"``, ``Origin``,
``Properties=species:S:1:pos:R:3:velo:R:3`` (species ``Ar``, the type's name in ``type_name``)
and ``Time``, ``Step``, ``shear_offset``, ``shear_rate`` in the comment line; by default the
cell's corner is the origin and every particle lies inside the tilted cell (docs/formats.md).
Writing goes through :class:`md.formats.writer.TrajectoryWriter` (:func:`md.formats.writer.write_xyz`).
"""

from __future__ import annotations

import os
import re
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
    in_cell,
    parse_floats,
    reader_errors,
    rel_close,
    to_cube,
)
from powdershear import check_choice

__all__ = ["XYZ_SPECIES", "XYZ_TYPE", "xyz_frame_text", "iter_xyz", "read_xyz"]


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
        pos = in_cell(frame.positions, L, d) + 0.5 * L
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


def _parse_properties(spec: str, path, lineno) -> tuple[list[tuple[str, str, int]], int]:
    parts = spec.split(":")
    if len(parts) % 3:
        raise bad_file(path, lineno, "Properties=name:type:count:...", f"got {spec!r}")
    props, ncol = [], 0
    for i in range(0, len(parts), 3):
        name, kind, cnt = parts[i], parts[i + 1].upper(), parts[i + 2]
        if kind not in ("S", "R", "I", "L") or not cnt.isdigit():
            raise bad_file(path, lineno, "Properties=name:type:count:...", f"got {spec!r}")
        props.append((name, kind, int(cnt)))
        ncol += int(cnt)
    return props, ncol


def _parse_xyz_comment(text: str, path, lineno) -> dict:
    kv = {}
    for m in _KV.finditer(text):
        kv[m.group(1)] = m.group(3) if m.group(3) is not None else m.group(2)
    return kv


@reader_errors("an extended XYZ file")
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
        raise bad_file(path, None, "an existing extended XYZ file") from None
    with fh:
        rd = Lines(fh, path)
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
                raise bad_file(path, start, "a complete frame", "file ends inside the frame: "
                           f"truncated ({DROP_HINT})")
            try:
                n = int(first.split()[0])
                if n < 0 or len(first.split()) != 1:
                    raise ValueError
            except ValueError:
                raise bad_file(path, start, "an atom count (a non-negative integer) opening a frame",
                           f"got {first.strip()[:60]!r}") from None
            header = rd.next()
            lines, complete = rd.take(n) if header is not None else ([], False)
            if header is None or not header.endswith("\n") or not complete:
                if drop_truncated:
                    warnings.warn(f"{path}: incomplete last frame from line {start} dropped",
                                  TruncatedFrameWarning, stacklevel=2)
                    return
                raise bad_file(path, rd.lineno if rd.lineno >= start else start,
                           f"a complete frame of {n} atoms (from line {start})",
                           f"file ends inside the frame: truncated ({DROP_HINT})")
            kv = _parse_xyz_comment(header, path, start + 1)
            yield _xyz_frame(kv, lines, n, path, start, shear_rate)


def _xyz_frame(kv: dict, lines: list[str], n: int, path, start: int, shear_rate) -> Frame:
    hl = start + 1
    if "Lattice" not in kv:
        raise bad_file(path, hl, 'a comment line with Lattice="ax ay az bx by bz cx cy cz"')
    try:
        lat = np.array(kv["Lattice"].split(), dtype=np.float64)
        if lat.shape != (9,):
            raise ValueError
    except ValueError:
        raise bad_file(path, hl, "Lattice with 9 numbers", f"got {kv['Lattice']!r}") from None
    a, b, c = lat[0:3], lat[3:6], lat[6:9]
    L = float(a[0])
    if not (L > 0 and rel_close(b[1], L) and rel_close(c[2], L)
            and max(abs(a[1]), abs(a[2]), abs(b[0]), abs(b[2]), abs(c[0])) <= 1e-9 * L):
        raise bad_file(path, hl, "a cubic Lees-Edwards cell a=(L,0,0) b=(0,L,0) c=(0,delta,L)",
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
        raise bad_file(path, hl, "numbers for shear_offset, shear_rate, Time, Step, Origin",
                   header_excerpt(kv)) from None
    props, ncol = _parse_properties(kv.get("Properties", "species:S:1:pos:R:3"), path, hl)
    col, cols = 0, {}
    for name, kind, cnt in props:
        cols[name.lower()] = (col, kind, cnt)
        col += cnt
    if "pos" not in cols or cols["pos"][2] != 3:
        raise bad_file(path, hl, "Properties with pos:R:3", f"got {kv.get('Properties')!r}")
    vkey = next((k for k in ("velo", "vel", "velocities") if k in cols), None)
    want = list(range(cols["pos"][0], cols["pos"][0] + 3))
    if vkey is not None:
        want += list(range(cols[vkey][0], cols[vkey][0] + 3))
    if "id" in cols:
        want.append(cols["id"][0])
    data = parse_floats(lines, ncol, want, path, start + 2, "atom lines") if n else np.zeros((0, len(want)))
    check_finite(data, path, start + 2, "atom lines")
    pos = data[:, 0:3] - (origin + 0.5 * L)  # cell [origin, origin + L) -> cube (exact if origin = -L/2)
    vel = data[:, 3:6] if vkey is not None else np.zeros_like(pos)
    pos, vel = to_cube(pos, vel, L, delta, gdot)
    ids = data[:, -1].astype(np.int64) if "id" in cols else None
    extra = {} if vkey is not None else {"velocities_missing": True}
    return Frame(pos, vel, L, shear_offset=wrap_offset(delta, L), shear_rate=gdot, time=time,
                 step=step, ids=ids, extra=extra)


def header_excerpt(kv: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in kv.items() if k != "Properties")[:80]


def read_xyz(path, drop_truncated: bool = False, shear_rate: float | None = None) -> list[Frame]:
    """All frames of an extended-XYZ file (see :func:`iter_xyz`)."""
    return list(iter_xyz(path, drop_truncated=drop_truncated, shear_rate=shear_rate))
