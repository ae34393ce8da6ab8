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

from md.analysis.covariance import between_runs, block_covariance, runs_of
from md.analysis.phases import classify
from md.analysis.series import SERIES, frame_series
from md.analysis.steady import RULE, SteadyRule, steady_window
from md.analysis.vdf import RotatedMoments
from md.engine.driver import RunPlan, run
from md.formats.xyz import read_xyz
from md.scene import MDScene
from powdershear import ParameterError, check_int

__all__ = ["SeedRun", "seed_window", "run_seed", "run_seeds", "window_blocks", "main_slab_numbers",
           "main_slab_sums", "numbers_from_sums", "seed_spread", "seed_table", "window_sums",
           "table_from_sums", "BLOCKS_PER_SEED",
           "MAIN_QUANTITIES"]

#: contiguous blocks each seed's window is cut into for the covariance: 16 blocks of the
#: report's 70 t0 window are 4.4 t0 long (9 frames). On the recorded five-seed run the pooled
#: errors are the same within their own scatter at 8 to 32 blocks per seed (<u_y^4>: 1.45-1.62 %),
#: so such blocks are long enough, and each seed's error rests on 15 dof, where 4 blocks gave
#: errors with 3 dof that scatter by +-80 % and a seed-spread chi^2 that is not chi^2
#: distributed (docs/analysis.md)
BLOCKS_PER_SEED = 16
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
    frames = [f for r in runs for f in r.frames]
    return frames, _labels([r.seed for r in runs for _ in r.frames], blocks_per_seed)


def main_slab_sums(frames, slab=(0.0, 1.0), bins: int = 60, vrange=(-6.0, 6.0)) -> tuple:
    """Per frame: the main-slab samples (F,) and the sums (F, Q) of the :data:`MAIN_QUANTITIES`
    (fluctuation velocity about the frame's slab mean, interface frame) -- all that the block
    estimates of any blocking need; the report keeps them (``main_slab_frames.npz``)."""
    rm = RotatedMoments(slab=slab, reference="interface", center=True, bins=bins, range=vrange)
    for i, f in enumerate(frames):
        rm.compute(f, block=i)
    return rm.frame_moment_sums(list(MAIN_QUANTITIES.values()), 0)


def numbers_from_sums(counts, sums, labels) -> dict:
    """The main-slab numbers (values, block errors, blocks, samples, shrinkage) from per-frame
    samples and sums (:func:`main_slab_sums`) and a block label per frame."""
    counts, sums = np.asarray(counts, float), np.asarray(sums, float)
    groups = {}
    for i, b in enumerate(labels):
        groups.setdefault(b, []).append(i)
    est = np.array([sums[g].sum(axis=0) / counts[g].sum() for g in groups.values()])
    out = {"blocks": len(groups), "samples": int(round(counts.sum())), "frames": len(labels),
           "values": {}, "errors": {}, "shrinkage": None}
    mean = sums.sum(axis=0) / counts.sum()
    err = block_err = np.full(len(mean), np.nan)
    if len(groups) >= 2:
        bc = block_covariance(est)
        err = block_err = bc.stderr
        out["shrinkage"] = bc.shrinkage
        runs = runs_of(groups)
        if runs is not None:
            # the pooled error holds the variance between the seeds (DerSimonian-Laird)
            br = between_runs(est, [counts[g].sum() for g in groups.values()], runs)
            err = np.sqrt(block_err**2 + br.added)
            out["tau2"] = dict(zip(MAIN_QUANTITIES, br.tau2.tolist(), strict=True))
            out["block_errors"] = dict(zip(MAIN_QUANTITIES, block_err.tolist(), strict=True))
    for q, name in enumerate(MAIN_QUANTITIES):
        out["values"][name] = float(mean[q])
        out["errors"][name] = float(err[q])
    return out


def main_slab_numbers(frames, labels, slab=(0.0, 1.0), bins: int = 60,
                      vrange=(-6.0, 6.0)) -> dict:
    """The main-slab Cartesian moments (:data:`MAIN_QUANTITIES`) with block errors, the number
    of blocks and the samples, from labelled frames."""
    return numbers_from_sums(*main_slab_sums(frames, slab, bins, vrange), labels)


def seed_spread(values, errors) -> dict:
    """The spread of S seed means m_s with errors e_s about their weighted mean m_w:
    chi^2 = sum_s (m_s - m_w)^2 / e_s^2 with S - 1 dof, its p-value, the seed std and the error
    of the ensemble mean from the seed means alone (seed std / sqrt(S))."""
    m, e = np.asarray(values, float), np.asarray(errors, float)
    w = 1 / e**2
    mw = float((w * m).sum() / w.sum())
    c = float(((m - mw) ** 2 * w).sum())
    return {"chi2": c, "dof": len(m) - 1, "p": float(stats.chi2.sf(c, len(m) - 1)),
            "seed_std": float(m.std(ddof=1)),
            # the error of the ensemble mean from the seed means alone: it holds whatever the
            # correlation inside a seed, with S - 1 dof
            "seed_mean_error": float(m.std(ddof=1) / math.sqrt(len(m))),
            "block_error_rms": float(np.sqrt(np.mean(e**2)))}


