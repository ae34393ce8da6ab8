"""Independent MD runs of one scene, each measured only in its steady window, pooled with errors
from blocks over time and runs (what the report measures the interface on).

Each seed runs the paper's protocol through the run driver (md/engine/driver.py): a frame every
``sample_every`` sheared steps is classified (md.analysis.phases) and its series recorded
(md.analysis.series: dense-phase and gas density, gas temperature, U/N). After each frame the
seed's **window** is found by the fixed rule of md.analysis.steady over the frames since the
last unbroken stretch of the fitted pattern began; the seed stops once the window is steady and
at least ``window`` t0 long (or at its step cap). Seeds run in parallel processes, as many as
there are seeds, each with ``cores // seeds`` threads (at least one).

Pooling: the window frames of all seeds, each labelled with its block ``(seed, k)``: every
seed's window is cut into ``blocks_per_seed`` contiguous blocks, and the block covariance
(md.analysis.covariance) of every VDF bin and moment comes from these blocks. The per-seed
numbers and the spread between seeds (chi^2 of the seed means about their weighted mean with
each seed's own block errors) are in :func:`seed_table`.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numba
import numpy as np
from scipy import stats

from md.analysis.phases import classify
from md.analysis.series import SERIES, frame_series
from md.analysis.steady import RULE, SteadyRule, steady_window
from md.analysis.vdf import RotatedMoments
from md.engine.driver import RunPlan, run
from md.formats.xyz import read_xyz
from md.scene import MDScene
from powdershear import ParameterError

__all__ = ["SeedRun", "seed_window", "run_seed", "run_seeds", "window_blocks", "main_slab_numbers",
           "seed_table", "BLOCKS_PER_SEED", "MAIN_QUANTITIES"]

#: contiguous blocks each seed's window is cut into for the covariance: 4 blocks of a 120 t0
#: window are 30 t0 long, twice the 10-20 t0 over which U/N and the gas temperature of the
#: interface run fluctuate; with 8 blocks (15 t0) and frames every 0.25 t0 the seed spread of
#: the main-slab moments was 1.45 times the block errors (chi^2 38 for 18 dof)
BLOCKS_PER_SEED = 4
#: the main-slab numbers reported per seed and pooled: Cartesian moments M_ab = <u_y^a u_z^b>
MAIN_QUANTITIES = {"<u_y^2>": (2, 0), "<u_z^2>": (0, 2), "<u_y u_z>": (1, 1), "<u_y^3>": (3, 0),
                   "<u_z^3>": (0, 3), "<u_y^4>": (4, 0), "<u_z^4>": (0, 4),
                   "<u_y^3 u_z>": (3, 1), "<u_y u_z^3>": (1, 3)}


@dataclass
class SeedRun:
    """One seed's run: its segment records, its window (md.analysis.steady.SteadyWindow as a
    dict, plus ``pattern`` and ``since``), the frames inside the window, the engine summary and
    the wall seconds."""

    seed: int
    records: list
    window: dict
    frames: list = field(repr=False)
    summary: dict = field(repr=False)
    wall_seconds: float = 0.0
    stopped_early: bool = False


def seed_window(records: list, pattern: str, rule: SteadyRule = RULE) -> dict:
    """The window of one seed from its segment records (module docstring): over the frames of
    the last unbroken stretch labelled ``pattern``; ``steady`` False with the reason when the
    last label is another one, a series is undefined in some frame, or the rule fails."""
    times = [r["time"] for r in records]
    labels = [r.get("label") for r in records]
    base = {"pattern": pattern, "steady": False, "start": None, "end": times[-1] if times else None,
            "length": 0.0, "samples": 0, "series": {}, "rule": rule.to_dict()}
    if not labels or labels[-1] != pattern:
        base["reason"] = f"the last label is {labels[-1] if labels else None}, not {pattern}"
        return base
    k = len(labels) - 1
    while k > 0 and labels[k - 1] == pattern:
        k -= 1
    base["since"] = times[k]
    sub = records[k:]
    data = {name: [r.get(name, math.nan) for r in sub] for name in SERIES}
    bad = [n for n, v in data.items() if not np.all(np.isfinite(np.asarray(v, float)))]
    if bad:
        base["reason"] = "undefined in some frames: " + ", ".join(bad)
        return base
    w = steady_window([r["time"] for r in sub], data, rule).to_dict()
    w["start_index"] += k
    w["pattern"], w["since"] = pattern, times[k]
    return w


def _on_segment(frame) -> dict:
    r = classify(frame, variants=False)
    return {"label": r.label, **frame_series(frame, r)}


def run_seed(scene: MDScene, seed: int, out: Path, pattern: str, window: float,
             sample_every: int, frame_every: int | None = None, start: str = "random",
             threads: int | None = None, rule: SteadyRule = RULE, check_every: int = 5) -> SeedRun:
    """Run one seed until its window is steady and ``window`` t0 long, or ``scene.steps``.

    A frame every ``sample_every`` sheared steps is classified, its series recorded and, while
    the label is ``pattern``, kept in memory (the window's frames come from these); the
    trajectory file gets a frame every ``frame_every`` steps (default: every sample). The stop
    rule is asked every ``check_every`` samples. A killed run continues from its checkpoint; the
    frames before the restart then come from the trajectory file."""
    rule = SteadyRule(**{**rule.to_dict(), "min_length": float(window)})
    frame_every = sample_every if frame_every is None else frame_every
    if frame_every % sample_every:
        raise ParameterError("frame_every", frame_every, f"a multiple of sample_every = {sample_every}")
    kept = []

    def on_segment(frame):
        rec = _on_segment(frame)
        if rec["label"] == pattern:
            kept.append(frame)
        else:
            kept.clear()
        return rec

    def stop(records):
        if len(records) % check_every:
            return False
        return bool(seed_window(records, pattern, rule)["steady"])

    thermo_every = max(sample_every // 5, 1)
    while sample_every % thermo_every:
        thermo_every -= 1
    plan = RunPlan(scene, seed, steps=scene.steps, start=start, out=out, resume=True,
                   mismatch="restart", segment_every=sample_every, trajectory_every=frame_every,
                   thermo_every=thermo_every, checkpoint_every=20 * frame_every,
                   on_segment=on_segment, stop=stop, threads=threads,
                   log_header={"job": "report", "pattern": pattern, "window_t0": window})
    t0 = time.perf_counter()
    done = run(plan)
    w = seed_window(done.records, pattern, rule)
    frames = []
    if w.get("start") is not None:
        lo = w["start"] - 1e-9
        frames = [f for f in kept if f.time >= lo]
        if done.resumed_from_step is not None:  # the samples before the restart are not in memory
            first = frames[0].time if frames else math.inf
            frames = [f for f in read_xyz(plan.trajectory_path, shear_rate=scene.shear_rate)
                      if lo <= f.time < first - 1e-9] + frames
    return SeedRun(seed, done.records, w, frames, done.summary, time.perf_counter() - t0,
                   done.stopped_early)


def _run_seed_job(args):
    return run_seed(*args)


def _compile_kernels(scene: MDScene, pattern: str, sample_every: int) -> None:
    """Compile (or load) every kernel a seed uses, once, before the seeds start: on a fresh
    install each spawned process would otherwise compile the same kernels at the same time
    (numba's cache is per source tree, so the processes then load them from it)."""
    tiny = scene.replace(N=max(300, int(math.ceil(scene.density * (2 * (scene.cutoff + scene.skin)) ** 3))),
                         equilibration_time=2 * scene.dt, steps=2 * sample_every)
    with tempfile.TemporaryDirectory() as tmp:
        run_seed(tiny, 0, Path(tmp), pattern, window=1.0, sample_every=sample_every, threads=1)


def run_seeds(scene: MDScene, seeds, out: Path, pattern: str, window: float, sample_every: int,
              frame_every: int | None = None, start: str = "random", rule: SteadyRule = RULE,
              on_done=None) -> list[SeedRun]:
    """All seeds in parallel processes (module docstring); ``on_done(SeedRun)`` after each."""
    seeds = list(seeds)
    # numba's pool is at most NUMBA_NUM_THREADS wide (the engine refuses more threads)
    cores = min(os.cpu_count() or 1, numba.config.NUMBA_NUM_THREADS)
    threads = max(1, cores // len(seeds))
    jobs = [(scene, s, Path(out) / f"seed{s}", pattern, window, sample_every, frame_every, start,
             threads, rule) for s in seeds]
    if len(seeds) == 1:
        res = [_run_seed_job(jobs[0])]
        if on_done:
            on_done(res[0])
        return res
    _compile_kernels(scene, pattern, sample_every)
    out_runs = {}
    # spawn: numba's thread pools do not survive a fork
    with ProcessPoolExecutor(max_workers=len(seeds), mp_context=get_context("spawn")) as ex:
        futs = {ex.submit(_run_seed_job, j): j[1] for j in jobs}
        for f in futs:
            r = f.result()
            out_runs[r.seed] = r
            if on_done:
                on_done(r)
    return [out_runs[s] for s in seeds]


def window_blocks(runs: list[SeedRun], blocks_per_seed: int = BLOCKS_PER_SEED) -> tuple[list, list]:
    """(frames, block labels) of all seeds' windows: each window cut into ``blocks_per_seed``
    contiguous blocks (fewer if it has fewer frames), labelled ``(seed, k)``."""
    frames, labels = [], []
    for r in runs:
        F = len(r.frames)
        if F == 0:
            continue
        nb = max(1, min(blocks_per_seed, F))
        edges = np.linspace(0, F, nb + 1).astype(int)
        for k in range(nb):
            for f in r.frames[edges[k]:edges[k + 1]]:
                frames.append(f)
                labels.append((r.seed, k))
    return frames, labels


def main_slab_numbers(frames, labels, slab=(0.0, 1.0), bins: int = 60,
                      vrange=(-6.0, 6.0)) -> dict:
    """The main-slab Cartesian moments (:data:`MAIN_QUANTITIES`) with block errors, the number
    of blocks and the samples, from labelled frames."""
    rm = RotatedMoments(slab=slab, reference="interface", center=True, bins=bins, range=vrange)
    for f, b in zip(frames, labels, strict=True):
        rm.compute(f, block=b)
    orders = (2, 3, 4)
    vec, cov, lab = rm.cartesian_moments(orders, 0)
    idx = {(n - k, k): i for i, (n, k) in enumerate(lab)}
    out = {"blocks": rm.blocks_used, "samples": int(rm.count), "frames": len(frames),
           "values": {}, "errors": {}}
    bc = rm.moment_block_covariance(orders, 0)
    out["shrinkage"] = bc[0].shrinkage if bc is not None else None
    for name, ab in MAIN_QUANTITIES.items():
        i = idx[ab]
        out["values"][name] = float(vec[i])
        out["errors"][name] = float(math.sqrt(max(cov[i, i], 0.0)))
    return out


def seed_table(runs: list[SeedRun], blocks_per_seed: int = BLOCKS_PER_SEED) -> dict:
    """Per-seed numbers (None for a seed without a steady window) and the pooled main-slab
    numbers of the steady seeds, and the seed spread against the block errors:
    for each quantity chi^2 = sum_s (m_s - m_w)^2 / e_s^2 about the weighted mean m_w, with
    S - 1 degrees of freedom, and its p-value, beside the error of the ensemble mean from the
    seed means alone (seed std / sqrt(S)); ``spread_total`` pools all quantities (they are
    correlated, so its p-value is indicative)."""
    per = []
    steady = [r for r in runs if r.window.get("steady") and r.frames]
    for r in runs:
        if r not in steady:
            per.append({"seed": r.seed, "window": r.window, "numbers": None})
            continue
        fr, lab = window_blocks([r], blocks_per_seed)
        per.append({"seed": r.seed, "window": r.window, "numbers": main_slab_numbers(fr, lab)})
    fr, lab = window_blocks(steady, blocks_per_seed)
    pooled = main_slab_numbers(fr, lab) if fr else None
    spread = {}
    have = [p for p in per if p["numbers"] is not None]
    tot, dof = 0.0, 0
    if len(have) >= 2:
        for name in MAIN_QUANTITIES:
            m = np.array([p["numbers"]["values"][name] for p in have])
            e = np.array([p["numbers"]["errors"][name] for p in have])
            if not np.all(e > 0):
                continue
            w = 1 / e**2
            mw = float((w * m).sum() / w.sum())
            c = float(((m - mw) ** 2 * w).sum())
            spread[name] = {"chi2": c, "dof": len(m) - 1, "p": float(stats.chi2.sf(c, len(m) - 1)),
                            "seed_std": float(m.std(ddof=1)),
                            # the error of the ensemble mean from the seed means alone: it holds
                            # whatever the correlation inside a seed, with S - 1 dof
                            "seed_mean_error": float(m.std(ddof=1) / math.sqrt(len(m))),
                            "block_error_rms": float(np.sqrt(np.mean(e**2)))}
            tot += c
            dof += len(m) - 1
    summary = ({"chi2": tot, "dof": dof, "chi2_dof": tot / dof, "p": float(stats.chi2.sf(tot, dof))}
               if dof else None)
    return {"per_seed": per, "pooled": pooled, "spread": spread, "spread_total": summary,
            "blocks_per_seed": blocks_per_seed}
