"""The summary of a run (what ``md run --json`` prints and the sweeps record): speed, rebuilds,
energy budget, and block-averaged means with their standard errors."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from md.engine.observers import step_warnings

if TYPE_CHECKING:
    from md.engine.simulation import Simulation

__all__ = ["block_average", "summarize"]


def block_average(x, nblocks: int = 10) -> tuple[float, float]:
    """Mean and standard error by block averaging (``nblocks`` equal blocks, the remainder at
    the start dropped). With fewer samples than blocks the error is that of the blocks one can
    make (NaN with one sample)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), float("nan")
    nb = min(nblocks, len(x))
    if nb < 2:
        return float(x.mean()), float("nan")
    m = len(x) // nb
    b = x[len(x) - nb * m:].reshape(nb, m).mean(axis=1)
    return float(x.mean()), float(b.std(ddof=1) / math.sqrt(nb))


def summarize(sim: Simulation, thermo) -> dict:
    """The run summary: speed, rebuilds, energy budget, block-averaged means and errors."""
    bud = sim.energy_budget()
    run_s = sim.timings["run_seconds"]
    rows = thermo.rows
    res = {
        "scene": sim.scene, "seed": sim.seed, "model": sim.model,
        "N": sim.N, "dt": sim.dt, "steps": sim.step, "time": sim.time,
        "atom_steps_per_s": sim.N * sim.steps_run / run_s if run_s > 0 else float("nan"),
        "neighbor_rebuilds": sim.rebuilds,
        "steps_per_rebuild": sim.step / sim.rebuilds if sim.rebuilds else float("nan"),
        "energy_budget_residual": bud["relative_residual"],
        "energy_budget": bud,
        "equilibration_temperature": getattr(sim, "equilibration_temperature", float("nan")),
        "timings": dict(sim.timings),
        "samples": len(rows),
    }
    res["warnings"] = [w["message"] for w in step_warnings(sim.scene, bud)]
    for key in ("temperature", "potential_energy_per_particle", "shear_stress"):
        m, e = block_average([r[key] for r in rows])
        res[key] = {"mean": m, "sem": e}
    return res
