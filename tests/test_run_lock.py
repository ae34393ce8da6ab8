"""One writer per run folder (powdershear/lock.py): a live holder refuses a second ``md run`` or
sweep with one line and exit 2; a lock left by a dead process is taken over and said so."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from md.engine.driver import RunPlan, lock_name, run
from md.scene import MDScene
from powdershear import ParameterError
from powdershear.lock import FolderLock

SCENE = MDScene(N=200, density=0.305, equilibration_time=0.2, steps=20)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def holder():
    """Start a process that holds a FolderLock until its stdin closes; yield (start, procs)."""
    procs = []

    def start(folder, filename):
        code = textwrap.dedent(f"""
            import sys
            from powdershear.lock import FolderLock
            with FolderLock({str(folder)!r}, {filename!r}, what="test holder"):
                print("held", flush=True)
                sys.stdin.read()
        """)
        p = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, cwd=ROOT,
                             env={**os.environ, "PYTHONPATH": ROOT})
        assert p.stdout.readline().strip() == "held"
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.stdin.close()
        p.wait(timeout=30)


def test_a_live_holder_refuses_a_second_writer(tmp_path, holder):
    p = holder(tmp_path, ".run.lock")
    with pytest.raises(ParameterError) as e:
        FolderLock(tmp_path, ".run.lock").acquire()
    msg = str(e.value)
    assert f"pid {p.pid}" in msg and "'out'" in msg and "\n" not in msg
    p.stdin.close()
    p.wait(timeout=30)
    said = []
    with FolderLock(tmp_path, ".run.lock", report=said.append):
        pass
    assert said == []  # released cleanly: nothing stale to report


def test_a_stale_lock_of_a_dead_process_is_taken_over_and_said(tmp_path):
    (tmp_path / ".run.lock").write_text("pid 4194999\nhost elsewhere\nsince 2026-01-01\n")
    said = []
    lock = FolderLock(tmp_path, ".run.lock", what="md run", report=said.append).acquire()
    try:
        assert len(said) == 1 and "stale lock" in said[0] and "pid 4194999 on elsewhere" in said[0]
        assert f"pid {os.getpid()}" in (tmp_path / ".run.lock").read_text()
    finally:
        lock.release()
    assert (tmp_path / ".run.lock").read_text() == ""


def test_a_killed_holder_leaves_a_lock_that_is_taken_over(tmp_path, holder):
    p = holder(tmp_path, ".run.lock")
    p.kill()
    p.wait(timeout=30)
    said = []
    with FolderLock(tmp_path, ".run.lock", report=said.append):
        assert said and f"pid {p.pid}" in said[0]


def test_md_run_into_a_busy_folder_is_refused(tmp_path, holder, cli):
    plan = RunPlan(SCENE, 0, out=tmp_path, thermo_every=10)
    p = holder(tmp_path, lock_name(plan))
    with pytest.raises(ParameterError, match=f"in use by another md run, pid {p.pid}"):
        run(plan)
    assert not (tmp_path / "checkpoint.npz").exists()
    r = cli("md", "run", "--N", "200", "--steps", "20", "--set", "equilibration_time=0.2",
            "--out", str(tmp_path), "--json", timeout=300)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"pid {p.pid}" in lines[0] and str(tmp_path) in lines[0]


def test_named_runs_in_one_folder_lock_separately(tmp_path, holder):
    from md.engine.driver import RunFiles

    a = RunPlan(SCENE, 0, out=tmp_path, thermo_every=0, files=RunFiles.named("a"))
    b = RunPlan(SCENE, 0, out=tmp_path, thermo_every=0, files=RunFiles.named("b"))
    assert lock_name(a) != lock_name(b)
    holder(tmp_path, lock_name(a))
    assert run(b).sim.step == 20


def test_a_live_sweep_blocks_another(tmp_path, holder):
    from _sweep_doubles import FAKE

    from md.jobs.sweep import run_sweep
    from md.jobs.sweep_grid import SweepGrid

    p = holder(tmp_path, ".sweep.lock")
    grid = SweepGrid(densities=(0.305,), shear_rates=(0.1,), dissipations=(1.0,), seeds=(0,),
                     base=SCENE)
    with pytest.raises(ParameterError, match=f"another sweep, pid {p.pid}"):
        run_sweep(grid, tmp_path, scheduler="synchronous", task=FAKE)
