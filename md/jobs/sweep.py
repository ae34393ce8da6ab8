"""Resumable phase-diagram sweeps over (n*, gamma-dot*, zeta*) and seeds, on Dask.

The paper's phase diagrams (Sec. III A, Fig. phasediagram, Table I) classify the steady pattern
of one MD run per state point (n*, gamma-dot*, zeta*) and initial-velocity seed. This module runs
such a grid as independent tasks on ``dask.distributed``: a :class:`distributed.LocalCluster` of
``K`` single-threaded worker processes by default, or any scheduler given by address (a
multi-node cluster started by dask-jobqueue, say; see ``docs/sweeps.md``).

Persistence and resumption
--------------------------
Every run (point, seed) has a deterministic result file
``DIR/runs/<point>-<scene hash>/seed<k>.json`` (see :func:`result_path`), written atomically
(:func:`powdershear.atomic_write_json`) by the worker as soon as the run ends, with the
scene, the seed, the status (``done`` or ``failed``), the phase, the engine's summary, the
message of a failure, the toolkit version and the timings. A result therefore either exists
complete or not at all; a SIGKILL at any moment loses at most the runs in flight. Running the
same sweep again on the same ``DIR`` skips every run whose file is a complete ``done`` record of
the same scene and seed, and runs everything else again (failed, unfinished, never started,
unreadable). The scene hash in the folder name keeps runs of different ``N``, ``steps`` or any
other scene field apart.

Task functions
--------------
A task is ``task(scene: MDScene, seed: int, out_dir: Path, **options) -> dict`` returning at least
``phase`` (one of md.jobs.sweep_grid.VERDICTS) and optionally ``summary`` (JSON-able); raising means the run
failed, and the exception's message is recorded. Tasks are looked up by name in :data:`TASKS`
(so they travel to remote workers as a name), their options are validated by
:data:`TASK_OPTIONS`: ``md`` (:func:`run_point`, the real engine and classifier; option
``checkpoint_every``) is the default; ``lammps`` (:func:`lammps_task`) classifies the final frames of
LAMMPS runs of exported decks (:func:`export_lammps`); ``sleep`` (:func:`sleep_task`) only
sleeps, the workload of :func:`scheduling_overhead`. A task may also be named
``"module:function"`` (:func:`resolve_task`), imported on the worker: the tests run the resume
and fault logic with such cheap stand-ins.
"""

from __future__ import annotations

import importlib
import json
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numba
import numpy as np

from md.analysis.phases import classify
from md.core.frame import Frame
from md.engine.driver import RunFiles, RunPlan, run, simulate
from md.formats.dump import iter_lammps_dump
from md.formats.lammps_input import lammps_deck
from md.jobs.settle import check_hold, check_segment, settle_point
from md.jobs.sweep_grid import VERDICTS, SweepGrid, load_result, make_record, result_path
from md.scene import MDScene
from powdershear import (
    ParameterError,
    Timer,
    atomic_write_json,
    atomic_write_text,
    check_int,
    check_real,
    progress,
    to_jsonable,
    toolkit_version,
)
from powdershear.lock import FolderLock

__all__ = [
    "TASKS",
    "resolve_task",
    "run_point",
    "sleep_task",
    "lammps_task",
    "export_lammps",
    "execute_run",
    "run_sweep",
    "point_phases",
    "scheduling_overhead",
]

SCHEDULERS = ("local", "threads", "synchronous")


# --------------------------------------------------------------------------------------------
# task functions
# --------------------------------------------------------------------------------------------
def _final_frame(summary: Any, out_dir: Path):
    """The final configuration of a run from what ``md.engine.simulate`` gave back."""

    if isinstance(summary, Mapping):
        for k in ("frame", "final_frame"):
            if isinstance(summary.get(k), Frame):
                return summary[k]
    for name in ("final.npz", "final_frame.npz", "frame.npz", "checkpoint.npz"):
        p = out_dir / name
        if p.exists():
            with np.load(p) as d:
                keys = set(d.files)
                if {"positions", "velocities", "box_length"} <= keys:
                    return Frame(d["positions"], d["velocities"], float(d["box_length"]),
                                 shear_offset=float(d["shear_offset"]) if "shear_offset" in keys else 0.0,
                                 shear_rate=float(d["shear_rate"]) if "shear_rate" in keys else 0.0)
    return None


