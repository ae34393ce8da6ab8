"""One MD run driver: a frozen :class:`RunPlan` and :func:`run`, which every MD job calls
(``md run``, ``md patterns``, the sweeps' per-point runs, the report's MD stage).

A plan says what to run (scene, seed, sheared steps, how the particles start), where its files
go (``out``, :class:`RunFiles`) and at which intervals the driver samples the thermo series,
writes trajectory frames, ends a *segment* (a frame handed to ``on_segment``, whose record goes
to the segment log; ``stop`` may end the run early) and writes a checkpoint.

Resume rules (``resume=True`` and a checkpoint in ``out``):

* a checkpoint of the same scene (all fields but ``steps``), seed and start is continued bit for
  bit; the thermo series, the segment log and the trajectory are cut back to the checkpoint's
  step first (records written after it, by a run killed between its records and its checkpoint,
  are dropped and written again);
* a checkpoint of another scene, seed or start, an unreadable one, or one whose records up to
  its step are missing, cut or of another run (every thermo row, trajectory frame and segment
  record is checked, md/engine/records.py) is refused with a one-line
  :class:`~powdershear.ParameterError` (``mismatch="restart"``: ignored, and the run starts
  afresh); a thermo.csv missing or longer than thermo.npz is written again from it (exact);
* a checkpoint already past the plan's ``steps`` is always refused (:class:`PastPlanError`);
* a plan longer than the checkpoint extends the run.

Write order: at every checkpoint step the records come first (thermo.csv / thermo.npz, the
trajectory frames, which are flushed and fsynced as they are written, the segment log), then the
checkpoint; each file is replaced atomically (a temporary file, fsync, rename), the trajectory
is appended frame by frame and a torn last frame is cut on resume. At the end: the final
checkpoint, then final.npz / final.xyz, then summary.json. So a kill -9 at any moment followed
by the same command with ``resume=True`` ends in the state, bit for bit, and with the records of
an uninterrupted run (tests/test_md_driver.py). Checkpoints rebuild the neighbour list (so a
restarted run sums forces in the original order): runs compare bit for bit when their
checkpoint steps are the same, which the plan fixes.
"""

from __future__ import annotations

import hashlib
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from md.engine.checkpoint import load_checkpoint
from md.engine.initial import SHAPES
from md.engine.observers import BlowUpGuard, Thermo
from md.engine.records import RecordMismatch, resume_records
from md.engine.simulation import Simulation
from md.engine.summary import summarize
from md.formats.writer import TrajectoryWriter, write_xyz
from md.scene import MDScene
from powdershear import (
    ParameterError,
    atomic_savez,
    atomic_write_json,
    check_choice,
    check_int,
    check_real,
    check_seed,
    to_jsonable,
)
from powdershear import progress as progress_bar
from powdershear.lock import FolderLock

__all__ = ["Start", "RunFiles", "RunPlan", "RunResult", "PastPlanError", "run", "simulate",
           "PLACEMENTS"]

#: how the particles are placed: the paper's random placement, a pre-formed plate or cylinder
#: plus gas (md/engine/initial.py), or a given configuration (:attr:`Start.positions`)
PLACEMENTS = ("random", "plate", "cylinder", "given")


class PastPlanError(ParameterError):
    """The checkpoint in the folder is already past the plan's steps."""

    def __init__(self, steps: int, step: int, path: str):
        self.steps, self.step, self.path = steps, step, path
        super().__init__("steps", steps, f">= {step}, where the checkpoint {path} already is (or "
                         "start over without resuming)")


