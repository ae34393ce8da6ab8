"""The same scene in LAMMPS: a runner and a benchmark; the deck and the data file it runs are
written by :mod:`md.formats.lammps_input`.

The paper's model (Sec. II A, Eqs. (LJ) and (dashpot)) maps onto stock LAMMPS styles:

* LJ truncated, not shifted, at r_c = 3 sigma: ``pair_style lj/cut 3.0`` (``pair_modify shift
  no`` and no tail correction are LAMMPS's defaults; the deck says so explicitly).
* the dashpot -zeta Theta(sigma - r)(v_ij . r_hat) r_hat: ``pair_style dpd/ext/tstat`` with
  Tstart = Tstop = 0 (so the random force sigma_a = sqrt(2 k_B T gamma_a) vanishes),
  ``pair_coeff * * dpd/ext/tstat zeta 0 0 0 1.0``, i.e. gamma_parallel = zeta, gamma_perp = 0,
  exponents s_parallel = s_perp = 0 and cutoff sigma. LAMMPS's dissipative force is
  -gamma_par w_par(r)^2 (r_hat . v_ij) r_hat with w_par = (1 - r/r_c)^s_par; at s = 0 the
  weight is (1 - r/r_c)^0 = 1 inside the cutoff (C's ``pow(x, 0) = 1``), so w^2 = 1 and the
  force is exactly the paper's dashpot for r < sigma (Theta(0) = 0 matches LAMMPS's strict
  ``rsq < cutsq``). ``comm_modify vel yes`` gives ghost atoms velocities; with ``fix deform
  ... remap v`` a ghost across the z boundary carries the velocity offset gamma-dot L e_y.
* Lees-Edwards with Newtonian dynamics: a triclinic box with yz tilt = shear_offset,
  ``fix deform 1 yz erate gamma-dot remap v flip yes`` (tilt(t) = tilt0 + gamma-dot L t) and
  ``fix nve`` (velocity Verlet; the dashpot sees the half-step velocities).

Observables are computed in the deck with our conventions (see docs/lammps.md): peculiar
temperature T = sum m |v - gamma-dot z e_y|^2 / (3 N) with z measured from the box centre (LAMMPS's
``compute temp/deform`` measures the streaming velocity from the box's lower z face, i.e. it is
off by gamma-dot L / 2 along y for our centred profile, so the deck does not use it), potential
energy per particle, and the pressure tensor split into kinetic (peculiar), LJ-virial and
dashpot-virial parts; the shear stress is -P_yz.

``import_lammps()`` preloads the ``mpich`` wheel's ``libmpi.so.12`` with ctypes, so the pip
``lammps`` wheel imports without LD_LIBRARY_PATH.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from md.core.box import wrap_offset
from md.core.frame import Frame
from md.core.omp import set_wait_policy
from md.formats.common import to_cube
from md.formats.lammps_input import THERMO_COLUMNS, write_lammps_deck
from md.scene import MDScene
from powdershear import (
    ParameterError,
    check_int,
)

__all__ = [
    "lammps_available",
    "import_lammps",
    "run_lammps",
    "run_lammps_deck",
    "LammpsRun",
    "lammps_bench",
    "parse_log",
]

# --------------------------------------------------------------------------------------------
# importing the wheel
# --------------------------------------------------------------------------------------------
def _libmpi_candidates() -> list[str]:
    roots = {sys.prefix, sys.base_prefix, os.path.dirname(os.path.dirname(sys.executable))}
    out = []
    for root in roots:
        for pat in ("lib/libmpi.so.12", "lib/libmpi.so", "lib/python*/site-packages/mpich*/lib*/libmpi.so*"):
            out += sorted(glob.glob(os.path.join(root, pat)))
    return out


_LAMMPS_ERR: str | None = None
_PRELOADED: list[str] = []


def _preload_libmpi() -> None:
    """Load libmpi.so.12 globally unless the dynamic loader already finds it."""
    if _PRELOADED:
        return
    try:
        ctypes.CDLL("libmpi.so.12", mode=ctypes.RTLD_GLOBAL)
        _PRELOADED.append("libmpi.so.12 (system path)")
        return
    except OSError:
        pass
    for lib in _libmpi_candidates():
        try:
            ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)
            _PRELOADED.append(lib)
            return
        except OSError:
            continue


def import_lammps():
    """Import the ``lammps`` Python module, preloading the mpich wheel's libmpi first.

    The pip wheel's liblammps.so needs libmpi.so.12, which the ``mpich`` wheel installs into
    ``<prefix>/lib``; that folder is not on the loader's path, and the module loads the library
    only when an instance is made, so the preload happens here, before any instance.
    """
    global _LAMMPS_ERR
    # the wheel's own libgomp waits as ours does (md/core/omp.py: a bounded spin unless
    # OMP_WAIT_POLICY is set), so that the bench times both engines under one policy
    set_wait_policy()
    _preload_libmpi()
    try:
        import lammps

        return lammps
    except (ImportError, OSError) as e:
        _LAMMPS_ERR = str(e)
    raise ParameterError("lammps", "not importable", "the optional wheels: pip install lammps mpich",
                         _LAMMPS_ERR or "")


def lammps_available() -> bool:
    """True if the wheel imports and an instance can be made (libmpi found)."""
    try:
        mod = import_lammps()
        lmp = mod.lammps(cmdargs=["-screen", "none", "-log", "none", "-nocite"])
        lmp.close()
    except (ParameterError, OSError, Exception):
        return False
    return True


# --------------------------------------------------------------------------------------------
# log parsing
# --------------------------------------------------------------------------------------------
_LOOP = re.compile(r"Loop time of ([\d.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")
_NB = re.compile(r"Neighbor list builds\s*=\s*(\d+)")
_DANGER = re.compile(r"Dangerous builds\s*=\s*(\d+)")


def _is_number(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def parse_log(text: str) -> list[dict]:
    """The thermo blocks of a LAMMPS log: per run, columns (arrays), loop time, builds."""
    runs, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        ln = lines[i].split()
        if "Step" in ln and not any(_is_number(t) for t in ln):
            cols = ln
            rows = []
            i += 1
            while i < len(lines) and not lines[i].startswith("Loop time"):
                parts = lines[i].split()
                if len(parts) == len(cols):
                    try:
                        rows.append([float(x) for x in parts])
                    except ValueError:
                        pass
                i += 1
            run = {"columns": cols, "data": np.array(rows).reshape(-1, len(cols))}
            if i < len(lines):
                m = _LOOP.search(lines[i])
                if m:
                    run.update(loop_seconds=float(m.group(1)), procs=int(m.group(2)),
                               steps=int(m.group(3)), atoms=int(m.group(4)))
            rest = "\n".join(lines[i:i + 80])
            m = _NB.search(rest)
            if m:
                run["neighbor_builds"] = int(m.group(1))
            m = _DANGER.search(rest)
            if m:
                run["dangerous_builds"] = int(m.group(1))
            runs.append(run)
        i += 1
    return runs


# --------------------------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------------------------
@dataclass
class LammpsRun:
    """What :func:`run_lammps` returns: the thermo series and the final Frame."""

    thermo: dict
    frame: Frame
    seconds: float
    loop_seconds: float
    neighbor_builds: int
    dangerous_builds: int
    steps: int
    threads: int
    skin: float
    log: str
    workdir: str
    extra: dict = field(default_factory=dict)

    @property
    def atom_steps_per_s(self) -> float:
        return self.frame.N * self.steps / self.loop_seconds if self.loop_seconds > 0 else math.nan


def _frame_from_lammps(lmp, shear_rate: float, time_: float, steps: int, ran: bool) -> Frame:
    boxlo, boxhi, xy, yz, xz, _periodic, _ = lmp.extract_box()
    L = boxhi[0] - boxlo[0]
    n = lmp.get_natoms()
    x = np.array(lmp.numpy.extract_atom("x")[:n], dtype=np.float64)
    v = np.array(lmp.numpy.extract_atom("v")[:n], dtype=np.float64)
    ids = np.array(lmp.numpy.extract_atom("id")[:n], dtype=np.int64)
    order = np.argsort(ids)
    x = x[order] - (np.array(boxlo) + 0.5 * L)
    # the atoms belong to the offset their last forces saw: one step behind the box's tilt,
    # which fix deform has already advanced at the end of the last step
    d = yz - (shear_rate * L * float(lmp.extract_global("dt")) if ran else 0.0)
    pos, vel = to_cube(x, v[order], L, d, shear_rate)
    return Frame(pos, vel, L, shear_offset=wrap_offset(d, L), shear_rate=shear_rate,
                 time=time_, step=steps, ids=ids[order])


def _by_id(lmp, name: str) -> np.ndarray:
    n = lmp.get_natoms()
    ids = np.array(lmp.numpy.extract_atom("id")[:n], dtype=np.int64)
    out = np.empty((n, 3))
    out[ids - 1] = lmp.numpy.extract_atom(name)[:n]
    return out


def _set_velocities(lmp, v_by_id: np.ndarray) -> None:
    n = lmp.get_natoms()
    ids = np.array(lmp.numpy.extract_atom("id")[:n], dtype=np.int64)
    lmp.numpy.extract_atom("v")[:n] = v_by_id[ids - 1]


# 'run 0' alone gives fix deform a zero rate (its erate rate is (stop - start) / (end - begin)),
# so the set-up ghosts would lack the velocity offset gamma-dot L; a one-step window fixes it
_RUN0 = "run 0 start 0 stop 1 post no"


def _run_exact_start(lmp, deck: str, scene: MDScene, frame: Frame, tol: float = 1e-12,
                     max_iter: int = 20) -> None:
    """Run a clock_shift=False deck so that step 1 already sees delta(t_1) (see run_lammps).

    ``tol`` is relative to the largest speed: with LAMMPS's OpenMP force sums the fixed point
    stalls at a few 1e-14 at N = 10^4 (summation order), so 1e-15 never converged there."""
    lines = deck.rstrip("\n").split("\n")
    cut = next(i for i, ln in enumerate(lines) if ln.startswith("dump ") or ln.startswith("run "))
    lmp.commands_string("\n".join(lines[:cut]))
    lmp.command(_RUN0)
    f_true = _by_id(lmp, "f")
    L, dt = scene.box_length, scene.dt
    d1 = wrap_offset(frame.shear_offset + scene.shear_rate * L * dt, L)
    lmp.command(f"change_box all yz final {d1!r} units box")
    v0 = np.asarray(frame.velocities, dtype=np.float64)
    v = v0.copy()
    scale = 1.0 + float(np.abs(v0).max(initial=0.0))
    for _ in range(max_iter):
        _set_velocities(lmp, v)
        lmp.command(_RUN0)
        v_new = v0 + 0.5 * dt * (f_true - _by_id(lmp, "f"))
        change = float(np.abs(v_new - v).max(initial=0.0))
        v = v_new
        if change <= tol * scale:
            break
    else:
        raise ParameterError("frame", "start state", "a state whose dashpot forces converge",
                             f"start adjustment did not converge ({change:.3g})")
    _set_velocities(lmp, v)
    tail = lines[cut:]
    for i, ln in enumerate(tail):
        if ln.startswith("dump_modify     traj"):
            tail.insert(i + 1, "dump_modify     traj delay 1")  # no frame of the adjusted state
            break
    lmp.commands_string("\n".join(tail))


def run_lammps(scene: MDScene, frame: Frame | None = None, steps: int | None = None,
               threads: int = 2, seed: int = 0, thermo_every: int = 10, skin: float | None = None,
               workdir=None, dump_every: int = 0, keep: bool = False,
               exact_start: bool = True) -> LammpsRun:
    """Run the scene's deck in the ``lammps`` Python module and return series and final Frame.

    ``scene`` may also be the path of an existing deck (e.g. from ``export-lammps``): then
    :func:`run_lammps_deck` runs it as it is.

    ``frame`` is the start configuration (written as a data file; the run starts under shear
    at once); without it the deck does its own set-up (random placement, WCA equilibration).
    ``threads`` OpenMP threads (``-sf omp -pk omp threads``). The thermo series has the keys of
    :data:`THERMO_COLUMNS` (time counted from the start frame's time). ``workdir`` keeps the
    deck, data file and log (default: a temporary folder, removed unless ``keep``).

    ``exact_start`` (a sheared run from ``frame``): fix deform moves the box at the end of a
    step, so in a plain deck the set-up forces and the forces of step 1 share one box. Here the
    set-up forces F(0) are computed at the frame's offset delta0 (``run 0``), the box is moved to
    delta(t_1) (``change_box``), and the start velocities are adjusted to
    v0' = v0 + dt/2 (F(0) - F'(0)), where F'(0) is LAMMPS's set-up force in the moved box (a
    fixed-point iteration, the dashpot depends on v0'), so that LAMMPS's first half-kick is
    exactly v0 + dt/2 F(0) and every step n sees delta(t_n). The first thermo row is the true
    start state. With ``exact_start=False`` the exported deck runs as it is (its clock shift;
    step 1 sees delta0).
    """
    if isinstance(scene, (str, os.PathLike)):
        return run_lammps_deck(scene, threads=threads)
    lammps_mod = import_lammps()
    threads = check_int("threads", threads, lo=1, hi=256)
    steps = scene.steps if steps is None else check_int("steps", steps, lo=0)
    if frame is not None:
        if not _rel(frame.box_length, scene.box_length):
            raise ParameterError("frame", f"box length {frame.box_length:g}",
                                 f"the scene's box length {scene.box_length:g} (N / n*)^(1/3)")
        if frame.N != scene.N:
            raise ParameterError("frame", f"N = {frame.N}", f"the scene's N = {scene.N}")
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="md-lammps-")
        wd = Path(tmp.name)
    else:
        wd = Path(workdir)
        wd.mkdir(parents=True, exist_ok=True)
    exact = bool(exact_start and frame is not None and scene.shear_rate != 0.0)
    try:
        paths = write_lammps_deck(scene, seed, wd / "deck.in", frame=frame, steps=steps,
                                  data_file=str(wd / "start.data") if frame is not None else None,
                                  thermo_every=thermo_every,
                                  skin=skin, dump_every=dump_every,
                                  dump_file=str(wd / "traj.lammpstrj"), clock_shift=not exact)
        log = wd / "log.lammps"
        args = ["-screen", "none", "-log", str(log), "-nocite"]
        args += ["-sf", "omp", "-pk", "omp", str(threads)]
        t0 = time.perf_counter()
        lmp = lammps_mod.lammps(cmdargs=args)
        try:
            if exact:
                _run_exact_start(lmp, paths["deck"].read_text(), scene, frame)
            else:
                lmp.file(str(paths["deck"]))
        except Exception as e:  # LAMMPS raises a plain Exception with its error text
            lmp.close()
            if isinstance(e, ParameterError):
                raise
            raise ParameterError("lammps", "deck", "a deck LAMMPS accepts", str(e)[:300]) from None
        seconds = time.perf_counter() - t0
        start_time = frame.time if frame is not None else 0.0
        final = _frame_from_lammps(lmp, scene.shear_rate, start_time + steps * scene.dt,
                                   (frame.step if frame is not None else 0) + steps, steps > 0)
        lmp.close()
        if frame is not None and frame.ids is not None:
            final.ids = np.asarray(frame.ids)[final.ids - 1]
        text = log.read_text()
        runs = parse_log(text)
        last = runs[-1]
        cols = [c.lower() for c in last["columns"]]
        data = last["data"].copy()
        if exact and len(runs) > 1 and len(runs[0]["data"]):
            data[0] = runs[0]["data"][0]  # the true start state (before the adjustment)
        thermo = {}
        for key, kw in THERMO_COLUMNS.items():
            thermo[key] = data[:, cols.index(kw.lower())] if kw.lower() in cols else None
        thermo["step"] = thermo["step"].astype(np.int64)
        if scene.shear_rate != 0.0 and thermo["shear_offset"] is not None:
            # the box tilt printed after a step is already the next step's offset
            # (fix deform acts at the end of the step); report the offset the atoms saw
            L = scene.box_length
            first = thermo["step"] == thermo["step"][0]
            d = thermo["shear_offset"] - np.where(first, 0.0, scene.shear_rate * L * scene.dt)
            thermo["shear_offset"] = d - L * np.floor(d / L + 0.5)
        if scene.shear_rate != 0.0 and not exact:
            thermo["step"] = thermo["step"] - 1  # the deck's clock starts at 1 (see lammps_deck)
        if frame is not None:
            thermo["step"] = thermo["step"] + frame.step
        return LammpsRun(thermo=thermo, frame=final, seconds=seconds,
                         loop_seconds=last.get("loop_seconds", math.nan),
                         neighbor_builds=last.get("neighbor_builds", -1),
                         dangerous_builds=last.get("dangerous_builds", -1), steps=steps,
                         threads=threads, skin=scene.skin if skin is None else skin, log=text,
                         workdir=str(wd), extra={"runs": len(runs)})
    finally:
        if tmp is not None and not keep:
            tmp.cleanup()


def run_lammps_deck(path, threads: int = 2, shear_rate: float | None = None) -> LammpsRun:
    """Run an existing deck file (in its own folder, so relative file names work).

    The thermo series has every column of the last run's thermo block (lower-case names, plus
    the keys of :data:`THERMO_COLUMNS` where the deck is one of ours). The shear rate for the
    final Frame comes from the deck's ``variable gdot equal ...`` line unless given.
    """
    lammps_mod = import_lammps()
    threads = check_int("threads", threads, lo=1, hi=256)
    deck = Path(path).resolve()
    if not deck.is_file():
        raise ParameterError("deck", str(path), "an existing LAMMPS input file")
    text = deck.read_text()
    if shear_rate is None:
        m = re.search(r"^variable\s+gdot\s+equal\s+(\S+)", text, re.M)
        shear_rate = float(m.group(1)) if m else 0.0
    log = deck.parent / "log.lammps"
    cwd = os.getcwd()
    os.chdir(deck.parent)
    t0 = time.perf_counter()
    try:
        lmp = lammps_mod.lammps(cmdargs=["-screen", "none", "-log", str(log), "-nocite",
                                         "-sf", "omp", "-pk", "omp", str(threads)])
        try:
            lmp.file(str(deck))
        except Exception as e:
            lmp.close()
            raise ParameterError("deck", str(path), "a deck LAMMPS accepts", str(e)[:300]) from None
        seconds = time.perf_counter() - t0
        nstep = int(lmp.extract_global("ntimestep"))
        dt = float(lmp.extract_global("dt"))
        final = _frame_from_lammps(lmp, shear_rate, nstep * dt, nstep, nstep > 0)
        lmp.close()
    finally:
        os.chdir(cwd)
    logtext = log.read_text()
    runs = parse_log(logtext)
    last = runs[-1] if runs else {"columns": [], "data": np.zeros((0, 0))}
    cols = [c.lower() for c in last["columns"]]
    thermo = {c: last["data"][:, i] for i, c in enumerate(cols)}
    for key, kw in THERMO_COLUMNS.items():
        if kw.lower() in cols:
            thermo[key] = thermo[kw.lower()]
    return LammpsRun(thermo=thermo, frame=final, seconds=seconds,
                     loop_seconds=last.get("loop_seconds", math.nan),
                     neighbor_builds=last.get("neighbor_builds", -1),
                     dangerous_builds=last.get("dangerous_builds", -1),
                     steps=last.get("steps", 0), threads=threads, skin=math.nan, log=logtext,
                     workdir=str(deck.parent), extra={"runs": len(runs), "deck": str(deck)})


def _rel(a, b, tol=1e-9):
    return abs(a - b) <= tol * max(abs(a), abs(b))


def lammps_bench(scene: MDScene, steps: int = 2000, threads: int = 2, skin=None, seed: int = 0,
                 frame: Frame | None = None, equilibration_time: float = 5.0) -> dict:
    """LAMMPS speed on ``scene`` for ``steps`` sheared steps, at its fastest skin.

    ``skin`` a number, a sequence to try, or None for (0.5, 0.8, 1.0, 1.3). Without ``frame``
    a start state is made once by LAMMPS itself (random placement and ``equilibration_time``
    of WCA, shortened from the paper's 100 t0: the speed after shear onset hardly depends on
    it) and reused for every skin. Returns the fastest skin's atom_steps_per_s,
    neighbor_builds, skin, seconds, and a row per skin tried. Skins whose runs had "dangerous"
    neighbour builds (LAMMPS's sign that a pair may have been missed) are not eligible.
    """
    import dataclasses

    skins = (0.5, 0.8, 1.0, 1.3) if skin is None else (
        [float(skin)] if np.isscalar(skin) else [float(s) for s in skin])
    if frame is None:
        prep = dataclasses.replace(scene, equilibration_time=float(equilibration_time))
        start = run_lammps(prep, None, steps=0, threads=threads, seed=seed, thermo_every=1000)
        frame = start.frame
    rows = []
    for s in skins:
        r = run_lammps(scene, frame, steps=steps, threads=threads, seed=seed,
                       thermo_every=max(steps, 1), skin=s)
        rows.append(dict(skin=s, atom_steps_per_s=r.atom_steps_per_s, seconds=r.loop_seconds,
                         neighbor_builds=r.neighbor_builds, dangerous_builds=r.dangerous_builds,
                         steps_per_build=steps / max(r.neighbor_builds, 1)))
    # a skin with "dangerous" builds may have missed pairs: its speed does not count
    safe = [r for r in rows if r["dangerous_builds"] == 0] or rows
    best = max(safe, key=lambda r: r["atom_steps_per_s"])
    return dict(best, N=frame.N, steps=steps, threads=threads, rows=rows, code="lammps",
                lammps_version=_lammps_version())


def _lammps_version() -> int | None:
    try:
        mod = import_lammps()
        lmp = mod.lammps(cmdargs=["-screen", "none", "-log", "none"])
        v = lmp.version()
        lmp.close()
        return v
    except Exception:
        return None
