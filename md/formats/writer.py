"""Writing trajectories: :class:`TrajectoryWriter` (open once, ``write(frame)``, or call
it as an observer with a frame or anything that has ``.frame()``; ``flush()``, ``close()``) and
the one-call writers of each format. Each frame goes to the file in one ``write`` followed by
flush and fsync, so after a crash at most the last frame is incomplete; the readers detect an
incomplete last frame and raise, or drop it when asked (``drop_truncated=True``); appending to a
file with a torn tail first cuts the tail off.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterable
from pathlib import Path

from md.core.frame import Frame
from md.formats.common import TruncatedFrameWarning, guess_format
from md.formats.dump import lammps_dump_frame_text
from md.formats.gsdfile import gsd_frame, gsd_module
from md.formats.trajectory import complete_text_length
from md.formats.xyz import xyz_frame_text
from powdershear import ParameterError, check_int

__all__ = ["TrajectoryWriter", "write_xyz", "write_lammps_dump", "write_gsd"]


class TrajectoryWriter:
    """An appending trajectory writer, usable as a run-loop observer.

    ``TrajectoryWriter(path, fmt=None, append=False, every=1, fsync=True, **options)`` opens
    the file once; ``write(frame)`` adds one frame, which reaches the disk complete (one write,
    flush, fsync) before ``write`` returns; ``flush()`` and ``close()`` as usual; a context
    manager. Calling the writer, ``w(obj)``, writes ``obj`` if it is a Frame or ``obj.frame()``
    otherwise, on every ``every``-th call. With ``append=True`` an incomplete last frame left
    by a crash is cut off first. Options: ``wrap`` (xyz, dump), ``triclinic``, ``time`` and
    ``meta`` (dump: :func:`md.formats.dump.lammps_dump_frame_text`).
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
            hoomd = gsd_module()
            self._hoomd = hoomd
            mode = "a" if append and self.path.exists() else "w"
            self._fh = hoomd.open(str(self.path), mode=mode)
            return
        if append and self.path.exists():
            good = complete_text_length(self.path, self.format)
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
                self._fh.append(gsd_frame(self._hoomd, frame))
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


def write_gsd(path, frames: Frame | Iterable[Frame], append: bool = False) -> Path:
    """Write frames to HOOMD's GSD (positions and velocities in single precision)."""
    with TrajectoryWriter(path, fmt="gsd", append=append) as w:
        for f in [frames] if isinstance(frames, Frame) else frames:
            w.write(f)
    return Path(path)