@dataclass(frozen=True)
class Start:
    """How the particles start before the WCA stage (the onset of shear, boundary-driven or
    imposed profile, is the scene's ``impose_profile``).

    ``kind``: ``random`` (the paper's placement, Sec. II B), ``plate`` / ``cylinder`` (a
    pre-formed one at density ``liquid_density`` plus gas, md/engine/initial.py, seeded with the run's
    seed), or ``given`` (``positions``, optionally ``velocities``, named ``name``).
    """

    kind: str = "random"
    liquid_density: float = 0.8
    positions: Any = field(default=None, compare=False, repr=False)
    velocities: Any = field(default=None, compare=False, repr=False)
    name: str = ""

    def __post_init__(self):
        check_choice("start", self.kind, PLACEMENTS)
        check_real("liquid_density", self.liquid_density, 0.0, 1.5, lo_open=True)
        if self.kind == "given" and self.positions is None:
            raise ParameterError("positions", None, "an (N, 3) array for start kind 'given'")

    @property
    def label(self) -> str:
        """The name recorded in checkpoints (``initial``): a resume needs the same label."""
        if self.kind == "random":
            return "random"
        if self.kind in ("plate", "cylinder"):
            nl = "" if self.liquid_density == 0.8 else f"(n_l={self.liquid_density:g})"
            return self.kind + nl
        digest = hashlib.sha256(np.ascontiguousarray(self.positions, dtype=np.float64).tobytes())
        return self.name or f"given:{digest.hexdigest()[:12]}"

    def apply(self, sim) -> None:
        """Set the configuration of a freshly placed :class:`md.engine.simulation.Simulation`."""
        if self.kind == "random":
            return
        if self.kind == "given":
            sim.set_configuration(self.positions, self.velocities, name=self.label)
            return
        pos = SHAPES[self.kind](sim.N, sim.L, self.liquid_density, sim.seed)
        sim.set_configuration(pos, name=self.label)


@dataclass(frozen=True)
class RunFiles:
    """File names inside the plan's folder (None: not written). ``thermo`` writes thermo.csv
    and thermo.npz; ``final`` writes ``<final>.npz`` and ``<final>.xyz``; ``trajectory``
    None means ``trajectory.<format>``."""

    checkpoint: str | None = "checkpoint.npz"
    thermo: bool = True
    trajectory: str | None = None
    log: str | None = "segments.json"
    final: str | None = "final"
    summary: str | None = "summary.json"

    @classmethod
    def named(cls, stem: str) -> RunFiles:
        """The files of a ``md patterns`` run: ``<stem>.ckpt.npz``, ``<stem>.partial.json``
        (the segment log) and ``<stem>.xyz`` (a frame per segment); no thermo, no final files."""
        return cls(checkpoint=f"{stem}.ckpt.npz", thermo=False, trajectory=f"{stem}.xyz",
                   log=f"{stem}.partial.json", final=None, summary=None)


@dataclass(frozen=True)
class RunPlan:
    """One MD run: what, where, and at which intervals (module docstring).

    ``steps`` (default ``scene.steps``) sheared steps after the WCA stage; intervals are in
    sheared steps, 0 meaning never: ``thermo_every`` (a sample at step 0 and every k steps),
    ``trajectory_every`` (a frame at step 0 and every k steps; or ``trajectory_segments``: a
    frame at the end of each segment), ``segment_every`` (segments end at its multiples and at
    ``steps``), ``checkpoint_every`` (checkpoints at its multiples, at every segment end with
    ``checkpoint_segments``, when ``stop`` ends the run, and at the end). ``on_segment(frame)``
    returns the JSON-able record of a segment (the driver adds ``step`` and ``time``);
    ``stop(records)`` is asked after every segment (and on resume) whether to end the run.
    ``log_header`` goes into the segment log beside ``seed``, ``target_steps``, ``log`` and
    ``wall_seconds``.
    """

    scene: MDScene
    seed: int = 0
    steps: int | None = None
    start: Start | str = "random"
    out: Path | str | None = None
    resume: bool = False
    mismatch: str = "refuse"
    segment_every: int = 0
    checkpoint_every: int = 0
    checkpoint_segments: bool = False
    trajectory_every: int = 0
    trajectory_segments: bool = False
    trajectory_format: str = "xyz"
    thermo_every: int = 100
    files: RunFiles = RunFiles()
    on_segment: Callable | None = field(default=None, compare=False)
    stop: Callable | None = field(default=None, compare=False)
    log_header: Mapping = field(default_factory=dict, compare=False, hash=False)
    threads: int | None = None

    def __post_init__(self):
        if not isinstance(self.scene, MDScene):
            raise ParameterError("scene", type(self.scene).__name__, "an md.scene.MDScene")
        s = object.__setattr__
        s(self, "seed", check_seed("seed", self.seed))
        s(self, "steps", self.scene.steps if self.steps is None else check_int("steps", self.steps, 0))
        if isinstance(self.start, str):
            s(self, "start", Start(self.start))
        elif not isinstance(self.start, Start):
            raise ParameterError("start", type(self.start).__name__, "a Start or one of "
                                 + ", ".join(PLACEMENTS))
        if self.out is not None:
            s(self, "out", Path(self.out))
        check_choice("mismatch", self.mismatch, ("refuse", "restart"))
        check_choice("trajectory_format", self.trajectory_format, ("xyz", "dump"))
        for name in ("segment_every", "checkpoint_every", "trajectory_every", "thermo_every"):
            s(self, name, check_int(name, getattr(self, name), 0))
        if self.trajectory_segments and not self.segment_every:
            raise ParameterError("trajectory_segments", True, "a plan with segment_every > 0")

    # ---- derived ---------------------------------------------------------------------------
    def path(self, name: str | None) -> Path | None:
        return None if (self.out is None or name is None) else self.out / name

    @property
    def trajectory_path(self) -> Path | None:
        if not (self.trajectory_every or self.trajectory_segments):
            return None
        return self.path(self.files.trajectory or f"trajectory.{self.trajectory_format}")

    @property
    def checkpoint_path(self) -> Path | None:
        return self.path(self.files.checkpoint)

    @property
    def log_path(self) -> Path | None:
        return self.path(self.files.log) if self.segment_every else None

    @property
    def thermo_path(self) -> Path | None:
        return self.out if (self.thermo_every and self.files.thermo) else None