def _phase_label(result: Any) -> str:
    """The pattern name from whatever the classifier returns (a str, an object, a mapping)."""
    if isinstance(result, str):
        return result
    if isinstance(result, Mapping):
        for k in ("label", "phase", "pattern"):
            if k in result:
                return str(result[k])
    for k in ("label", "phase", "pattern"):
        v = getattr(result, k, None)
        if isinstance(v, str):
            return v
    raise RuntimeError(f"cannot read a phase label from the classifier's {type(result).__name__}")


def _classification(result: Any) -> Any:
    """What the classifier says beyond the label (reason, confidence, margins), JSON-able."""
    if hasattr(result, "to_dict"):
        try:
            return to_jsonable(result.to_dict())
        except Exception:  # noqa: BLE001 -- details are optional
            return None
    return to_jsonable(result) if isinstance(result, Mapping) else None


def _finished_engine_output(scene: MDScene, seed: int, out_dir: Path) -> dict | None:
    """The summary of an engine run already finished in ``out_dir`` (same scene and seed)."""
    try:
        summary = json.loads((out_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if (summary.get("seed") != seed or summary.get("scene") != to_jsonable(scene.to_dict())
            or summary.get("steps") != scene.steps or not (out_dir / "final.npz").exists()):
        return None
    return summary


THERMO_EVERY = 100  # thermo interval of the sweep's MD runs (md.engine.simulate's default)


def check_checkpoint_every(value: Any) -> int:
    """0 (no checkpoints) or a multiple of the thermo interval, so that a continued run has
    exactly the thermo samples of an uninterrupted one."""
    k = check_int("checkpoint_every", value, 0)
    if k % THERMO_EVERY:
        raise ParameterError("checkpoint_every", value, f"0 or a multiple of {THERMO_EVERY} "
                             "(the thermo interval)")
    return k


def _simulate_resumable(scene: MDScene, seed: int, out_dir: Path, checkpoint_every: int,
                        thermo_every: int = THERMO_EVERY) -> dict:
    """``md.engine.simulate`` that checkpoints every ``checkpoint_every`` sheared steps and,
    when ``out_dir`` holds a checkpoint of this scene and seed (a run killed mid-way), continues
    from it (bit for bit, md/engine/driver.py) with the thermo rows saved up to that step; an
    unreadable or foreign checkpoint is replaced by a fresh run. Writes the files of
    ``simulate`` (thermo, checkpoint.npz, final.npz, summary.json)."""

    plan = RunPlan(scene, int(seed), steps=scene.steps, out=Path(out_dir), resume=True,
                   mismatch="restart", checkpoint_every=checkpoint_every, thermo_every=thermo_every,
                   files=RunFiles(log=None))
    return run(plan).summary


def run_point(scene: MDScene, seed: int, out_dir: Path, checkpoint_every: int = 0) -> dict:
    """The real task: one MD run (``md.engine.simulate``) and the classification of its final
    frame into the patterns of Fig. steady (``md.analysis.phases.classify``).

    Runs the set-up of Sec. II B and ``scene.steps`` sheared steps, writing the engine's files
    (summary.json, final.npz, thermo, checkpoint) in ``out_dir``. If ``out_dir`` already holds a
    finished engine run of the same scene and seed (a sweep killed after the MD and before its
    record was written, or a failed classification), the MD is not repeated. With
    ``checkpoint_every`` > 0 the run checkpoints and a run killed mid-way continues from its
    last checkpoint (:func:`_simulate_resumable`). Raises on a blow-up, if the classifier fails,
    or if no final frame is found.
    """
    checkpoint_every = check_checkpoint_every(checkpoint_every)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = _finished_engine_output(scene, seed, out_dir)
    reused = summary is not None
    if summary is None and checkpoint_every:
        summary = _simulate_resumable(scene, int(seed), out_dir, checkpoint_every)
    elif summary is None:
        summary = simulate(scene, int(seed), steps=scene.steps, out=out_dir,
                           thermo_every=THERMO_EVERY)
    frame = _final_frame(summary, out_dir)
    if frame is None:
        raise RuntimeError(f"no final frame from md.engine.simulate in {out_dir}")
    verdict = classify(frame)  # if it raises, the MD output stays in out_dir for the next sweep
    phase = _phase_label(verdict)
    if isinstance(summary, Mapping):
        summary = {k: v for k, v in summary.items() if k not in ("frame", "final_frame", "scene")}
        summary["reused_engine_output"] = reused
        summary["classification"] = _classification(verdict)
    return {"phase": phase, "summary": to_jsonable(summary)}


LAMMPS_DECK = "lammps/deck.in"  # relative to a run's folder
LAMMPS_FINAL = "final.lammpstrj"  # written by the deck beside itself, after the run


def lammps_task(scene: MDScene, seed: int, out_dir: Path, **_options) -> dict:
    """Classify the final frame of a LAMMPS run of the deck exported by :func:`export_lammps`.

    Reads ``out_dir/lammps/final.lammpstrj`` (written by the deck's closing ``write_dump``);
    raises if it is missing (the deck has not been run yet) or does not match the scene.
    """

    dump = Path(out_dir) / Path(LAMMPS_DECK).parent / LAMMPS_FINAL
    if not dump.exists():
        raise RuntimeError(f"no LAMMPS output {dump}: run the exported deck first")
    frame = None
    for fr in iter_lammps_dump(dump, shear_rate=scene.shear_rate, dt=scene.dt):
        frame = fr
    if frame is None or frame.N != scene.N or abs(frame.box_length / scene.box_length - 1) > 1e-9:
        raise RuntimeError(f"{dump} does not hold a final frame of this scene (N = {scene.N}, "
                           f"L = {scene.box_length:.6g})")
    verdict = classify(frame)
    return {"phase": _phase_label(verdict),
            "summary": {"source": "lammps", "dump": str(dump), "step": frame.step, "N": frame.N,
                        "classification": _classification(verdict)}}


def sleep_task(scene: MDScene, seed: int, out_dir: Path, seconds: float = 0.2) -> dict:
    """A run that only sleeps ``seconds`` and returns ``unclear``: the workload with which
    :func:`scheduling_overhead` measures what the schedulers add to each run."""
    time.sleep(seconds)
    return {"phase": "unclear", "summary": {"slept_seconds": seconds}}


#: name -> task function; a name (not a function) travels to the workers.
TASKS: dict[str, Callable[[MDScene, int, Path], dict]] = {"md": run_point, "lammps": lammps_task,
                                                            "sleep": sleep_task, "settle": settle_point}

#: task name -> {option name: validator}
TASK_OPTIONS: dict[str, dict[str, Callable[[Any], Any]]] = {
    "md": {"checkpoint_every": check_checkpoint_every}, "lammps": {},
    "sleep": {"seconds": lambda v: check_real("seconds", v, 0.0, 60.0)},
    "settle": {"hold": check_hold, "segment": check_segment}}


def resolve_task(task: str) -> Callable[..., dict]:
    """The task function of ``task``: a name of :data:`TASKS`, or ``"module:function"``, a
    function the worker imports (so that a task of one's own, or a test's, runs on the workers
    whose ``sys.path`` holds its module; it takes no options)."""
    if isinstance(task, str) and task in TASKS:
        return TASKS[task]
    valid = "one of " + ", ".join(TASKS) + " or an importable module:function"
    if not isinstance(task, str) or task.count(":") != 1:
        raise ParameterError("task", task, valid)
    module, name = task.split(":")
    try:
        fn = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError) as e:
        raise ParameterError("task", task, valid, f"{type(e).__name__}: {e}") from None
    if not callable(fn):
        raise ParameterError("task", task, valid, "not callable")
    return fn


def export_lammps(grid: SweepGrid, out: str | os.PathLike, thermo_every: int = 1000) -> list[dict]:
    """Write a LAMMPS deck (``md.formats.lammps.lammps_deck``: the paper's set-up and the sheared run)
    for every run of the grid not yet done in ``out``, at ``<run folder>/lammps/deck.in``.

    Each deck ends with ``write_dump`` of the final frame to ``final.lammpstrj`` beside it (run
    it from its folder); ``sweep --from-lammps`` then classifies those frames into the same
    result files. ``out/lammps_decks.txt`` lists the decks, one a line, for a job array.
    """

    out = Path(out).resolve()
    rows = []
    for scene, seed in grid.runs():
        path = result_path(out, scene, seed)
        rec = load_result(path, scene, seed)
        if rec is not None and rec["status"] == "done":
            continue
        deck = path.with_suffix("") / LAMMPS_DECK
        text = lammps_deck(scene, seed, thermo_every=thermo_every)
        text += ("# the final frame for python -m md sweep --from-lammps\n"
                 f"write_dump      all custom {LAMMPS_FINAL} id type x y z vx vy vz modify sort id "
                 "format float %.17g\n")
        atomic_write_text(deck, text)
        rows.append({"density": scene.density, "shear_rate": scene.shear_rate,
                     "dissipation": scene.dissipation, "seed": seed, "deck": str(deck),
                     "path": str(path)})
    atomic_write_text(out / "lammps_decks.txt", "".join(r["deck"] + "\n" for r in rows))
    return rows


def _pin_numba_threads() -> None:
    """Set NUMBA_NUM_THREADS to the width numba's pool started with. numba re-reads its
    environment at every compilation and raises if the variable then differs from the running
    pool ("Cannot set NUMBA_NUM_THREADS to a different value once the threads have been
    launched"); runs of a sweep on Dask workers failed so, the worker's environment having
    changed under it."""
    os.environ["NUMBA_NUM_THREADS"] = str(numba.config.NUMBA_NUM_THREADS)


def execute_run(task: str, scene_dict: dict, seed: int, path: str, options: dict | None = None) -> dict:
    """Run one task on a worker and persist its record atomically at ``path``; return it.

    ``options`` are keyword arguments of the task (e.g. ``checkpoint_every`` of ``md``).

    Any exception of the task becomes a ``failed`` record with the exception's message and the
    tail of its traceback; the record is written before this function returns.
    """
    scene = MDScene.from_dict(scene_dict)
    p = Path(path)
    run_dir = p.with_suffix("")
    _pin_numba_threads()
    with Timer() as t:
        try:
            fn = resolve_task(task)
            res = dict(fn(scene, int(seed), run_dir, **(options or {})))
            phase = str(res.get("phase", "unclear"))
            if phase not in VERDICTS:
                raise RuntimeError(f"task returned an unknown phase {phase!r}")
            status, summary, message = "done", to_jsonable(res.get("summary")), ""
        except Exception as e:  # noqa: BLE001 -- every failure is recorded, not lost
            tb = traceback.format_exc().strip().splitlines()[-6:]
            status, phase, summary = "failed", None, {"traceback": tb}
            message = f"{type(e).__name__}: {e}"
    rec = make_record(scene, seed, status, phase, summary, message, t.seconds)
    rec["task"], rec["task_options"] = task, dict(options or {})
    try:
        atomic_write_json(p, rec)
        rec["written_by_worker"] = True
    except OSError:  # e.g. no shared file system: the client writes it
        rec["written_by_worker"] = False
    return rec


# --------------------------------------------------------------------------------------------
# schedulers
# --------------------------------------------------------------------------------------------
def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ParameterError("scheduler", "local", "'synchronous' (dask.distributed is not "
                             "installed; pip install 'powdershear[dask]')") from None
    return distributed


class _Synchronous:
    """In-process, one run after the other; for debugging (no Dask needed)."""

    def map_runs(self, jobs):
        for job in jobs:
            try:
                yield job, execute_run(*job), None
            except Exception as e:  # noqa: BLE001
                yield job, None, e

    def close(self):
        pass


class _Dask:
    def __init__(self, scheduler: str, workers: int, connect_timeout: float = 30.0):
        distributed = _import_distributed()
        self.distributed = distributed
        self.cluster = None
        if scheduler in ("local", "threads"):
            kw = {}
            if scheduler == "local":  # share the cores: numba threads per worker process
                per = str(max(1, (os.cpu_count() or 1) // workers))
                kw["env"] = {"NUMBA_NUM_THREADS": per, "OMP_NUM_THREADS": per}
            self.cluster = distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=(scheduler == "local"),
                dashboard_address=None, silence_logs=40, **kw)
            self.client = distributed.Client(self.cluster)
        elif scheduler.endswith(".json") and os.path.exists(scheduler):
            self.client = distributed.Client(scheduler_file=scheduler, timeout=connect_timeout)
        else:
            try:
                self.client = distributed.Client(scheduler, timeout=connect_timeout)
            except OSError as e:
                raise ParameterError("scheduler", scheduler, "local, threads, synchronous, a "
                                     "scheduler address (tcp://host:port) or a scheduler file",
                                     f"cannot connect: {e}") from None

    def map_runs(self, jobs):
        futures = {}
        for job in jobs:
            path = job[3]
            key = f"sweep-{Path(path).parent.name}-{Path(path).stem}-{os.getpid()}"
            fut = self.client.submit(execute_run, *job, key=key, pure=False, retries=0)
            futures[fut] = job
        for fut in self.distributed.as_completed(list(futures)):
            job = futures.pop(fut)
            try:
                yield job, fut.result(), None
            except Exception as e:  # noqa: BLE001 -- a worker died (KilledWorker) and the like
                yield job, None, e
            fut.release()

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


# --------------------------------------------------------------------------------------------
# the sweep
# --------------------------------------------------------------------------------------------
def _lock(out: Path):
    """The sweep's exclusive lock on ``out/.sweep.lock`` (powdershear/lock.py): a live holder
    refuses this sweep with one line; a lock left by a dead sweep is taken over, said on stderr;
    released by the OS if the process dies."""
    return FolderLock(out, ".sweep.lock", what="sweep").acquire()


def _clean_temporaries(out: Path) -> int:
    """Remove temporary files of atomic writes interrupted by a kill (never results)."""
    n = 0
    runs = out / "runs"
    if runs.is_dir():
        for p in runs.glob("*/.seed*.json.*.tmp"):
            try:
                p.unlink()
                n += 1
            except OSError:
                pass
    return n


def run_sweep(grid: SweepGrid, out: str | os.PathLike, scheduler: str = "local", workers: int = 2,
              task: str = "md", show_progress: bool | None = None,
              connect_timeout: float = 30.0, task_options: Mapping[str, Any] | None = None) -> dict:
    """Run (or resume) the sweep; return ``runs``, ``counts``, ``points`` and ``timings``.

    ``scheduler``: ``local`` (LocalCluster of ``workers`` single-threaded processes), ``threads``
    (LocalCluster in this process, for tests), ``synchronous`` (no Dask), a scheduler address or
    a scheduler file (``connect_timeout`` seconds to reach it). ``counts``: ``done`` and
    ``failed`` for the runs made now, ``skipped`` for
    runs already done in ``out`` before this call. ``task_options``: keyword arguments of the
    task (``{"checkpoint_every": K}`` for ``md``).
    """
    resolve_task(task)
    workers = check_int("workers", workers, 1, 100000)
    connect_timeout = check_real("connect_timeout", connect_timeout, 0.0, lo_open=True)
    if not isinstance(scheduler, str) or not (
            scheduler in SCHEDULERS or ":" in scheduler or
            (scheduler.endswith(".json") and os.path.exists(scheduler))):
        raise ParameterError("scheduler", scheduler, "local, threads, synchronous, a scheduler "
                             "address (tcp://host:port) or an existing scheduler file (*.json)")
    out = Path(out).resolve()  # workers elsewhere (another cwd, another node) write here too
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    lock = _lock(out)
    try:
        _clean_temporaries(out)
        options = {}
        for k, v in dict(task_options or {}).items():
            if k not in TASK_OPTIONS.get(task, {}):
                raise ParameterError(k, v, f"an option of task '{task}': "
                                     + (", ".join(TASK_OPTIONS.get(task, {})) or "none"))
            options[k] = TASK_OPTIONS[task][k](v)
        atomic_write_json(out / "sweep.json", {"grid": grid.to_dict(), "task": task,
                                               "task_options": options,
                                               "toolkit_version": toolkit_version()})
        entries, jobs = [], []
        for scene, seed in grid.runs():
            path = result_path(out, scene, seed)
            entry = {"density": scene.density, "shear_rate": scene.shear_rate,
                     "dissipation": scene.dissipation, "seed": seed, "path": str(path)}
            rec = load_result(path, scene, seed)
            if rec is not None and rec["status"] == "done":
                entry.update(status="done", phase=rec["phase"], skipped=True, message="")
            else:
                entry.update(status=None, phase=None, skipped=False, message="")
                jobs.append((task, to_jsonable(scene.to_dict()), seed, str(path), options))
            entries.append(entry)
        by_path = {e["path"]: e for e in entries}
        with Timer() as t_all:
            if jobs:
                with Timer() as t_start:
                    backend = (_Synchronous() if scheduler == "synchronous"
                               else _Dask(scheduler, workers, connect_timeout))
                timings["scheduler_start_seconds"] = t_start.seconds
                try:
                    bar = progress(total=len(jobs), desc="sweep", enabled=show_progress)
                    for job, rec, err in backend.map_runs(jobs):
                        e = by_path[job[3]]
                        if rec is None:  # the task never returned: record why, do not lose it
                            scene = MDScene.from_dict(job[1])
                            rec = make_record(scene, job[2], "failed", None, None,
                                          f"{type(err).__name__}: {err}", float("nan"))
                            atomic_write_json(job[3], rec)
                        elif not rec.pop("written_by_worker", False) or not Path(job[3]).exists():
                            atomic_write_json(job[3], rec)
                        e.update(status=rec["status"], phase=rec["phase"], message=rec["message"])
                        summ = rec.get("summary")
                        if isinstance(summ, Mapping) and summ.get("warnings"):
                            e["warnings"] = list(summ["warnings"])
                        bar.update(1)
                    bar.close()
                finally:
                    backend.close()
        timings["sweep_seconds"] = t_all.seconds
    finally:
        lock.release()
    counts = {"done": sum(e["status"] == "done" and not e["skipped"] for e in entries),
              "failed": sum(e["status"] == "failed" for e in entries),
              "skipped": sum(e["skipped"] for e in entries),
              "total": len(entries)}
    return {"runs": entries, "counts": counts, "points": point_phases(entries), "timings": timings}


def point_phases(entries: Sequence[Mapping]) -> list[dict]:
    """Per state point: the phases of its done seeds and a verdict.

    ``phase`` is the common phase when every done seed agrees, ``"varies"`` when they disagree
    (the paper's initial-velocity dependence, a cross in Fig. phasediagram), None when no seed
    is done.
    """
    groups: dict[tuple, list] = {}
    for e in entries:
        groups.setdefault((e["density"], e["shear_rate"], e["dissipation"]), []).append(e)
    out = []
    for (n, g, z), es in groups.items():
        phases = [e["phase"] for e in es if e["status"] == "done"]
        verdict = None if not phases else phases[0] if len(set(phases)) == 1 else "varies"
        out.append({"density": n, "shear_rate": g, "dissipation": z,
                    "seeds": [e["seed"] for e in es], "phases": [e["phase"] for e in es],
                    "done": len(phases), "failed": sum(e["status"] == "failed" for e in es),
                    "phase": verdict})
    return out


def scheduling_overhead(runs: int = 32, seconds: float = 0.2, workers: int = 2,
                        schedulers: Sequence[str] = ("synchronous", "threads", "local")) -> list[dict]:
    """Wall time of a sweep of ``runs`` sleep tasks of ``seconds`` each per scheduler, side by
    side in one process, against the ideal ``runs * seconds / workers`` (1 worker if
    synchronous). Prints nothing; see ``python -m md.jobs.sweep``."""
    import tempfile

    runs = check_int("runs", runs, 2, 100000)
    seconds = check_real("seconds", seconds, 0.0, 60.0)
    rows = []
    grid = SweepGrid(densities=(0.305,), shear_rates=tuple(np.geomspace(0.01, 1.0, runs // 2)),
                     dissipations=(1.0,), seeds=(0, 1), base=MDScene(N=500, steps=10))
    for sched in schedulers:
        with tempfile.TemporaryDirectory() as tmp, Timer() as t:
            res = run_sweep(grid, tmp, scheduler=sched, workers=workers, task="sleep",
                            show_progress=False, task_options={"seconds": seconds})
        n = res["counts"]["total"]
        ideal = n * seconds / (1 if sched == "synchronous" else workers)
        start = res["timings"].get("scheduler_start_seconds", 0.0)
        rows.append({"scheduler": sched, "runs": n, "failed": res["counts"]["failed"],
                     "wall_seconds": t.seconds,
                     "ideal_seconds": ideal, "start_seconds": start,
                     "overhead_per_run_ms": 1e3 * (t.seconds - start - ideal) / n})
    return rows


if __name__ == "__main__":  # python -m md.jobs.sweep: the scheduling overhead, side by side
    from md.jobs.sweep import scheduling_overhead as _overhead  # the importable module, for workers

    print(f"{'scheduler':<12} {'runs':>5} {'failed':>6} {'wall s':>8} {'ideal s':>8} {'start s':>8} "
          f"{'ms/run extra':>13}")
    for r in _overhead():
        print(f"{r['scheduler']:<12} {r['runs']:>5} {r['failed']:>6} {r['wall_seconds']:8.2f} "
              f"{r['ideal_seconds']:8.2f} {r['start_seconds']:8.2f} {r['overhead_per_run_ms']:13.1f}")
