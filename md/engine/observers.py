"""Observers of the run loop (HOOMD's vocabulary: a trigger ``every`` and a callable).

The engine calls ``obs(sim)`` whenever ``sim.step % obs.every == 0``, ``obs.start(sim)`` before
and ``obs.finish(sim)`` after a :meth:`md.engine.Simulation.run` (also when it fails). The
kernels know nothing of output.

* :class:`Thermo` -- the time series of :meth:`Simulation.observables` (peculiar temperature,
  energies, pressure tensor with kinetic, virial and dashpot parts, shear stress, each term of
  the energy budget, neighbour rebuilds, wall time) -> thermo.csv and thermo.npz (atomic).
* :class:`TrajectoryObserver` -- frames through :class:`md.formats.writer.TrajectoryWriter` (extended XYZ
  or LAMMPS dump with velocities and the Lees-Edwards offset as the yz tilt; OVITO opens both).
* :class:`CheckpointWriter` -- a checkpoint (atomic replace: the last good one survives a crash).
* :class:`BlowUpGuard` -- NaN or an energy runaway stops the run with a clear message.
"""

from __future__ import annotations

import io
import math
import time
from pathlib import Path

import numpy as np

from md.core.errors import BlowUpError
from md.formats.writer import TrajectoryWriter
from powdershear import atomic_savez, atomic_write_text, check_int

__all__ = ["Thermo", "TrajectoryObserver", "CheckpointWriter", "BlowUpGuard", "step_warnings",
           "RESIDUAL_WARN", "DASHPOT_WARN", "thermo_csv_text"]

#: Thresholds of :func:`step_warnings`, chosen from measured runs (docs/md.md, "Is the step fine
#: enough?"): N = 1000, 2000 sheared steps of the interface scene at several zeta* and dt.
RESIDUAL_WARN = 0.03  # relative energy-budget residual; 0.006 at the paper's zeta* and dt
DASHPOT_WARN = 0.1  # zeta* dt / m; the residual grows past it (0.06 at 0.15-0.2, 0.94 at 0.5)
_RESIDUAL_TARGET = 0.01  # what the recommended step aims at (the residual goes as about dt^2)


class Thermo:
    """Sample :meth:`Simulation.observables` every ``every`` steps (and at the start).

    ``rows`` is a list of dicts; with ``path`` (a folder) thermo.csv and thermo.npz are written
    atomically every ``flush_every`` samples and at the end.
    """

    def __init__(self, every: int = 100, path=None, flush_every: int = 50):
        self.every = check_int("thermo_every", every, 1)
        self.path = Path(path) if path is not None else None
        self.flush_every = check_int("flush_every", flush_every, 1)
        self.rows: list[dict] = []
        self._t0 = time.perf_counter()

    def restart_clock(self):
        """Count ``wall_seconds`` on from the last row (a run continued from a checkpoint)."""
        self._t0 = time.perf_counter() - (self.rows[-1]["wall_seconds"] if self.rows else 0.0)

    def start(self, sim):
        self.restart_clock()
        if not self.rows or self.rows[-1]["step"] != sim.step:
            self(sim, initial=True)

    def __call__(self, sim, initial: bool = False):
        row = sim.observables()
        row["wall_seconds"] = time.perf_counter() - self._t0
        self.rows.append(row)
        if self.path is not None and len(self.rows) % self.flush_every == 0:
            self.write()

    def finish(self, sim):
        if self.path is not None:
            self.write()

    def columns(self) -> dict[str, np.ndarray]:
        if not self.rows:
            return {}
        return {k: np.array([r[k] for r in self.rows]) for k in self.rows[0]}

    def write(self):
        cols = self.columns()
        if not cols:
            return
        atomic_write_text(self.path / "thermo.csv", thermo_csv_text(self.rows))
        atomic_savez(self.path / "thermo.npz", **cols)


def thermo_csv_text(rows: list[dict]) -> str:
    """thermo.csv of ``rows``: a header of the first row's keys, floats as ``repr`` (exact)."""
    if not rows:
        return ""
    names = list(rows[0])
    buf = io.StringIO()
    buf.write(",".join(names) + "\n")
    for r in rows:
        buf.write(",".join(repr(float(r[k])) if isinstance(r[k], float) else str(r[k])
                           for k in names) + "\n")
    return buf.getvalue()