@dataclass
class RunResult:
    """What :func:`run` returns: the simulation at its last step, the engine summary (what
    ``md run --json`` prints), the segment records, the last frame and the run's bookkeeping."""

    sim: Any
    summary: dict
    records: list
    frame: Any
    resumed_from_step: int | None
    stopped_early: bool
    wall_seconds: float
    files: dict


class _Every:
    """An engine observer that calls ``fn(sim)`` every ``every`` steps (no start / finish)."""

    def __init__(self, every: int, fn: Callable):
        self.every, self.fn = every, fn

    def __call__(self, sim):
        self.fn(sim)


def _columns(records: list[dict]) -> dict[str, list]:
    keys: list[str] = []
    for r in records:
        keys += [k for k in r if k not in keys]
    return {k: [r.get(k) for r in records] for k in keys}


def _refuse(plan: RunPlan, path: Path, why: str, notes: list):
    if plan.mismatch == "restart":  # start afresh, but say so (summary "warnings", a RuntimeWarning)
        note = f"checkpoint {path} not used ({why}); the run started afresh"
        notes.append(note)
        warnings.warn(note, RuntimeWarning, stacklevel=3)
        return None
    raise ParameterError("checkpoint", str(path), "a checkpoint of this run's scene, seed and start "
                         "with all its records (or start over without resuming)", why)


def _resume(plan: RunPlan, notes: list):
    """(sim, records, thermo rows, wall seconds before) from the folder's checkpoint, its
    records cut back to the checkpoint's step; None for a fresh start."""
    ck = plan.checkpoint_path
    if ck is None or not ck.exists():
        return None
    try:
        saved = load_checkpoint(ck)
    except ParameterError as e:
        return _refuse(plan, ck, f"unreadable: {e}", notes)
    initial = saved["header"].get("initial", "random")
    if saved["seed"] != plan.seed:
        return _refuse(plan, ck, f"it holds seed {saved['seed']}, the plan {plan.seed}", notes)
    if saved["scene"].replace(steps=0) != plan.scene.replace(steps=0):
        diff = [k for k, v in saved["scene"].to_dict().items()
                if k != "steps" and plan.scene.to_dict().get(k) != v]
        return _refuse(plan, ck, "it holds another scene (" + ", ".join(
            f"{k} {saved['scene'].to_dict()[k]!r} != {plan.scene.to_dict()[k]!r}" for k in diff) + ")",
            notes)
    if initial != plan.start.label:
        return _refuse(plan, ck, f"it started from {initial!r}, the plan from {plan.start.label!r}",
                       notes)
    step = saved["step"]
    if step > plan.steps:
        raise PastPlanError(plan.steps, step, str(ck))
    try:
        records, rows, wall, repaired = resume_records(plan, step)
    except RecordMismatch as e:
        return _refuse(plan, ck, str(e), notes)
    notes.extend(repaired)
    sim = Simulation.from_checkpoint(saved, threads=plan.threads)
    sim.scene = plan.scene
    return sim, records, rows, wall


