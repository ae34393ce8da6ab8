"""The records of a run checked against its checkpoint before a resume (md/engine/driver.py).

A checkpoint at sheared step S continues a run only if every record the run wrote up to S is
there, in order and of this run:

* thermo.npz: a row at every multiple of the plan's ``thermo_every`` in [0, S], nothing else;
* thermo.csv: the same rows, as thermo.npz would write them;
* the trajectory: its leading run of frames with increasing steps up to S holds a frame at
  every multiple of ``trajectory_every`` in [0, S] (or at every segment end up to S with
  ``trajectory_segments``) and nothing else;
* the segment log: the plan's seed, and a record at every multiple of ``segment_every`` in
  (0, S], steps strictly increasing.

Records *beyond* S (a run killed between its records and its checkpoint, or a disk that filled
up before the checkpoint was written) are cut: the resumed run writes them again, bit for bit,
so the cut is exact. So is rewriting a missing or longer thermo.csv from thermo.npz (the same
rows). Anything missing or different up to S cannot be repaired exactly: :func:`resume_records`
raises :class:`RecordMismatch` with one line saying which record, and the driver refuses the
checkpoint (or, with ``mismatch="restart"``, starts afresh and says so).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from md.engine.observers import Thermo, thermo_csv_text
from md.formats.trajectory import rewind_trajectory, trajectory_index

__all__ = ["RecordMismatch", "resume_records", "expected_steps"]


class RecordMismatch(Exception):
    """A record of the run does not match its checkpoint (``str``: one line)."""


def expected_steps(every: int, step: int, start: int = 0) -> list[int]:
    """Multiples of ``every`` in [start, step]."""
    if every <= 0:
        return []
    first = -(-start // every) * every
    return list(range(first, step + 1, every))


def _steps_text(steps) -> str:
    steps = [int(s) for s in steps]
    if not steps:
        return "none"
    if len(steps) <= 4:
        return ", ".join(map(str, steps))
    return f"{steps[0]}, {steps[1]}, ..., {steps[-1]} ({len(steps)})"


def _first_difference(have: list[int], want: list[int]) -> str:
    for i, (h, w) in enumerate(zip(have, want, strict=False)):
        if h != w:
            return f"record {i + 1} is at step {h}, expected {w}"
    if len(have) < len(want):
        return f"{len(want) - len(have)} missing from step {want[len(have)]}"
    return f"an extra one at step {have[len(want)]}"


def resume_records(plan, step: int):
    """(segment records, thermo rows, wall seconds before, notes) of ``plan``'s folder, checked
    against a checkpoint at ``step`` and cut back to it (module docstring); the thermo files
    are rewritten at once when they held more than the checkpoint's rows. Raises
    :class:`RecordMismatch`."""
    notes: list[str] = []
    records, wall = _segment_log(plan, step)
    rows = []
    if plan.thermo_path is not None:
        rows, rewrite = _thermo(plan, step, notes)
        if rewrite:
            th = Thermo(plan.thermo_every or 1, path=plan.thermo_path)
            th.rows = rows
            th.write()
        if plan.log_path is None and rows:
            wall = float(rows[-1].get("wall_seconds", 0.0))
    if plan.trajectory_path is not None:
        _trajectory(plan, step, records)
    return records, rows, wall, notes


def _segment_log(plan, step: int):
    lp = plan.log_path
    if lp is None:
        return [], 0.0
    try:
        log = json.loads(Path(lp).read_text())
        cols = log["log"]
        have = [int(s) for s in cols.get("step", [])]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        raise RecordMismatch(f"its segment log {lp} is missing or unreadable") from None
    if log.get("seed", plan.seed) != plan.seed:
        raise RecordMismatch(f"its segment log {lp} is of seed {log.get('seed')!r}, the plan's "
                             f"{plan.seed}: records of another run")
    n = sum(1 for s in have if s <= step)
    kept = have[:n]
    if any(b <= a for a, b in zip(kept, kept[1:], strict=False)) or any(s > step for s in kept):
        raise RecordMismatch(f"its segment log {lp} has steps out of order up to step {step}: "
                             "records of two runs")
    missing = sorted(set(expected_steps(plan.segment_every, step, 1)) - set(kept))
    if missing:
        raise RecordMismatch(f"its segment log {lp} lacks the segments at steps "
                             f"{_steps_text(missing)}, before the checkpoint's step {step}")
    records = [{k: v[i] for k, v in cols.items()} for i in range(n)]
    return records, float(log.get("wall_seconds", 0.0))


def _thermo(plan, step: int, notes: list):
    tp = Path(plan.thermo_path)
    npz = tp / "thermo.npz"
    try:
        with np.load(npz, allow_pickle=False) as d:
            cols = {k: d[k] for k in d.files}
        steps = [int(s) for s in cols["step"]]
    except (OSError, KeyError, ValueError, EOFError):
        raise RecordMismatch(f"its thermo series {npz} is missing or unreadable") from None
    n = sum(1 for s in steps if s <= step)
    want = expected_steps(plan.thermo_every, step)
    if steps[:n] != want:
        raise RecordMismatch(f"its thermo series {npz} holds rows at steps {_steps_text(steps[:n])} "
                             f"up to the checkpoint's step {step}, where a run with thermo every "
                             f"{plan.thermo_every} has {_steps_text(want)} "
                             f"({_first_difference(steps[:n], want)})")
    rows = [{k: v[i].item() for k, v in cols.items()} for i in range(n)]
    rewrite = n < len(steps)
    csv = tp / "thermo.csv"
    text = thermo_csv_text(rows)
    try:
        have = csv.read_text()
    except FileNotFoundError:
        have = None
    except (OSError, UnicodeDecodeError):
        raise RecordMismatch(f"its thermo table {csv} is unreadable") from None
    if have is None:
        notes.append(f"{csv} was missing: written again from {npz.name}")
        rewrite = True
    elif have != text:
        if not have.startswith(text):
            raise RecordMismatch(f"its thermo table {csv} does not hold the rows of {npz.name} up "
                                 f"to the checkpoint's step {step}: records of another run, or cut")
        rewrite = True
    return rows, rewrite


def _trajectory(plan, step: int, records: list) -> None:
    traj = Path(plan.trajectory_path)
    fmt = "lammps-dump" if plan.trajectory_format == "dump" else "xyz"
    if plan.trajectory_every and plan.trajectory_segments:
        want = None  # two interleaved schedules: only the cut below
    elif plan.trajectory_every:
        want = expected_steps(plan.trajectory_every, step)
    elif plan.log_path is not None:
        want = [int(r["step"]) for r in records]
    else:
        want = expected_steps(plan.segment_every, step, 1)
    if not traj.exists():
        if want:
            raise RecordMismatch(f"its trajectory {traj} is missing; the checkpoint's step {step} "
                                 f"comes after {len(want)} frames (steps {_steps_text(want)})")
        return
    if want is not None:
        have = [s for s, _ in trajectory_index(traj, fmt)]
        n = 0  # the leading run of increasing steps up to the checkpoint's (what rewind keeps)
        while n < len(have) and have[n] <= step and (n == 0 or have[n] > have[n - 1]):
            n += 1
        if have[:n] != want:
            raise RecordMismatch(f"its trajectory {traj} holds frames at steps "
                                 f"{_steps_text(have[:n])} up to the checkpoint's step {step}, "
                                 f"expected {_steps_text(want)} "
                                 f"({_first_difference(have[:n], want)})")
    rewind_trajectory(traj, step, fmt)