class TrajectoryObserver:
    """Write ``sim.frame()`` every ``every`` steps with :class:`md.formats.writer.TrajectoryWriter`."""

    def __init__(self, every: int, path, fmt: str | None = None, append: bool = False):
        self.every = check_int("trajectory_every", every, 1)
        self.writer = TrajectoryWriter(path, fmt=fmt, append=append)
        self.path = self.writer.path

    def start(self, sim):
        if sim.step == 0:
            self.writer.write(sim.frame())

    def __call__(self, sim):
        self.writer.write(sim.frame())

    def finish(self, sim):
        self.writer.close()


class CheckpointWriter:
    """``sim.save_checkpoint(path)`` every ``every`` steps (atomic: the previous checkpoint
    stays intact until the new one is complete)."""

    def __init__(self, every: int, path):
        self.every = check_int("checkpoint_every", every, 1)
        self.path = Path(path)

    def __call__(self, sim):
        sim.save_checkpoint(self.path)


class BlowUpGuard:
    """Stop on NaN energies or an energy runaway: the kinetic energy per particle exceeding
    ``factor`` times (1 + T_init + (gamma-dot L)^2), i.e. far beyond anything the shear and the
    initial temperature can supply. The per-step displacement check (more than half the skin
    in one step) runs inside the engine every step."""

    def __init__(self, every: int = 100, factor: float = 1e3):
        self.every = check_int("every", every, 1)
        self.factor = float(factor)

    def __call__(self, sim):
        K = sim.kinetic_energy() / sim.N
        U = sim.potential_energy() / sim.N
        if not (math.isfinite(K) and math.isfinite(U)):
            raise BlowUpError(sim.dt, sim.step, "NaN or infinite energy", sim.last_checkpoint)
        bound = self.factor * (1.0 + sim.scene.init_temperature + (sim.gamma * sim.L) ** 2)
        if K > bound:
            raise BlowUpError(sim.dt, sim.step, f"energy runaway: kinetic energy per particle "
                              f"{K:.3g} > {bound:.3g}", sim.last_checkpoint)


def step_warnings(scene, budget: dict, mass: float = 1.0) -> list[dict]:
    """Warnings that the time step is too coarse for the run's energy budget or its dashpot.

    ``budget`` is :meth:`md.engine.Simulation.energy_budget` (``relative_residual``: |Delta E -
    W + Q - C| / (|W| + |Q|)). Two tests: the relative residual above :data:`RESIDUAL_WARN`, and
    the dashpot step zeta* dt / m above :data:`DASHPOT_WARN` (m/zeta is the relaxation time of a
    pair's relative velocity). Each warning carries the step it recommends: dt sqrt(0.01 /
    residual) (the residual goes as about dt^2) and 0.1 m / zeta*.
    """
    dt, zeta = float(scene.dt), float(scene.dissipation)
    out = []
    res = budget.get("relative_residual", float("nan"))
    recs = []
    if isinstance(res, (int, float)) and math.isfinite(res) and res > RESIDUAL_WARN:
        recs.append(("energy_budget_residual", res, RESIDUAL_WARN,
                     dt * math.sqrt(_RESIDUAL_TARGET / res)))
    dash = zeta * dt / mass
    if dash > DASHPOT_WARN:
        recs.append(("dashpot_step", dash, DASHPOT_WARN, DASHPOT_WARN * mass / zeta))
    if recs:
        rec = float(f"{min(r[3] for r in recs):.2g}")
        for what, value, limit, _ in recs:
            text = {"energy_budget_residual": f"energy-budget residual {value:.3g} > {limit:g}",
                    "dashpot_step": f"dashpot step zeta* dt / m = {value:.3g} > {limit:g}"}[what]
            out.append({"what": what, "value": value, "threshold": limit, "recommended_dt": rec,
                        "message": f"{text}: the step dt = {dt:g} is too coarse for zeta* = "
                                   f"{zeta:g}; use dt <= {rec:g} (docs/md.md)"})
    return out
