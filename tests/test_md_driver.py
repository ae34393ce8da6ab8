"""The run driver (md/engine/driver.py): a kill at any write and a resumed rerun end bit for bit where an
uninterrupted run ends, with the same records; foreign or overtaken checkpoints are refused."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _driver_plan import SCENE, plan  # the run plan the driver tests share

import md.engine.driver as D
import md.engine.observers as mobs
from md.engine import Simulation
from md.engine.driver import PastPlanError, RunPlan, Start, run
from md.formats.writer import TrajectoryWriter
from md.formats.xyz import read_xyz
from md.scene import MDScene
from powdershear import ParameterError


def _state(out):
    with np.load(out / "final.npz") as f:
        fin = {k: f[k] for k in ("positions", "velocities", "ids", "shear_offset", "step")}
    with np.load(out / "thermo.npz") as t:
        thermo = {k: t[k] for k in t.files if k != "wall_seconds"}
    log = json.loads((out / "segments.json").read_text())
    log.pop("wall_seconds")
    traj = read_xyz(out / "trajectory.xyz")
    summ = json.loads((out / "summary.json").read_text())
    return fin, thermo, log, traj, summ


def _same(a, b):
    fa, ta, la, xa, sa = a
    fb, tb, lb, xb, sb = b
    for k in fa:
        assert np.array_equal(fa[k], fb[k]), k
    assert ta.keys() == tb.keys()
    for k in ta:
        assert np.array_equal(ta[k], tb[k]), k
    assert la == lb
    assert [f.step for f in xa] == [f.step for f in xb]
    for f, g in zip(xa, xb, strict=True):
        assert np.array_equal(f.positions, g.positions) and np.array_equal(f.velocities, g.velocities)
    for k in ("steps", "energy_budget", "temperature", "shear_stress", "neighbor_rebuilds"):
        assert sa[k] == sb[k], k


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole")
    r = run(plan(out))
    assert r.resumed_from_step is None and r.sim.step == 300
    return _state(out)


class _Kill(Exception):
    pass


def _killer(target, n):
    """Wrap ``target`` so that its n-th call dies before doing anything."""
    calls = {"k": 0}

    def wrap(*a, **kw):
        calls["k"] += 1
        if calls["k"] == n:
            raise _Kill
        return target(*a, **kw)
    return wrap


def _torn_write(n):
    """TrajectoryWriter.write whose n-th call writes half a frame to the disk and dies."""
    real = TrajectoryWriter.write
    calls = {"k": 0}

    def write(self, frame):
        calls["k"] += 1
        if calls["k"] == n:
            text = self._text(frame).encode()
            self._fh.write(text[: len(text) // 2])
            self._fh.flush()
            raise _Kill
        return real(self, frame)
    return write


@pytest.mark.parametrize("where,n,back_to", [
    ("checkpoint", 2, 100),   # records of step 200 written, its checkpoint not: records ahead
    ("checkpoint", 3, 200),   # the final checkpoint (step 300) never written
    ("log", 2, 100),          # thermo of step 200 written, its segment log and checkpoint not
    ("thermo", 2, 100),       # killed at the thermo write of step 200
    ("trajectory", 4, 100),   # half a frame (step 150) at the end of the trajectory
    ("final", 1, 300),        # killed after the final checkpoint, before final.npz
    ("summary", 1, 300),      # killed before summary.json
])
def test_kill_anywhere_then_resume_is_bit_identical(whole, tmp_path, monkeypatch, where, n, back_to):
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        if where == "checkpoint":
            m.setattr(D, "_save_checkpoint", _killer(D._save_checkpoint, n))
        elif where == "log":
            m.setattr(D, "_write_log", _killer(D._write_log, n))
        elif where == "thermo":
            m.setattr(mobs.Thermo, "write", _killer(mobs.Thermo.write, n))
        elif where == "trajectory":
            m.setattr(TrajectoryWriter, "write", _torn_write(n))
        elif where == "final":
            m.setattr(D, "atomic_savez", _killer(D.atomic_savez, n))
        else:
            m.setattr(D, "atomic_write_json", _kill_summary(D.atomic_write_json))
        with pytest.raises(_Kill):
            run(plan(out))
    r = run(plan(out))
    assert r.resumed_from_step == back_to
    _same(whole, _state(out))


def _kill_summary(real):
    def w(path, obj):
        if Path(path).name == "summary.json":
            raise _Kill
        return real(path, obj)
    return w


def test_records_ahead_of_the_checkpoint_are_dropped(whole, tmp_path, monkeypatch):
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        m.setattr(D, "_save_checkpoint", _killer(D._save_checkpoint, 2))
        with pytest.raises(_Kill):
            run(plan(out))
    # the kill left records of step 200 beside a checkpoint of step 100
    assert Simulation.from_checkpoint(out / "checkpoint.npz").step == 100
    assert json.loads((out / "segments.json").read_text())["log"]["step"][-1] == 200
    assert read_xyz(out / "trajectory.xyz")[-1].step == 200
    r = run(plan(out))
    assert r.resumed_from_step == 100 and [x["step"] for x in r.records] == [50, 100, 150, 200, 250, 300]
    _same(whole, _state(out))


def test_extending_a_finished_run_equals_the_longer_run(tmp_path):
    long = run(plan(tmp_path / "long", scene=SCENE.replace(steps=400)))
    run(plan(tmp_path / "ext"))
    ext = run(plan(tmp_path / "ext", scene=SCENE.replace(steps=400)))
    assert ext.resumed_from_step == 300
    assert np.array_equal(long.frame.positions, ext.frame.positions)
    assert np.array_equal(long.frame.velocities, ext.frame.velocities)
    assert [r["step"] for r in ext.records] == [r["step"] for r in long.records]


def test_foreign_or_overtaken_checkpoints_are_refused(whole, tmp_path):
    out = tmp_path / "run"
    run(plan(out))
    for kw, word in ((dict(seed=5), "seed 4"), (dict(scene=SCENE.replace(dt=0.004)), "dt"),
                     (dict(start=Start("plate")), "start")):
        with pytest.raises(ParameterError, match="checkpoint") as e:
            run(plan(out, **kw))
        assert word in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(PastPlanError, match="steps") as e:
        run(plan(out, steps=200))
    assert "300" in str(e.value) and "\n" not in str(e.value)
    # mismatch="restart" starts afresh; resume=False always does
    with pytest.warns(RuntimeWarning, match="holds seed 4, the plan 5"):
        r = run(plan(out, seed=5, mismatch="restart"))
    assert r.resumed_from_step is None and r.sim.seed == 5
    r = run(plan(out, seed=5, resume=False))
    assert r.resumed_from_step is None


def test_given_start_and_stop_rule(tmp_path):
    from md.engine.initial import plate_start

    L = SCENE.box_length
    pos = plate_start(SCENE.N, L, 0.8, seed=2)
    a = run(RunPlan(SCENE, 2, start="plate", thermo_every=0, steps=20))
    b = run(RunPlan(SCENE, 2, start=Start("given", positions=pos, name="plate"), thermo_every=0,
                    steps=20))
    assert np.array_equal(a.frame.positions, b.frame.positions)
    assert a.sim.model["initial"] == "plate"
    with pytest.raises(ParameterError, match="positions"):
        run(RunPlan(SCENE, 2, start=Start("given", positions=pos[:10]), steps=1))
    sim = Simulation(SCENE, 0).equilibrate()
    with pytest.raises(ParameterError, match="stage"):
        sim.set_configuration(pos)
    # stop after the second segment: a checkpoint at the stop step; resume does not go on
    stop = lambda recs: len(recs) >= 2  # noqa: E731
    r = run(plan(tmp_path / "s", stop=stop))
    assert r.stopped_early and r.sim.step == 100 and r.summary["stopped_early"]
    again = run(plan(tmp_path / "s", stop=stop))
    assert again.resumed_from_step == 100 and again.sim.step == 100


@pytest.mark.slow
def test_kill_9_of_md_run_then_resume(tmp_path):
    """A real SIGKILL of ``python -m md run`` mid-run; ``--resume`` ends bit for bit where the
    uninterrupted run (the same plan in this process) ends."""
    from md.engine import simulate

    sc = MDScene.preset("interface").replace(N=300, equilibration_time=0.2, steps=4000)
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "md", "run", "--scene", "interface", "--N", "300", "--steps",
            "4000", "--set", "equilibration_time=0.2", "--checkpoint-every", "200",
            "--thermo-every", "20", "--trajectory-every", "100", "--seed", "3", "--out", str(out),
            "--json"]
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.time() + 300
    while not (out / "checkpoint.npz").exists() and p.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    killed_mid_run = not (out / "summary.json").exists()
    r = subprocess.run(args + ["--resume"], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    if killed_mid_run:
        assert res["resumed_from_step"] is not None and res["resumed_from_step"] % 200 == 0
    print(f"killed mid-run: {killed_mid_run}, resumed from {res['resumed_from_step']}")
    ref = simulate(sc, 3, out=tmp_path / "ref", checkpoint_every=200, thermo_every=20,
                   trajectory_every=100)
    with np.load(out / "final.npz") as a, np.load(tmp_path / "ref" / "final.npz") as b:
        assert np.array_equal(a["positions"], b["positions"])
        assert np.array_equal(a["velocities"], b["velocities"])
    with np.load(out / "thermo.npz") as a, np.load(tmp_path / "ref" / "thermo.npz") as b:
        assert np.array_equal(a["step"], b["step"]) and np.array_equal(a["P_yz"], b["P_yz"])
    ta, tb = read_xyz(out / "trajectory.xyz"), read_xyz(tmp_path / "ref" / "trajectory.xyz")
    assert [f.step for f in ta] == [f.step for f in tb] == list(range(0, 4001, 100))
    assert res["steps"] == ref["steps"] == 4000


def test_every_entry_point_defaults_to_the_boundary_driven_start(capsys):
    from md.__main__ import main
    from md.jobs.sweep_grid import SweepGrid

    assert RunPlan(MDScene()).scene.start == "boundary-driven" and RunPlan(MDScene()).start.kind == "random"
    grid = SweepGrid(densities=(0.305,), shear_rates=(0.3,), dissipations=(1.0,), seeds=(0,))
    assert all(s.start == "boundary-driven" for s in grid.scenes())
    for cmd, default in (("run", "boundary-driven (the paper's, default"),
                         ("patterns", "default: the paper's boundary-driven start"),
                         ("report", "random: the paper's protocol")):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        assert default in " ".join(capsys.readouterr().out.split()), cmd