def _own_files(plan: RunPlan) -> list[Path]:
    """The files the plan's run writes besides the trajectory (which a fresh run truncates)."""
    names = [plan.files.checkpoint, plan.files.log if plan.segment_every else None,
             plan.files.summary]
    if plan.files.final is not None:
        names += [plan.files.final + ".npz", plan.files.final + ".xyz"]
    if plan.thermo_path is not None:
        names += ["thermo.csv", "thermo.npz"]
    return [plan.path(n) for n in names if n is not None]


def _save_checkpoint(sim, path: Path) -> None:
    sim.save_checkpoint(path)


def _write_log(plan: RunPlan, records: list, wall: float) -> None:
    atomic_write_json(plan.log_path, to_jsonable(
        {**dict(plan.log_header), "seed": plan.seed, "target_steps": plan.steps,
         "log": _columns(records), "wall_seconds": wall}))


def lock_name(plan: RunPlan) -> str:
    """The lock file of the plan's run in its folder: ``.run.lock`` for the default files, else
    one per checkpoint name (several named runs may share a folder)."""
    ck = plan.files.checkpoint
    return ".run.lock" if ck in (None, RunFiles.checkpoint) else f".{ck}.lock"


def run(plan: RunPlan, progress=None) -> RunResult:
    """Run ``plan`` (module docstring): set up or resume, advance in chunks between segment and
    checkpoint steps, write records then checkpoints, and the final files.

    The run owns its folder while it runs (:class:`powdershear.lock.FolderLock` on
    :func:`lock_name`): a second run into it is refused with a ParameterError naming ``out`` and
    the holder's pid; a lock left by a dead process is taken over and said so on stderr."""
    if not isinstance(plan, RunPlan):
        raise ParameterError("plan", type(plan).__name__, "an md.engine.driver.RunPlan")
    if plan.out is None:
        return _run(plan, progress, [])
    plan.out.mkdir(parents=True, exist_ok=True)
    with FolderLock(plan.out, lock_name(plan), what="md run") as lock:
        return _run(plan, progress, lock.notes)


