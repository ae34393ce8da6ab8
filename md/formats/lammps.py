"""The same scene in LAMMPS: input deck and data file export, a runner and a benchmark.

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

from md.core.frame import Frame
from md.core.omp import set_wait_policy
from md.formats.io import _to_cell, _wrap_offset, to_cube
from md.scene import MDScene
from powdershear import (
    ParameterError,
    atomic_write_text,
    check_int,
    check_real,
    check_seed,
    toolkit_version,
)

__all__ = [
    "THERMO_COLUMNS",
    "lammps_available",
    "import_lammps",
    "write_lammps_data",
    "lammps_deck",
    "write_lammps_deck",
    "run_lammps",
    "run_lammps_deck",
    "LammpsRun",
    "lammps_bench",
    "parse_log",
]

#: Thermo columns of every deck (name in the result -> LAMMPS thermo keyword or variable).
THERMO_COLUMNS = {
    "step": "step",
    "time": "v_t_since",
    "temperature": "v_T_pec",
    "potential_energy_per_particle": "v_pe_pp",
    "shear_stress": "v_shear_stress",
    "P_yz": "v_P_yz",
    "P_yz_kinetic": "v_Pk_yz",
    "P_yz_lj": "v_Plj_yz",
    "P_yz_dashpot": "v_Pd_yz",
    "P_xx": "v_P_xx",
    "P_yy": "v_P_yy",
    "P_zz": "v_P_zz",
    "shear_offset": "yz",
}

_WCA_CUT = 2.0 ** (1.0 / 6.0)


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
# data file and deck
# --------------------------------------------------------------------------------------------
def write_lammps_data(frame: Frame, path, triclinic: bool | None = None) -> Path:
    """A LAMMPS data file (atom_style atomic) of a Frame: box [-L/2, L/2)^3 with yz tilt.

    Atom ids are 1..N in the frame's row order (LAMMPS wants positive ids; ``frame.ids`` may
    start at 0): :func:`run_lammps` maps them back.

    Positions are written inside the sheared cell (y shifted by multiples of L only, so no
    velocity changes); velocities are lab-frame, as ``fix deform ... remap v`` expects.
    """
    L, d = float(frame.box_length), float(frame.shear_offset)
    if triclinic is None:
        triclinic = bool(d != 0.0 or frame.shear_rate != 0.0)
    lo, hi = -0.5 * L, 0.5 * L
    pos = _to_cell(frame.positions, L, d)
    ids = np.arange(1, frame.N + 1, dtype=np.int64)  # LAMMPS id k is the frame's row k - 1
    out = [f"LAMMPS data file: powdershear {toolkit_version()} md.formats.lammps, step {frame.step}, "
           f"time {frame.time!r}, shear_rate {frame.shear_rate!r}", "",
           f"{frame.N} atoms", "1 atom types", "",
           f"{lo!r} {hi!r} xlo xhi", f"{lo!r} {hi!r} ylo yhi", f"{lo!r} {hi!r} zlo zhi"]
    if triclinic:
        out.append(f"0.0 0.0 {d!r} xy xz yz")
    out += ["", "Masses", "", "1 1.0", "", "Atoms # atomic", ""]
    out += [f"{i} 1 {x!r} {y!r} {z!r}" for i, (x, y, z) in zip(ids.tolist(), pos.tolist(), strict=True)]
    out += ["", "Velocities", ""]
    out += [f"{i} {a!r} {b!r} {c!r}" for i, (a, b, c) in
            zip(ids.tolist(), frame.velocities.tolist(), strict=True)]
    return atomic_write_text(path, "\n".join(out) + "\n")


def _g(x: float) -> str:
    return repr(float(x))


def lammps_deck(scene: MDScene, seed: int = 0, data_file: str | None = None,
                steps: int | None = None, thermo_every: int = 100, dump_every: int = 0,
                dump_file: str = "traj.lammpstrj", skin: float | None = None,
                neigh_every: int = 1, start_time: float = 0.0, clock_shift: bool = True) -> str:
    """The text of a LAMMPS input deck reproducing ``scene`` (paper Sec. II).

    With ``data_file`` the run starts from that configuration (our start Frame, written by
    :func:`write_lammps_data`) directly under shear. Without it the deck does the paper's
    set-up itself: random placement (``create_atoms random`` with an overlap distance 0.9 sigma),
    a capped-displacement relaxation, WCA equilibration for ``scene.equilibration_time`` at
    ``scene.init_temperature`` (Langevin thermostat, equilibration only), then the switch to
    LJ + dashpot under shear, optionally adding the linear profile (``scene.impose_profile``).

    ``clock_shift`` (sheared scenes): start LAMMPS's clock at 1 and run with ``start 0`` so that
    the forces of step n >= 2 see delta(t_n) despite fix deform's end-of-step update (docs/
    lammps.md); ``run_lammps`` turns it off and corrects the start state itself instead.
    """
    if not isinstance(scene, MDScene):
        raise ParameterError("scene", type(scene).__name__, "an md.scene.MDScene")
    if scene.boundary != "lees-edwards":
        raise ParameterError("boundary", scene.boundary, "lees-edwards",
                             "the LAMMPS export covers the Lees-Edwards boundary only")
    seed = check_seed("seed", seed)
    steps = scene.steps if steps is None else check_int("steps", steps, lo=0, hi=10**9)
    thermo_every = check_int("thermo_every", thermo_every, lo=1, hi=10**9)
    dump_every = check_int("dump_every", dump_every, lo=0, hi=10**9)
    skin = scene.skin if skin is None else check_real("skin", skin, lo=0.0, hi=5.0, lo_open=True)
    lseed = 1 + (seed % 899_999_997)  # LAMMPS seeds lseed..lseed+3 must be in [1, 9e8]
    L = scene.box_length
    gdot, zeta, dt = scene.shear_rate, scene.dissipation, scene.dt
    sheared = gdot != 0.0
    lines = [
        f"# LAMMPS deck written by powdershear {toolkit_version()} (python -m md export-lammps)",
        f"# scene: n* = {scene.density!r}, gamma-dot* = {gdot!r}, zeta* = {zeta!r}, N = {scene.N},"
        f" L = {L!r}, dt = {dt!r}, seed = {seed} (LAMMPS seeds {lseed}..{lseed + 3})",
        "# run:   lmp -in deck.in        (cluster: mpirun -np 64 lmp -in deck.in)",
        "# OpenMP: lmp -sf omp -pk omp 2 -in deck.in",
        "units           lj",
        "atom_style      atomic",
        "dimension       3",
        "boundary        p p p",
        "atom_modify     map array",
        "comm_modify     vel yes",
        f"variable        L equal {_g(L)}",
        f"variable        gdot equal {_g(gdot)}",
        f"variable        zeta equal {_g(zeta)}",
    ]
    if data_file is not None:
        lines += [f"read_data       {data_file}"]
        if sheared:
            lines += ["# the data file carries a triclinic box with the Lees-Edwards offset as yz"]
    else:
        h = 0.5 * L
        region = (f"region          box prism {_g(-h)} {_g(h)} {_g(-h)} {_g(h)} {_g(-h)} {_g(h)}"
                  " 0 0 0 units box") if sheared else (
                  f"region          box block {_g(-h)} {_g(h)} {_g(-h)} {_g(h)} {_g(-h)} {_g(h)}"
                  " units box")
        eq_steps = int(round(scene.equilibration_time / dt))
        lines += [
            region,
            "create_box      1 box",
            f"create_atoms    1 random {scene.N} {lseed} box overlap 0.9 maxtry 1000",
            "mass            1 1.0",
            "# --- WCA stage (paper Sec. II B): overlap relaxation, then equilibration at T_init",
            f"pair_style      lj/cut {_g(_WCA_CUT)}",
            f"pair_coeff      * * 1.0 1.0 {_g(_WCA_CUT)}",
            "pair_modify     shift yes",
            f"neighbor        {_g(skin)} bin",
            f"neigh_modify    every {neigh_every} delay 0 check yes",
            f"timestep        {_g(dt)}",
            f"velocity        all create {_g(scene.init_temperature)} {lseed + 1} dist gaussian "
            "mom yes loop geom",
            "fix             relax all nve/limit 0.05",
            f"fix             bath all langevin {_g(scene.init_temperature)} "
            f"{_g(scene.init_temperature)} 1.0 {lseed + 2}",
            "run             200",
            "unfix           relax",
            "fix             eq all nve",
            f"run             {eq_steps}",
            "unfix           bath",
            "unfix           eq",
            "reset_timestep  0",
        ]
        if sheared and scene.impose_profile:
            lines += ["# the linear profile gamma-dot z e_y, zero at z = 0 (impose_profile = true)",
                      f"velocity        all ramp vy {_g(-gdot * h)} {_g(gdot * h)} z {_g(-h)} {_g(h)}"
                      " sum yes units box"]
    if data_file is not None:
        lines += [f"timestep        {_g(dt)}"]
    lines += ["# --- LJ (truncated at r_c, not shifted) + dashpot (dpd/ext/tstat at T = 0)" if zeta > 0
              else "# --- LJ (truncated at r_c, not shifted); zeta = 0: no dashpot"]
    if zeta > 0.0:
        lines += [
            f"pair_style      hybrid/overlay lj/cut {_g(scene.cutoff)} dpd/ext/tstat 0.0 0.0 1.0 "
            f"{lseed + 3}",
            f"pair_coeff      * * lj/cut 1.0 1.0 {_g(scene.cutoff)}",
            "pair_coeff      * * dpd/ext/tstat ${zeta} 0.0 0.0 0.0 1.0",
        ]
    else:
        lines += [f"pair_style      lj/cut {_g(scene.cutoff)}",
                  f"pair_coeff      * * 1.0 1.0 {_g(scene.cutoff)}"]
    lines += [
        "pair_modify     shift no tail no",
        f"neighbor        {_g(skin)} bin",
        f"neigh_modify    every {neigh_every} delay 0 check yes",
        "fix             integrate all nve",
    ]
    shift = sheared and clock_shift
    if sheared:
        lines += ["fix             shear all deform 1 yz erate ${gdot} remap v flip yes"]
    if shift:
        lines += [
            "# fix deform sets the tilt at the END of a step, so step n+1's forces would see the",
            "# offset of step n; starting the clock at 1 with 'run ... start 0' makes the tilt used",
            "# by the forces of step n equal the offset delta(t_n) (docs/lammps.md, 'one-step lag')",
            "reset_timestep  1",
        ]
    lines += [
        "# --- observables in our conventions (docs/lammps.md): peculiar velocity v - gdot z e_y",
        f"variable        t_since equal {_g(start_time)}+(step-{1 if shift else 0})*dt",
        "variable        uy atom vy-v_gdot*z",
        "variable        u2 atom mass*(vx*vx+v_uy*v_uy+vz*vz)",
        "variable        kxx atom mass*vx*vx",
        "variable        kyy atom mass*v_uy*v_uy",
        "variable        kzz atom mass*vz*vz",
        "variable        kyz atom mass*v_uy*vz",
        "compute         ksum all reduce sum v_u2 v_kxx v_kyy v_kzz v_kyz",
        "compute         pvir all pressure NULL virial",
        "compute         plj all pressure NULL pair/hybrid lj/cut" if zeta > 0 else
        "compute         plj all pressure NULL virial",
    ]
    if zeta > 0:
        lines += ["compute         pdash all pressure NULL pair/hybrid dpd/ext/tstat",
                  "variable        Pd_yz equal c_pdash[6]"]
    else:
        lines += ["variable        Pd_yz equal 0.0"]
    lines += [
        "variable        T_pec equal c_ksum[1]/(3*atoms)",
        "compute         U all pe",
        "variable        pe_pp equal c_U/atoms",
        "variable        Pk_yz equal c_ksum[5]/vol",
        "variable        Plj_yz equal c_plj[6]",
        "variable        P_yz equal v_Pk_yz+c_pvir[6]",
        "variable        shear_stress equal -v_P_yz",
        "variable        P_xx equal c_ksum[2]/vol+c_pvir[1]",
        "variable        P_yy equal c_ksum[3]/vol+c_pvir[2]",
        "variable        P_zz equal c_ksum[4]/vol+c_pvir[3]",
        "thermo_style    custom " + " ".join(THERMO_COLUMNS.values()),
        "thermo_modify   norm no format float %.17g flush yes",
    ]
    if shift:  # the clock starts at 1: print at sheared steps 0, every, 2 every, ...
        last = steps + 1  # print at every K-th sheared step and at the last one
        lines += [f"variable        thermo_next equal ternary(step>={last},step+{thermo_every},"
                  f"ternary(step+{thermo_every}>{last},{last},step+{thermo_every}))",
                  "thermo          v_thermo_next"]
    else:
        lines += [f"thermo          {thermo_every}"]
    if dump_every:
        lines += [f"dump            traj all custom {dump_every} {dump_file} id type x y z vx vy vz",
                  "dump_modify     traj sort id time yes format float %.17g"]
        if shift:
            last = steps + 1
            lines += [f"variable        dump_next equal ternary(step>={last},step+{dump_every},"
                      f"ternary(step+{dump_every}>{last},{last},step+{dump_every}))",
                      "dump_modify     traj every v_dump_next first yes"]
    lines += [f"run             {steps}" + (" start 0" if shift else "")]

    return "\n".join(lines) + "\n"


def write_lammps_deck(scene: MDScene, seed: int, path, data_file: str | None = None,
                      frame: Frame | None = None, **options) -> dict:
    """Write the deck (and, given ``frame``, the data file next to it); return the paths.

    ``path`` is the deck file or a folder (then ``deck.in`` inside it). With ``frame`` the data
    file is ``data_file`` (default ``start.data``) beside the deck, referenced relatively.
    """
    p = Path(path)
    if p.suffix == "" or p.is_dir():
        p = p / "deck.in"
    out = {"deck": p}
    if frame is not None:
        data_file = data_file or "start.data"
        out["data"] = write_lammps_data(frame, p.parent / data_file)
        options.setdefault("start_time", frame.time)
    atomic_write_text(p, lammps_deck(scene, seed, data_file=data_file, **options))
    return out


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
    return Frame(pos, vel, L, shear_offset=_wrap_offset(d, L), shear_rate=shear_rate,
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
    d1 = _wrap_offset(frame.shear_offset + scene.shear_rate * L * dt, L)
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
