"""One phase-diagram run that lasts until its pattern has settled (the sweep task ``settle``).

The rule, fixed before the sweeps were run: a frame every ``segment`` t0 of shear is classified
(md.analysis.phases, the fast single analysis) and its U/N and gas density recorded. The run
stops at the first segment end where

1. the label is a pattern (not ``unclear``) and has held for at least ``hold`` t0, and
2. over that held stretch the series are steady by the rule of md.analysis.steady with
   ``min_length = hold``: U/N always, and the gas density when the pattern has a gas;

or at the cap (the scene's ``steps``). A run that reaches the cap without 1 and 2 is recorded
with ``settled: false`` and its last label; the phase diagrams draw it as unsettled, never as a
phase. The record keeps the label history, the series, the steady window, the seed and the wall
time split into start-up, WCA equilibration, shear and classification.

A run that blows up (md.core.errors.BlowUpError: at strong shear and weak dissipation the gas
heats until a particle crosses half the skin in one step) is run again from the start at the
next time step of the ladder ``RETRY_DTS`` (each 0.4 of the one before) with the same cap and
segment in t0, in the folder ``retry`` of the attempt that blew up. The blow-ups happened at
dt sqrt(T) = 0.021-0.025 (T the gas's kinetic temperature at the last segment), so each rung
carries the run to a temperature 6.25 times higher: about 25, 130, 830 and 5200 for the four
rungs. The record says so (``dt``, and ``retried``: the failed attempts, each with its dt, step,
reason and last temperature). Each failed attempt's error is kept in its folder's
``blowup.json`` so a resumed run goes straight to the next rung. A blow-up on the last rung
is a verdict, not an error: the record has the phase ``HEATING`` (no steady state: the gas
heats past what the smallest step resolves) with ``settled: false``, every rung's blow-up in
``retried``, and is never run again.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

from md.analysis.phases import classify
from md.analysis.steady import SteadyRule, steady_window
from md.core.errors import BlowUpError
from md.engine.driver import RunFiles, RunPlan, run
from md.jobs.patterns import label_history, stable_since
from md.jobs.sweep_grid import HEATING
from md.scene import MDScene
from powdershear import atomic_write_json, check_real, to_jsonable

__all__ = ["settle_point", "settled_window", "HOLD", "SEGMENT", "RETRY_DTS", "HEATING",
           "check_hold", "check_segment"]

#: t0 a label must hold (with steady series) before a run counts as settled
HOLD = 200.0
#: t0 of shear between classified frames
SEGMENT = 5.0
#: the time steps of the attempts after a blow-up, in order (Table I's (b) and (c) need the
#: first at N = 10^4; the hottest gases of the strong-shear corner the later ones)
RETRY_DTS = (0.002, 0.0008, 0.00032)


def check_hold(value) -> float:
    return check_real("hold", value, 0.0, 1e6, lo_open=True)


def check_segment(value) -> float:
    return check_real("segment", value, 0.0, 1e4, lo_open=True)


def _series_of(label: str) -> tuple[str, ...]:
    return ("potential_energy_per_particle", "gas_density") if label.endswith("+gas") else \
        ("potential_energy_per_particle",)


def settled_window(records: list, hold: float) -> dict:
    """The verdict of the rule (module docstring) on the segment records so far: ``settled``,
    ``label``, ``since`` and the steady window of the held stretch (or the reason)."""
    times = [r["time"] for r in records]
    labels = [r["label"] for r in records]
    out = {"settled": False, "label": labels[-1] if labels else None, "since": None, "window": None}
    if not labels:
        out["reason"] = "no frame yet"
        return out
    since = stable_since(times, labels)
    out["since"] = since
    if labels[-1] == "unclear":
        out["reason"] = "the label is unclear"
        return out
    if times[-1] - since < hold - 1e-9:
        out["reason"] = f"{labels[-1]} has held {times[-1] - since:g} t0 of {hold:g}"
        return out
    sub = [r for r in records if r["time"] >= since - 1e-9]
    names = _series_of(labels[-1])
    series = {n: [r.get(n) for r in sub] for n in names}
    if any(v is None for vals in series.values() for v in vals):
        out["reason"] = "a series is missing in the held stretch"
        return out
    w = steady_window([r["time"] for r in sub], series, SteadyRule(min_length=hold))
    out["window"] = w.to_dict()
    out["settled"] = w.steady
    out["reason"] = w.reason
    return out


def settle_point(scene: MDScene, seed: int, out_dir: Path, hold: float = HOLD,
                 segment: float = SEGMENT) -> dict:
    """The sweep task: run ``scene`` (its ``steps`` is the cap) until settled (module docstring)
    and return ``phase`` (the last label) and the record's ``summary``. Resumable: a killed run
    continues from its last segment's checkpoint in ``out_dir``; a run that blew up is run again
    at the next dt of ``RETRY_DTS`` in ``out_dir/retry`` (module docstring)."""
    hold, segment = check_hold(hold), check_segment(segment)
    cap_t0 = scene.steps * scene.dt
    out_dir, failed = Path(out_dir), []
    while True:
        marker = out_dir / "blowup.json"
        if not marker.exists():
            try:
                res = _settle(scene, seed, out_dir, hold, segment)
                break
            except BlowUpError as e:
                # the reason and the checkpoint relative to the run folder: the record is
                # committed and must not hold this machine's paths
                ck = Path(e.checkpoint).name if e.checkpoint else None
                atomic_write_json(marker, {"dt": scene.dt, "step": e.step, "reason": e.reason,
                                           "checkpoint": ck,
                                           "temperature": _last_temperature(out_dir)})
        failed.append(json.loads(marker.read_text()))
        nxt = _next_dt(scene.dt)
        if nxt is None:  # the whole ladder blew up (now or found on resume)
            return _heating(scene, failed, cap_t0, hold, segment)
        scene = scene.replace(dt=nxt, steps=int(round(cap_t0 / nxt)))
        out_dir = out_dir / "retry"
    res["summary"]["retried"] = failed or None
    return res


def _heating(scene: MDScene, failed: list, cap_t0: float, hold: float, segment: float) -> dict:
    """The record of a run that blew up on every rung: the verdict HEATING, how far the last
    rung got (t0) and how hot its gas was."""
    last = failed[-1]
    t = None if last.get("step") is None else float(last["step"]) * float(last["dt"])
    temps = [f.get("temperature") for f in failed]
    summary = {"settled": False, "label": HEATING, "since_t0": None, "window": None,
               "reason": f"blew up on every rung of the time-step ladder (dt down to "
                         f"{float(last['dt']):g}; gas temperature before each blow-up "
                         f"{', '.join('?' if T is None else f'{T:.3g}' for T in temps)}): "
                         "it heats without bound, no steady state",
               "history": [], "times": [], "labels": [], "N": scene.N, "dt": scene.dt,
               "retried": failed, "run_time_t0": t, "cap_t0": cap_t0, "hold_t0": hold,
               "segment_t0": segment}
    return {"phase": HEATING, "summary": to_jsonable(summary)}


def _next_dt(dt: float):
    """The rung of ``RETRY_DTS`` below ``dt``, or None on the last rung."""
    below = [d for d in RETRY_DTS if d < dt * (1 - 1e-9)]
    return max(below) if below else None


def _last_temperature(out_dir: Path):
    """The kinetic temperature of the last segment the attempt in ``out_dir`` recorded (None
    without one): how hot the gas was when the step became too long."""
    try:
        with open(out_dir / "thermo.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        return float(rows[-1]["temperature"]) if rows else None
    except (OSError, KeyError, ValueError):
        return None


def _settle(scene: MDScene, seed: int, out_dir: Path, hold: float, segment: float) -> dict:
    t_start = time.perf_counter()
    every = max(int(round(segment / scene.dt)), 1)
    cls_seconds = [0.0]

    def on_segment(frame):
        t0 = time.perf_counter()
        r = classify(frame, variants=False)
        cls_seconds[0] += time.perf_counter() - t0
        return {"label": r.label, "gas_density": r.details.get("gas_density"),
                "dense_density": r.details.get("dense_density"), "fano": r.details.get("fano")}

    def stop(records):
        return settled_window(records, hold)["settled"]

    plan = RunPlan(scene, int(seed), steps=scene.steps, out=Path(out_dir), resume=True,
                   mismatch="restart", segment_every=every, checkpoint_segments=True,
                   thermo_every=every, files=RunFiles(trajectory=None, final=None),
                   on_segment=on_segment, stop=stop, threads=1,
                   log_header={"job": "settle", "hold_t0": hold, "segment_t0": segment})
    t_run = time.perf_counter()
    done = run(plan)
    t_end = time.perf_counter()
    verdict = settled_window(done.records, hold)
    final = classify(done.frame, variants=True)
    times = [r["time"] for r in done.records]
    labels = [r["label"] for r in done.records]
    eng = done.summary.get("timings", {})
    summary = {
        "settled": verdict["settled"], "reason": verdict["reason"], "since_t0": verdict["since"],
        "window": verdict["window"], "label": verdict["label"],
        "final_classification": {"label": final.label, "confidence": final.confidence,
                                 "reason": final.reason},
        "history": label_history(times, labels), "times": times, "labels": labels,
        "gas_density": [r.get("gas_density") for r in done.records],
        "dense_density": [r.get("dense_density") for r in done.records],
        "potential_energy_per_particle": [r.get("potential_energy_per_particle") for r in done.records],
        "N": scene.N, "dt": scene.dt, "retried": None,
        "run_time_t0": done.sim.step * scene.dt, "cap_t0": scene.steps * scene.dt,
        "hold_t0": hold, "segment_t0": segment, "stopped_early": done.stopped_early,
        "resumed_from_step": done.resumed_from_step,
        "atom_steps_per_s": done.summary.get("atom_steps_per_s"),
        "wall_seconds": {"total": t_end - t_start, "start_up": t_run - t_start,
                         "setup": eng.get("setup_seconds"),
                         "equilibration": eng.get("equilibration_seconds"),
                         "shear": eng.get("run_seconds"), "classification": cls_seconds[0],
                         "driver_total": done.wall_seconds},
    }
    return {"phase": verdict["label"] or "unclear", "summary": to_jsonable(summary)}
