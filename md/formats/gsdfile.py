"""HOOMD's GSD (the optional package ``gsd``): HOOMD's centred box with tilt factors,
single precision, as the HOOMD schema prescribes; our box length, offset, shear rate, time and
ids ride along in the frame's log. Writing goes through
:class:`md.formats.writer.TrajectoryWriter` (:func:`md.formats.writer.write_gsd`).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from md.core.frame import Frame
from md.formats.common import bad_file, in_cell, reader_errors, rel_close, to_cube
from md.formats.xyz import XYZ_TYPE
from powdershear import ParameterError

__all__ = ["have_gsd", "gsd_module", "gsd_positions", "gsd_frame", "iter_gsd"]


def have_gsd() -> bool:
    try:
        import gsd.hoomd  # noqa: F401
    except ImportError:
        return False
    return True


def gsd_module():
    try:
        import gsd.hoomd
    except ImportError:
        raise ParameterError("format", "gsd", "xyz or lammps-dump",
                             "the optional package 'gsd' is not installed (pip install gsd)") from None
    return gsd.hoomd


def gsd_positions(frame: Frame) -> tuple[np.ndarray, list[float]]:
    """float32 positions inside HOOMD's box (centred on 0, tilt yz = delta / L) and the box.

    The wrap is done in double precision against the float32 box that is stored; a particle
    that single-precision rounding leaves on or outside a face is moved one float32 ulp in.
    """
    L32 = np.float32(frame.box_length)
    t32 = np.float32(float(frame.shear_offset) / float(frame.box_length))
    L, t = float(L32), float(t32)
    r = in_cell(frame.positions * (L / float(frame.box_length)), L, t * L, centred=True)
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


def gsd_frame(hoomd, frame: Frame):
    L, d = float(frame.box_length), float(frame.shear_offset)
    f = hoomd.Frame()
    f.configuration.step = int(frame.step)
    f.configuration.dimensions = 3
    # HOOMD's box: centred on 0, dimensionless tilts, a3 = (xz Lz, yz Lz, Lz)
    pos, f.configuration.box = gsd_positions(frame)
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


@reader_errors("a GSD file")
def iter_gsd(path) -> Iterator[Frame]:
    """Stream a GSD file written by :func:`write_gsd` (or by HOOMD with a yz-tilted cube)."""
    hoomd = gsd_module()
    path = Path(path)
    if not path.exists():
        raise bad_file(path, None, "an existing GSD file")
    try:
        traj = hoomd.open(str(path), mode="r")
    except (RuntimeError, OSError, ValueError) as e:
        raise bad_file(path, None, "a GSD file", f"cannot open: {e}") from None
    with traj:
        for k in range(len(traj)):
            g = traj[k]
            Lx, Ly, Lz, xy, xz, yz = (float(x) for x in g.configuration.box)
            if not (rel_close(Lx, Ly, 1e-6) and rel_close(Lx, Lz, 1e-6) and xy == 0 and xz == 0):
                raise bad_file(path, None, "a cubic box with only a yz tilt",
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