def _run(plan: RunPlan, progress, notes: list) -> RunResult:
    t0 = time.perf_counter()
    out = plan.out
    # notes: checkpoints not used (mismatch="restart") and locks taken over, in the summary
    state = _resume(plan, notes) if (plan.resume and out is not None) else None
    resumed_from = None
    if state is None:
        if out is not None:  # a fresh run: no stale file can be mistaken for one of ours
            for p in _own_files(plan):
                if p.exists():
                    p.unlink()
        sim = Simulation(plan.scene, plan.seed, threads=plan.threads)
        plan.start.apply(sim)
        sim.equilibrate(progress=progress)
        records, rows, wall_before = [], [], 0.0
    else:
        sim, records, rows, wall_before = state
        resumed_from = sim.step
    fresh = state is None

    def wall() -> float:
        return wall_before + time.perf_counter() - t0

    observers = []
    thermo = Thermo(plan.thermo_every or 1, path=plan.thermo_path)
    thermo.rows = rows
    thermo.restart_clock()
    if plan.thermo_every:
        if fresh:
            thermo(sim)
        observers.append(_Every(plan.thermo_every, thermo))
    guard_every = plan.thermo_every or plan.segment_every or 100
    observers.append(BlowUpGuard(guard_every))
    writer = None
    traj = plan.trajectory_path
    if traj is not None:
        # the engine's dumps carry time and shear rate (md analyze reads them back)
        writer = TrajectoryWriter(traj, fmt="lammps-dump" if plan.trajectory_format == "dump" else "xyz",
                                  append=not fresh, meta=True)
        if plan.trajectory_every:
            if fresh:
                writer.write(sim.frame())
            observers.append(_Every(plan.trajectory_every, lambda s: writer.write(s.frame())))
    seg, cke, steps = plan.segment_every, plan.checkpoint_every, plan.steps
    committed = sim.step if not fresh else None

    def commit():
        nonlocal committed
        if out is None:
            return
        if plan.thermo_path is not None:
            thermo.write()
        if writer is not None:
            writer.flush()
        if plan.log_path is not None:
            _write_log(plan, records, wall())
        if plan.checkpoint_path is not None:
            _save_checkpoint(sim, plan.checkpoint_path)
        committed = sim.step

    stopped = bool(plan.stop and records and plan.stop(records))
    bar = progress_bar(total=steps, desc="shear", enabled=progress)
    bar.update(sim.step)
    try:
        while sim.step < steps and not stopped:
            nxt = steps
            for k in (seg, cke):
                if k:
                    nxt = min(nxt, (sim.step // k + 1) * k)
            n = nxt - sim.step
            sim.run(n, observers=observers, progress=False)
            bar.update(n)
            at_segment = bool(seg) and (sim.step % seg == 0 or sim.step == steps)
            if at_segment:
                frame = sim.frame()
                rec = {"step": sim.step, "time": frame.time}
                if thermo.rows and thermo.rows[-1]["step"] == sim.step:
                    # the steady-window rule watches U/N beside the frame's own series
                    rec["potential_energy_per_particle"] = thermo.rows[-1]["potential_energy_per_particle"]
                if plan.on_segment is not None:
                    rec.update(plan.on_segment(frame) or {})
                records.append(rec)
                if plan.trajectory_segments and writer is not None:
                    writer.write(frame)
                stopped = bool(plan.stop and plan.stop(records))
            if ((cke and sim.step % cke == 0) or (at_segment and plan.checkpoint_segments)
                    or stopped or sim.step == steps):
                commit()
        if committed != sim.step:
            commit()
    finally:
        if writer is not None:
            writer.close()
        if hasattr(bar, "close"):
            bar.close()
    frame = sim.frame()
    files: dict[str, str] = {}
    summary = summarize(sim, thermo)
    if out is not None:
        if plan.files.final is not None:
            fin = plan.path(plan.files.final + ".npz")
            files["final_frame"] = str(atomic_savez(
                fin, positions=frame.positions, velocities=frame.velocities,
                box_length=np.float64(frame.box_length), shear_offset=np.float64(frame.shear_offset),
                shear_rate=np.float64(frame.shear_rate), time=np.float64(frame.time),
                step=np.int64(frame.step), ids=frame.ids))
            files["final_xyz"] = str(write_xyz(plan.path(plan.files.final + ".xyz"), frame))
        if plan.checkpoint_path is not None:
            files["checkpoint"] = str(plan.checkpoint_path)
        if plan.thermo_path is not None:
            files["thermo_csv"] = str(out / "thermo.csv")
        if traj is not None:
            files["trajectory"] = str(traj)
        if plan.log_path is not None:
            files["segment_log"] = str(plan.log_path)
    summary["files"] = files
    summary["warnings"] = notes + list(summary.get("warnings", []))
    summary["resumed_from_step"] = resumed_from
    summary["stopped_early"] = sim.step < steps
    summary["target_steps"] = steps
    if "final_frame" in files:
        summary["final_frame_path"] = files["final_frame"]
    if "checkpoint" in files:
        summary["checkpoint_path"] = files["checkpoint"]
    if plan.path(plan.files.summary) is not None:
        atomic_write_json(plan.path(plan.files.summary), summary)
    return RunResult(sim=sim, summary=summary, records=records, frame=frame,
                     resumed_from_step=resumed_from, stopped_early=sim.step < steps,
                     wall_seconds=wall(), files=files)


def simulate(scene: MDScene, seed: int = 0, steps: int | None = None, out=None,
             trajectory_every: int = 0, thermo_every: int = 100, checkpoint_every: int = 0,
             progress=False, trajectory_format: str = "xyz", threads: int | None = None,
             resume: bool = False) -> dict:
    """Set up, equilibrate and run ``steps`` sheared steps (default ``scene.steps``) through
    the run driver (:func:`md.engine.driver.run`).

    With ``out`` (a folder): thermo.csv / thermo.npz (time series), trajectory.<fmt> every
    ``trajectory_every`` steps (0: none), checkpoint.npz every ``checkpoint_every`` steps and at
    the end, final.npz and final.xyz (the last frame), summary.json; result.json is left to the
    caller (the CLI). With ``resume`` a checkpoint of the same scene and seed in ``out`` is
    continued (module docstring). Returns the summary dict that ``python -m md run --json`` prints.
    """
    plan = RunPlan(scene, seed, steps=steps, out=out, resume=resume,
                   checkpoint_every=checkpoint_every, trajectory_every=trajectory_every,
                   trajectory_format=trajectory_format, thermo_every=check_int("thermo_every",
                                                                               thermo_every, 1),
                   files=RunFiles(log=None), threads=threads)
    return run(plan, progress=progress).summary
