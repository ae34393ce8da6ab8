"""The patterns job: run a Table I state point with the MD engine and classify its frames (paper
Sec. III A, Table I, Fig. steady).

:func:`run_pattern` sets up an :class:`md.scene.MDScene` preset (``table1-a`` .. ``table1-i`` or
``interface``) at a chosen N, run length and equilibration time, runs it with the run driver
(:func:`md.engine.driver.run`, which owns checkpoints, resume and the write order), keeps ``frames``
equally spaced frames of the sheared run, classifies each (:func:`md.analysis.phases.classify`),
writes a snapshot PNG of the last one and returns the labels beside the paper's label, with N,
run length and wall time.
"""

from __future__ import annotations

import json
import warnings
from collections import Counter
from pathlib import Path

from md.analysis.phases import classify, density_modes, orientation
from md.analysis.render import montage, snapshot
from md.engine import Simulation
from md.engine.driver import PastPlanError, RunFiles, RunPlan, Start, run
from md.engine.initial import SHAPES, cylinder_start, plate_start
from md.formats.writer import write_xyz
from md.scene import TABLE1, MDScene
from powdershear import ParameterError, atomic_write_json, check_choice, check_int, check_real, to_jsonable

__all__ = ["run_pattern", "run_from_plate", "plate_start", "cylinder_start", "expected_label",
           "stable_since", "label_history", "montage_from_runs", "seed_survey"]


def expected_label(preset: str) -> str | None:
    if preset.startswith("table1-") and preset[7:] in TABLE1:
        return TABLE1[preset[7:]][3]
    if preset == "interface":
        return "plate+gas"
    return None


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
                impose_profile: bool | None = None, rule: str | None = None) -> dict:
    """Run ``preset`` for ``time_units`` t0 of shear and classify (module docstring).

    The run (:func:`md.engine.driver.run`) advances in ``frames`` segments. After each one the frame
    is classified (the fast single analysis; the last frame gets the five-variant confidence),
    and with ``out`` the frame is appended to ``<preset>.xyz``, the labels so far go to
    ``<preset>.partial.json`` and the state to ``<preset>.ckpt.npz`` (atomic writes, in that
    order). A killed run therefore loses at most one segment: with ``resume`` the next call with
    the same scene and seed restarts from the checkpoint, bit for bit, drops log entries and
    frames written after it, and goes on; a larger ``time_units`` extends a finished run the
    same way; a checkpoint of another scene or seed is replaced by a fresh run.

    With ``hold`` the run stops early, at the end of the first segment after which a label other
    than ``unclear`` has held for ``hold`` t0 (``stopped_early`` in the result);
    ``impose_profile`` overrides the scene's start (default: the paper's boundary-driven start);
    ``skin`` and ``rule`` override the scene's Verlet skin and rebuild rule (a recorded run pins
    the ones it was made with, since they change the order of the force sums and so, the dynamics
    being chaotic, the trajectory).
    """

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
    if rule is not None:
        scene = scene.replace(rebuild_rule=rule)
    if impose_profile is not None:
        scene = scene.replace(impose_profile=bool(impose_profile))
    if hold is not None:
        hold = check_real("hold", hold, 0.0, lo_open=True)
    steps = max(int(round(time_units / scene.dt)), frames)
    scene = scene.replace(steps=steps)
    every = max(steps // frames, 1)

    def on_segment(frame):
        r = classify(frame, variants=False)
        return {"label": r.label, "fano": r.details.get("fano"),
                "gas_density": r.details.get("gas_density")}

    def held(records):
        if hold is None or not records or records[-1]["label"] == "unclear":
            return False  # an unclear label is no steady pattern: it never stops the run
        times, labels = [r["time"] for r in records], [r["label"] for r in records]
        return times[-1] - stable_since(times, labels) >= hold - 1e-9

    plan = RunPlan(scene, seed, steps=steps, out=out, resume=resume, mismatch="restart",
                   segment_every=every, checkpoint_segments=True, trajectory_segments=True,
                   thermo_every=0, files=RunFiles.named(preset), on_segment=on_segment,
                   stop=held, log_header={"preset": preset, "N": N})
    try:
        done = run(plan, progress=progress)
    except PastPlanError as e:
        raise ParameterError("time_units", time_units,
                             f">= {e.step * scene.dt:g}, where the checkpoint {e.path} already is "
                             "(or start over with resume=False, --fresh)") from None
    sim, last_frame = done.sim, done.frame
    log = {k: [r.get(k) for r in done.records]
           for k in ("step", "time", "label", "fano", "gas_density")}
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
           "seed": seed, "wall_seconds": done.wall_seconds, "timings": dict(sim.timings),
           "scene": scene, "neighbor_rebuilds": sim.rebuilds,
           "resumed_from_step": done.resumed_from_step,
           "match": last.label == expected_label(preset)}
    if out is not None:
        outdir = Path(out)
        # the files beside the record, named relative to its folder (the record moves with them)
        res["snapshot"] = snapshot(last_frame, outdir / f"{preset}.png",
                                   title=f"{preset}: {last.label} (paper: {res['expected']}), "
                                         f"N={N}, t={sim.step * scene.dt:g}").name
        res["trajectory"] = plan.trajectory_path.name
        res["checkpoint"] = plan.checkpoint_path.name
        atomic_write_json(outdir / f"{preset}.json", to_jsonable(res))
    return res


