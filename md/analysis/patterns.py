"""Driver: run a Table I state point with the MD engine and classify its frames (paper Sec. III A,
Table I, Fig. steady).

:func:`run_pattern` sets up an :class:`md.scene.MDScene` preset (``table1-a`` .. ``table1-i`` or
``interface``) at a chosen N, run length and equilibration time, runs it with
:class:`md.engine.Simulation`, keeps ``frames`` equally spaced frames of the sheared run,
classifies each (:func:`md.analysis.phases.classify`), writes a snapshot PNG of the last one and
returns the labels beside the paper's label, with N, run length and wall time.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from kramers.common import ParameterError, atomic_write_json, check_choice, check_int, check_real, to_jsonable
from md.scene import TABLE1, MDScene

__all__ = ["run_pattern", "run_from_plate", "plate_start", "cylinder_start", "expected_label",
           "stable_since", "label_history", "montage_from_runs"]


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


def stable_since(times, labels) -> float | None:
    """The time from which the label has stayed what it is in the last frame (None if empty)."""
    if not labels:
        return None
    k = len(labels) - 1
    while k > 0 and labels[k - 1] == labels[-1]:
        k -= 1
    return float(times[k])


def label_history(times, labels) -> list[dict]:
    """Run-length form of a label series: [{"label", "from_t0", "to_t0", "frames"}, ...]."""
    out = []
    for t, lab in zip(times, labels, strict=True):
        if out and out[-1]["label"] == lab:
            out[-1]["to_t0"] = float(t)
            out[-1]["frames"] += 1
        else:
            out.append({"label": lab, "from_t0": float(t), "to_t0": float(t), "frames": 1})
    return out


def _same_run(a: MDScene, b: MDScene) -> bool:
    return a.replace(steps=0) == b.replace(steps=0)


def run_pattern(preset: str, N: int = 2000, time_units: float = 100.0, seed: int = 0,
                frames: int = 10, equilibration_time: float = 10.0, out=None,
                progress: bool = False, resume: bool = True, dt: float | None = None,
                skin: float | None = None, hold: float | None = None,
                impose_profile: bool | None = None) -> dict:
    """Run ``preset`` for ``time_units`` t0 of shear and classify (module docstring).

    The run advances in ``frames`` segments. After each one the frame is classified (the fast
    single analysis; the last frame gets the five-variant confidence), and with ``out`` the
    frame is appended to ``<preset>.xyz``, the labels so far go to ``<preset>.partial.json`` and
    the state to ``<preset>.ckpt.npz`` (atomic writes, in that order). A killed run therefore
    loses at most one segment: with ``resume`` the next call with the same scene and seed
    restarts from the checkpoint, bit for bit, drops log entries and frames written after it,
    and goes on; a larger ``time_units`` extends a finished run the same way.

    With ``hold`` the run stops early, at the end of the first segment after which the label has
    held for ``hold`` t0 (``stopped_early`` in the result); ``impose_profile`` overrides the
    scene's start (default: the paper's boundary-driven start).
    """
    from md.analysis.phases import classify
    from md.engine import Simulation
    from md.io import read_xyz, write_xyz

    if preset not in MDScene.PRESETS:
        raise ParameterError("preset", preset, "one of " + ", ".join(MDScene.PRESETS))
    N = check_int("N", N, 2)
    time_units = check_real("time_units", time_units, 0.0, lo_open=True)
    frames = check_int("frames", frames, 1, 10000)
    scene = MDScene.preset(preset).replace(N=N, equilibration_time=float(equilibration_time))
    if dt is not None:
        scene = scene.replace(dt=dt)
    if skin is not None:
        scene = scene.replace(skin=skin)
    if impose_profile is not None:
        scene = scene.replace(impose_profile=bool(impose_profile))
    if hold is not None:
        hold = check_real("hold", hold, 0.0, lo_open=True)
    steps = max(int(round(time_units / scene.dt)), frames)
    scene = scene.replace(steps=steps)
    every = max(steps // frames, 1)
    outdir = Path(out) if out is not None else None
    log = {"step": [], "time": [], "label": [], "fano": [], "gas_density": []}
    wall_before = 0.0
    sim = None
    if outdir is not None:
        outdir.mkdir(parents=True, exist_ok=True)
        ckpt, partial, traj = (outdir / f"{preset}.ckpt.npz", outdir / f"{preset}.partial.json",
                               outdir / f"{preset}.xyz")
        if resume and ckpt.exists() and partial.exists():
            old = Simulation.from_checkpoint(ckpt)
            if old.seed == seed and _same_run(old.scene, scene):
                if old.step > steps:
                    raise ParameterError("time_units", time_units,
                                         f">= {old.step * scene.dt:g}, where the checkpoint "
                                         f"{ckpt} already is (or start over with resume=False, "
                                         "--fresh)")
                sim = old
                sim.scene = scene
                saved = json.loads(partial.read_text())
                keep_n = sum(1 for st in saved["log"]["step"] if st <= sim.step)
                log = {k: list(saved["log"].get(k, [None] * keep_n)[:keep_n]) for k in log}
                wall_before = float(saved.get("wall_seconds", 0.0))
                old_frames = read_xyz(traj, drop_truncated=True)[:keep_n] if traj.exists() else []
                write_xyz(traj, old_frames)
    resumed_from = sim.step if sim is not None else None
    t0 = time.perf_counter()
    if sim is None:
        sim = Simulation(scene, seed)
        sim.equilibrate(progress=progress)
        if outdir is not None and traj.exists():
            traj.unlink()
    last_frame = sim.frame() if sim.step >= steps else None

    def held():
        if hold is None or not log["label"]:
            return False
        return log["time"][-1] - stable_since(log["time"], log["label"]) >= hold - 1e-9

    if last_frame is None and held():  # a resumed run that had already held long enough
        last_frame = sim.frame()
    while sim.step < steps and not held():
        sim.run(min(every, steps - sim.step), progress=progress)
        last_frame = sim.frame()
        r = classify(last_frame, variants=False)
        for k, v in (("step", sim.step), ("time", last_frame.time), ("label", r.label),
                     ("fano", r.details.get("fano")), ("gas_density", r.details.get("gas_density"))):
            log[k].append(v)
        if outdir is not None:
            write_xyz(traj, last_frame, append=True)
            atomic_write_json(partial, to_jsonable(
                {"preset": preset, "N": N, "seed": seed, "target_steps": steps, "log": log,
                 "wall_seconds": wall_before + time.perf_counter() - t0}))
            sim.save_checkpoint(ckpt)
    wall = wall_before + time.perf_counter() - t0
    last = classify(last_frame, variants=True)
    if log["label"]:
        log["label"][-1] = last.label
    since = stable_since(log["time"], log["label"])
    res = {"preset": preset, "expected": expected_label(preset), "phase": last.label,
           "reason": last.reason, "confidence": last.confidence, "margins": last.margins,
           "labels": log["label"], "times": log["time"], "fano": log["fano"],
           "gas_density": log["gas_density"],
           "history": label_history(log["time"], log["label"]), "stable_since_t0": since,
           "stable_for_t0": (log["time"][-1] - since) if since is not None else None,
           "N": N, "box_length": scene.box_length, "steps": sim.step, "dt": scene.dt,
           "run_time_t0": sim.step * scene.dt, "target_steps": steps, "hold_t0": hold,
           "stopped_early": sim.step < steps, "start": scene.start,
           "equilibration_time_t0": scene.equilibration_time,
           "seed": seed, "wall_seconds": wall, "timings": dict(sim.timings), "scene": scene,
           "neighbor_rebuilds": sim.rebuilds, "resumed_from_step": resumed_from,
           "match": last.label == expected_label(preset)}
    if outdir is not None:
        from md.analysis.render import snapshot

        res["snapshot"] = str(snapshot(last_frame, outdir / f"{preset}.png",
                                       title=f"{preset}: {last.label} (paper: {res['expected']}), "
                                             f"N={N}, t={sim.step * scene.dt:g}"))
        res["trajectory"] = str(traj)
        res["checkpoint"] = str(ckpt)
        atomic_write_json(outdir / f"{preset}.json", to_jsonable(res))
    return res


def montage_from_runs(folder, presets=None, path=None):
    """One PNG of the last frames of the runs in ``folder`` (their checkpoints), titled with the
    paper's pattern and the label found, in the layout of the paper's Fig. steady."""
    from md.analysis.render import montage
    from md.engine import Simulation

    folder = Path(folder)
    presets = presets or sorted(p.name[: -len(".json")] for p in folder.glob("*.json")
                                if not p.name.endswith(".partial.json"))
    frames, titles = [], []
    for p in presets:
        jf, ck = folder / f"{p}.json", folder / f"{p}.ckpt.npz"
        if not (jf.exists() and ck.exists()):
            continue
        r = json.loads(jf.read_text())
        frames.append(Simulation.from_checkpoint(ck, threads=1).frame())
        tag = p[7:] if p.startswith("table1-") else p
        titles.append(f"({tag}) paper: {r['expected']}\nfound: {r['phase']} "
                      f"(N={r['N']}, t={r['run_time_t0']:g})")
    if not frames:
        raise ParameterError("folder", str(folder), "a folder with finished runs "
                             "(<preset>.json and <preset>.ckpt.npz)")
    return montage(frames, titles, path or folder / "patterns.png")


def _fill_gas(dense, N, L, excluded, rng, min_gas_distance):
    """Add random gas points (outside ``excluded(p)``, at least ``min_gas_distance`` from every
    point) to the dense points until there are N."""
    n = N / L**3
    pts = [p for p in dense]
    tries = 0
    while len(pts) < N:
        tries += 1
        if tries > 200 * N:
            raise ParameterError("N", N, f"a gas that fits outside the dense phase at n* = {n:.3g}")
        p = rng.uniform(-0.5 * L, 0.5 * L, 3)
        if excluded(p):
            continue
        d = np.asarray(pts) - p
        d -= L * np.round(d / L)
        if np.min(np.einsum("ij,ij->i", d, d)) >= min_gas_distance**2:
            pts.append(p)
    return np.asarray(pts)


def _lattice(L, n_l):
    a = n_l ** (-1.0 / 3.0)
    m = int(L // a)
    return L / m, m  # lattice commensurate with the box


def plate_start(N: int, L: float, n_l: float = 0.8, seed: int = 0, min_gas_distance: float = 1.0):
    """Positions of a pre-formed plate normal to z (a jittered simple cubic lattice at density
    ``n_l`` for |z| < h) plus gas (random, at least ``min_gas_distance`` from any particle),
    N in total at the box density N/L^3, for starting a run near the plate+gas state."""
    rng = np.random.default_rng(seed)
    a, m = _lattice(L, n_l)
    nz_layers = max(1, int(round(0.8 * N / (m * m))))  # 80 % of the particles in the plate
    nz_layers = min(nz_layers, int(L // a) - 2)
    k = np.arange(m)
    X, Y, Z = np.meshgrid(k, k, np.arange(nz_layers), indexing="ij")
    dense = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]) * a
    dense[:, :2] -= 0.5 * L - 0.5 * a
    dense[:, 2] -= 0.5 * (nz_layers - 1) * a
    dense += rng.uniform(-0.05, 0.05, dense.shape)
    if len(dense) > N:
        dense = dense[rng.choice(len(dense), N, replace=False)]
    h = 0.5 * nz_layers * a
    return _fill_gas(dense, N, L, lambda p: abs(p[2]) < h + 0.5, rng, min_gas_distance)


def cylinder_start(N: int, L: float, n_l: float = 0.8, seed: int = 0,
                   min_gas_distance: float = 1.0, fraction: float = 0.8):
    """Like :func:`plate_start` for a pre-formed cylinder along y (the flow direction, Fig.
    steady (c), (f)) holding ``fraction`` of the particles, plus gas."""
    rng = np.random.default_rng(seed)
    a, m = _lattice(L, n_l)
    R = min(math.sqrt(fraction * N * a**3 / (math.pi * L)), 0.5 * L - 1.5 * a)
    k = np.arange(m) * a - 0.5 * L + 0.5 * a
    X, Y, Z = np.meshgrid(k, k, k, indexing="ij")
    dense = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    dense = dense[dense[:, 0] ** 2 + dense[:, 2] ** 2 < R**2]
    dense += rng.uniform(-0.05, 0.05, dense.shape)
    if len(dense) > N:
        dense = dense[rng.choice(len(dense), N, replace=False)]
    return _fill_gas(dense, N, L, lambda p: p[0] ** 2 + p[2] ** 2 < (R + 0.5) ** 2, rng,
                     min_gas_distance)


_STARTS = {"plate": plate_start, "cylinder": cylinder_start}


def run_from_plate(preset: str = "interface", N: int = 2000, time_units: float = 150.0,
                   seed: int = 0, frames: int = 50, equilibration_time: float = 0.5, out=None,
                   n_l: float = 0.8, progress: bool = False, shape: str = "plate",
                   dt: float | None = None) -> dict:
    """Like :func:`run_pattern`, but the particles start as a pre-formed plate plus gas
    (:func:`plate_start`; ``shape="cylinder"``: :func:`cylinder_start`) instead of random
    placement, so that a short run reaches the coexistence state, or shows that it does not
    survive; the WCA stage is kept short (default 0.5 t0)."""
    from md.analysis.phases import classify
    from md.engine import Simulation

    scene = MDScene.preset(preset).replace(N=check_int("N", N, 2),
                                           equilibration_time=float(equilibration_time))
    if dt is not None:
        scene = scene.replace(dt=dt)
    steps = max(int(round(check_real("time_units", time_units, 0.0, lo_open=True) / scene.dt)), frames)
    scene = scene.replace(steps=steps)
    t0 = time.perf_counter()
    sim = Simulation(scene, seed)
    start = _STARTS[check_choice("shape", shape, tuple(_STARTS))]
    sim.pos[:] = start(N, scene.box_length, n_l, seed)
    sim.equilibrate(progress=progress)
    keep = _Keep(max(steps // frames, 1))
    sim.run(steps, observers=[keep], progress=progress)
    wall = time.perf_counter() - t0
    results = [classify(f, variants=(i == len(keep.frames) - 1)) for i, f in enumerate(keep.frames)]
    res = {"preset": preset, "start": f"pre-formed {shape}", "expected": expected_label(preset),
           "phase": results[-1].label, "confidence": results[-1].confidence,
           "labels": [r.label for r in results], "N": N, "box_length": scene.box_length,
           "steps": steps, "run_time_t0": steps * scene.dt, "wall_seconds": wall,
           "timings": dict(sim.timings), "reason": results[-1].reason,
           "times": [f.time for f in keep.frames],
           "gas_density": [r.details.get("gas_density") for r in results],
           "history": label_history([f.time for f in keep.frames], [r.label for r in results])}
    if out is not None:
        from md.analysis.render import snapshot
        from md.io import write_xyz

        outdir = Path(out)
        outdir.mkdir(parents=True, exist_ok=True)
        res["snapshot"] = str(snapshot(keep.frames[-1], outdir / f"{preset}-{shape}.png"))
        res["trajectory"] = str(write_xyz(outdir / f"{preset}-{shape}.xyz", keep.frames))
        atomic_write_json(outdir / f"{preset}-{shape}.json", to_jsonable(res))
    return res
