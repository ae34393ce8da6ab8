"""LAMMPS input for our scenes: the data file of a frame and the deck that runs the paper's
model in stock LAMMPS styles (the mapping is in :mod:`md.formats.lammps`'s docstring and
docs/lammps.md). :mod:`md.formats.lammps` runs them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from md.core.frame import Frame
from md.formats.common import to_cell
from md.scene import MDScene
from powdershear import ParameterError, atomic_write_text, check_int, check_real, check_seed, toolkit_version

__all__ = ["THERMO_COLUMNS", "write_lammps_data", "lammps_deck", "write_lammps_deck"]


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
    pos = to_cell(frame.positions, L, d)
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
