"""Cheap stand-ins for the sweep's MD task, for the tests of its resume and fault logic.

They run on Dask workers too: the sweep names them ``"_sweep_doubles:fake_task"``, which a worker
imports, so the tests put this folder on ``sys.path`` (pytest does so in its own process) and on
``PYTHONPATH`` for the processes they start. The environment steers them, because it reaches
worker processes that no argument does.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

from md.scene import MDScene

#: the task name that md.jobs.sweep.resolve_task imports on the workers
FAKE = "_sweep_doubles:fake_task"
#: this folder, for PYTHONPATH
HERE = str(Path(__file__).resolve().parent)


def worker_env(env: dict | None = None) -> dict:
    """``env`` (default: this process's environment) with this folder on PYTHONPATH."""
    e = dict(os.environ if env is None else env)
    e["PYTHONPATH"] = os.pathsep.join(p for p in (HERE, e.get("PYTHONPATH", "")) if p)
    return e


def fake_phase(scene: MDScene, seed: int) -> str:
    """A deterministic pattern map with the paper's features: uniform where shear dominates,
    coexistence near the line zeta* ~ gamma-dot*, seed-dependent shapes at strong dissipation."""
    x = math.log10(scene.shear_rate) if scene.shear_rate > 0 else -9.0
    y = math.log10(scene.dissipation) if scene.dissipation > 0 else -9.0
    n = scene.density
    if y < x - 0.5:
        return "uniform"
    if n > 0.6:
        return "inverse-cylinder" if y < x + 1.5 else "inverse-droplet"
    shape = "droplet" if n < 0.12 else "cylinder" if n < 0.2 else "plate"
    if y < x + 0.75:
        return shape + "+gas"
    if y > x + 1.5:  # far from coexistence: the initial velocities decide
        return ("plate", "cylinder", "droplet")[seed % 3]
    return shape


def fake_task(scene: MDScene, seed: int, out_dir: Path, **_options) -> dict:
    """A cheap stand-in for ``md.jobs.sweep.run_point``, for tests of the sweep machinery.

    Sleeps ``POWDERSHEAR_FAKE_SECONDS`` (default 0.2) and returns :func:`fake_phase`. Raises
    ``RuntimeError('blow-up ...')`` if the run's shear rate (formatted ``%g``) or ``seed=<k>``
    is listed in ``POWDERSHEAR_FAKE_FAIL`` (comma separated), to exercise failures; with
    ``die=<shear rate>`` listed, the worker process exits abruptly instead.
    """
    time.sleep(float(os.environ.get("POWDERSHEAR_FAKE_SECONDS", "0.2")))
    fail = [s.strip() for s in os.environ.get("POWDERSHEAR_FAKE_FAIL", "").split(",") if s.strip()]
    if f"die={scene.shear_rate:g}" in fail:  # the worker process dies, as on a segfault or OOM
        os._exit(3)
    if f"{scene.shear_rate:g}" in fail or f"seed={seed}" in fail:
        raise RuntimeError(f"blow-up at step 17: kinetic energy is not finite (fake task, seed {seed})")
    return {"phase": fake_phase(scene, seed), "summary": {"fake": True, "steps": scene.steps}}