def window_sums(runs: list[SeedRun]) -> dict:
    """The main-slab sums (:func:`main_slab_sums`) of every frame in the steady seeds' windows:
    ``seed``, ``time``, ``counts`` (F,), ``sums`` (F, Q) and the ``quantities`` (names of
    :data:`MAIN_QUANTITIES`), frames in the order of :func:`window_blocks`. Enough to redo the
    seed table at any blocking without the frames (``table_from_sums``)."""
    seeds, times, counts, sums = [], [], [], []
    for r in runs:
        if not (r.window.get("steady") and r.frames):
            continue
        c, p = main_slab_sums(r.frames)
        seeds += [r.seed] * len(r.frames)
        times += [f.time for f in r.frames]
        counts.append(c)
        sums.append(p)
    q = len(MAIN_QUANTITIES)
    return {"seed": np.array(seeds, np.int64), "time": np.array(times, float),
            "counts": np.concatenate(counts) if counts else np.zeros(0),
            "sums": np.concatenate(sums) if sums else np.zeros((0, q)),
            "quantities": np.array(list(MAIN_QUANTITIES))}


def _labels(seed_of_frame, blocks_per_seed: int) -> list:
    """(seed, k) per frame (each seed's frames contiguous, in time order): each seed's frames cut
    into ``blocks_per_seed`` contiguous blocks, fewer if it has fewer frames."""
    out = []
    seed_of_frame = np.asarray(seed_of_frame)
    for sd in dict.fromkeys(seed_of_frame.tolist()):
        F = int((seed_of_frame == sd).sum())
        nb = max(1, min(blocks_per_seed, F))
        edges = np.linspace(0, F, nb + 1).astype(int)
        out += [(sd, k) for k in range(nb) for _ in range(edges[k + 1] - edges[k])]
    return out


def seed_table(runs: list[SeedRun], blocks_per_seed: int = BLOCKS_PER_SEED, sums: dict | None = None) -> dict:
    """Per-seed numbers (None for a seed without a steady window) and the pooled main-slab
    numbers of the steady seeds, and the seed spread against the block errors
    (:func:`seed_spread` per quantity, S - 1 dof); ``spread_total`` pools all quantities (they
    are correlated, so its p-value is indicative). ``sums``: :func:`window_sums` of ``runs``
    when already computed."""
    sums = window_sums(runs) if sums is None else sums
    windows = {r.seed: r.window for r in runs}
    return table_from_sums(sums, blocks_per_seed, [r.seed for r in runs], windows)


def table_from_sums(sums: dict, blocks_per_seed: int = BLOCKS_PER_SEED, seeds=None,
                    windows: dict | None = None) -> dict:
    """:func:`seed_table` from :func:`window_sums` (or the report's ``main_slab_frames.npz``):
    ``seeds`` lists every seed run (those without frames get ``numbers`` None)."""
    blocks_per_seed = check_int("blocks_per_seed", blocks_per_seed, 2, 10**6)
    sd = np.asarray(sums["seed"])
    seeds = list(dict.fromkeys(sd.tolist())) if seeds is None else list(seeds)
    windows = windows or {}
    per = []
    for s in seeds:
        m = sd == s
        if not m.any():
            per.append({"seed": s, "window": windows.get(s), "numbers": None})
            continue
        per.append({"seed": s, "window": windows.get(s),
                    "numbers": numbers_from_sums(sums["counts"][m], sums["sums"][m],
                                                 _labels(sd[m], blocks_per_seed))})
    pooled = (numbers_from_sums(sums["counts"], sums["sums"], _labels(sd, blocks_per_seed))
              if len(sd) else None)
    spread = {}
    have = [p for p in per if p["numbers"] is not None]
    tot, dof = 0.0, 0
    if len(have) >= 2:
        for name in MAIN_QUANTITIES:
            m = np.array([p["numbers"]["values"][name] for p in have])
            e = np.array([p["numbers"]["errors"][name] for p in have])
            if not np.all(e > 0):
                continue
            spread[name] = seed_spread(m, e)
            tot += spread[name]["chi2"]
            dof += spread[name]["dof"]
    summary = ({"chi2": tot, "dof": dof, "chi2_dof": tot / dof, "p": float(stats.chi2.sf(tot, dof))}
               if dof else None)
    return {"per_seed": per, "pooled": pooled, "spread": spread, "spread_total": summary,
            "blocks_per_seed": blocks_per_seed}