def _finished_run(folder: Path, preset: str):
    """(record, last frame) of a finished run of ``preset`` in ``folder`` (its ``<preset>.json``
    and the frame of its ``<preset>.ckpt.npz``), or None if either is missing, or if the two
    hold different times (an extension that stopped after its last checkpoint, e.g. at a
    blow-up, leaves the record of the shorter run beside a later checkpoint): then a
    RuntimeWarning names both times, and the run is left out rather than shown with a label
    that is not its frame's."""

    jf, ck = folder / f"{preset}.json", folder / f"{preset}.ckpt.npz"
    if not (jf.exists() and ck.exists()):
        return None
    rec = json.loads(jf.read_text())
    sim = Simulation.from_checkpoint(ck, threads=1)
    t_ck, t_rec = sim.step * sim.dt, float(rec["run_time_t0"])
    if abs(t_ck - t_rec) > 0.5 * sim.dt:
        warnings.warn(f"{preset} in {folder}: the record is at t = {t_rec:g} t0, the checkpoint "
                      f"at t = {t_ck:g} t0 (the run went on after its record); left out",
                      RuntimeWarning, stacklevel=2)
        return None
    return rec, sim.frame()


def montage_from_runs(folder, presets=None, path=None):
    """One PNG of the last frames of the runs in ``folder`` (their checkpoints), titled with the
    paper's pattern and the label found, in the layout of the paper's Fig. steady."""

    folder = Path(folder)
    presets = presets or sorted(p.name[: -len(".json")] for p in folder.glob("*.json")
                                if not p.name.endswith(".partial.json"))
    frames, titles = [], []
    for p in presets:
        run = _finished_run(folder, p)
        if run is None:
            continue
        r, frame = run
        frames.append(frame)
        tag = p[7:] if p.startswith("table1-") else p
        titles.append(f"({tag}) paper: {r['expected']}\nfound: {r['phase']} "
                      f"(N={r['N']}, t={r['run_time_t0']:g})")
    if not frames:
        raise ParameterError("folder", str(folder), "a folder with finished runs "
                             "(<preset>.json and <preset>.ckpt.npz)")
    return montage(frames, titles, path or folder / "patterns.png")


