"""Driver: run a Table I state point with the MD engine and classify its frames (paper Sec. III A,
Table I, Fig. steady).

:func:`run_pattern` sets up an :class:`md.scene.MDScene` preset (``table1-a`` .. ``table1-i`` or
``interface``) at a chosen N, run length and equilibration time, runs it with
:class:`md.engine.Simulation`, keeps ``frames`` equally spaced frames of the sheared run,
classifies each (:func:`md.analysis.phases.classify`), writes a snapshot PNG of the last one and
returns the labels beside the paper's label, with N, run length and wall time.
"""

from __future__ import annotations

import time
from pathlib import Path

from kramers.common import ParameterError, atomic_write_json, check_int, check_real, to_jsonable
from md.scene import TABLE1, MDScene

__all__ = ["run_pattern", "expected_label"]


def expected_label(preset: str) -> str | None:
    if preset.startswith("table1-") and preset[7:] in TABLE1:
        return TABLE1[preset[7:]][3]
    if preset == "interface":
        return "plate+gas"
    return None


class _Keep:
    def __init__(self, every):
        self.every = every
        self.frames = []

    def __call__(self, sim):
        self.frames.append(sim.frame())


def run_pattern(preset: str, N: int = 2000, time_units: float = 100.0, seed: int = 0,
                frames: int = 10, equilibration_time: float = 10.0, out=None,
                progress: bool = False) -> dict:
    """Run ``preset`` for ``time_units`` t0 of shear and classify (module docstring)."""
    from md.analysis.phases import classify
    from md.engine import Simulation

    if preset not in MDScene.PRESETS:
        raise ParameterError("preset", preset, "one of " + ", ".join(MDScene.PRESETS))
    N = check_int("N", N, 2)
    time_units = check_real("time_units", time_units, 0.0, lo_open=True)
    frames = check_int("frames", frames, 1, 10000)
    scene = MDScene.preset(preset).replace(N=N, equilibration_time=float(equilibration_time))
    steps = max(int(round(time_units / scene.dt)), frames)
    scene = scene.replace(steps=steps)
    every = max(steps // frames, 1)
    t0 = time.perf_counter()
    sim = Simulation(scene, seed)
    sim.equilibrate(progress=progress)
    keep = _Keep(every)
    sim.run(steps, observers=[keep], progress=progress)
    wall = time.perf_counter() - t0
    results = [classify(f, variants=(i == len(keep.frames) - 1)) for i, f in enumerate(keep.frames)]
    last = results[-1]
    res = {"preset": preset, "expected": expected_label(preset), "phase": last.label,
           "reason": last.reason, "confidence": last.confidence,
           "labels": [r.label for r in results], "times": [f.time for f in keep.frames],
           "N": N, "box_length": scene.box_length, "steps": steps, "dt": scene.dt,
           "run_time_t0": steps * scene.dt, "equilibration_time_t0": scene.equilibration_time,
           "seed": seed, "wall_seconds": wall, "timings": dict(sim.timings), "scene": scene,
           "match": last.label == expected_label(preset)}
    if out is not None:
        from md.analysis.render import snapshot
        from md.io import write_xyz

        outdir = Path(out)
        outdir.mkdir(parents=True, exist_ok=True)
        res["snapshot"] = str(snapshot(keep.frames[-1], outdir / f"{preset}.png",
                                       title=f"{preset}: {last.label} (paper: {res['expected']}), "
                                             f"N={N}, t={steps * scene.dt:g}"))
        res["trajectory"] = str(write_xyz(outdir / f"{preset}.xyz", keep.frames))
        atomic_write_json(outdir / f"{preset}.json", to_jsonable(res))
    return res