def seed_survey(folders, preset: str, path=None) -> dict:
    """The patterns one state point reaches over seeds (the paper's Fig. initial_configuration:
    at strong dissipation the pattern and its orientation depend on the initial velocities).

    ``folders``: run folders of :func:`run_pattern` (one per seed) holding ``<preset>.json`` and
    ``<preset>.ckpt.npz``. The last frame of each (its checkpoint) is classified again and its
    orientation taken (:func:`md.analysis.phases.orientation`: a plate's normal, a cylinder's
    axis), with the amplitudes of its longest density modes and the shape they lean to
    (:func:`md.analysis.phases.density_modes`; unclear frames too). Returns one row per seed
    (label, orientation, modes, leaning, how long the label held, run length, wall time), the
    counts of each pattern, of each (pattern, orientation) and of each leaning, and writes a
    montage of the last frames to ``path`` (default: ``<preset>-seeds.png`` in the first folder).
    """

    runs = [(str(f),) + r for f in folders if (r := _finished_run(Path(f), preset)) is not None]
    if not runs:
        raise ParameterError("folders", [str(f) for f in folders],
                             f"folders with finished runs of {preset} ({preset}.json and .ckpt.npz)")
    runs.sort(key=lambda run: run[1]["seed"])
    rows, titles = [], []
    for folder, rec, frame in runs:
        res = classify(frame)
        o = orientation(res, frame.box_length, frame.shear_offset)
        pattern = res.label if o["kind"] is None else f"{res.label} ({o['kind']} {o['axis']})"
        modes = density_modes(frame)
        rows.append({"folder": folder, "seed": rec["seed"], "label": res.label,
                     "recorded_label": rec["phase"], "orientation": o, "pattern": pattern,
                     "modes": modes["amplitudes"], "mode_noise": modes["noise"],
                     "leaning": modes["leaning"],
                     "confidence": res.confidence, "stable_for_t0": rec.get("stable_for_t0"),
                     "run_time_t0": rec["run_time_t0"], "wall_seconds": rec.get("wall_seconds"),
                     "N": rec["N"], "dt": rec.get("dt")})
        titles.append(f"seed {rec['seed']}: {pattern}\n(t = {rec['run_time_t0']:g} t0, "
                      f"held {rec.get('stable_for_t0') or 0:g})")
    png = montage([frame for _, _, frame in runs], titles, path or Path(folders[0]) / f"{preset}-seeds.png")
    count = {key: dict(Counter(r[key] for r in rows).most_common())
             for key in ("label", "pattern", "leaning")}
    return {"preset": preset, "expected": expected_label(preset), "seeds": len(rows), "rows": rows,
            "labels": count["label"], "patterns": count["pattern"], "leanings": count["leaning"],
            "montage": str(png)}


_STARTS = SHAPES


def run_from_plate(preset: str = "interface", N: int = 2000, time_units: float = 150.0,
                   seed: int = 0, frames: int = 50, equilibration_time: float = 0.5, out=None,
                   n_l: float = 0.8, progress: bool = False, shape: str = "plate",
                   dt: float | None = None) -> dict:
    """Like :func:`run_pattern`, but the particles start as a pre-formed plate plus gas
    (:func:`plate_start`; ``shape="cylinder"``: :func:`cylinder_start`) instead of random
    placement, so that a short run reaches the coexistence state, or shows that it does not
    survive; the WCA stage is kept short (default 0.5 t0)."""

    scene = MDScene.preset(preset).replace(N=check_int("N", N, 2),
                                           equilibration_time=float(equilibration_time))
    if dt is not None:
        scene = scene.replace(dt=dt)
    steps = max(int(round(check_real("time_units", time_units, 0.0, lo_open=True) / scene.dt)), frames)
    scene = scene.replace(steps=steps)
    shape = check_choice("shape", shape, tuple(_STARTS))
    kept = []

    def on_segment(frame):
        kept.append(frame)
        return {}

    every = max(steps // frames, 1)
    # segments at multiples of ``every`` only (the frames this function always kept)
    plan = RunPlan(scene, seed, steps=steps, start=Start(shape, liquid_density=n_l),
                   segment_every=every, thermo_every=0, on_segment=on_segment)
    done = run(plan, progress=progress)
    sim = done.sim
    frames_kept = [f for f in kept if f.step % every == 0]
    results = [classify(f, variants=(i == len(frames_kept) - 1)) for i, f in enumerate(frames_kept)]
    res = {"preset": preset, "start": f"pre-formed {shape}", "expected": expected_label(preset),
           "phase": results[-1].label, "confidence": results[-1].confidence,
           "labels": [r.label for r in results], "N": N, "box_length": scene.box_length,
           "steps": steps, "run_time_t0": steps * scene.dt, "wall_seconds": done.wall_seconds,
           "timings": dict(sim.timings), "reason": results[-1].reason,
           "times": [f.time for f in frames_kept], "onset": scene.start,
           "gas_density": [r.details.get("gas_density") for r in results],
           "history": label_history([f.time for f in frames_kept], [r.label for r in results])}
    if out is not None:
        outdir = Path(out)
        outdir.mkdir(parents=True, exist_ok=True)
        # named relative to the record's folder, as in run_pattern
        res["snapshot"] = snapshot(frames_kept[-1], outdir / f"{preset}-{shape}.png").name
        res["trajectory"] = write_xyz(outdir / f"{preset}-{shape}.xyz", frames_kept).name
        atomic_write_json(outdir / f"{preset}-{shape}.json", to_jsonable(res))
    return res
