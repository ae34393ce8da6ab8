"""Tests of md.jobs.sweep (issue 9): grid parsing, deterministic result files, resumption, failures,
SIGKILL of a running sweep, the sweep command and the phase-diagram figure.

The resume and fault logic runs with the cheap fake task of tests/_sweep_doubles.py (``--task
_sweep_doubles:fake_task``, imported by the workers: this folder is on their PYTHONPATH); the
real engine is exercised at a tiny size in a slow test.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import _sweep_doubles
import numpy as np
import pytest
from _sweep_doubles import FAKE, fake_phase, worker_env

from md.jobs.phase_diagram import MARKERS, plot_phase_diagram, points_from_dir
from md.jobs.sweep import TASKS, _lock, point_phases, resolve_task, run_sweep
from md.jobs.sweep_grid import PHASES, VERDICTS, SweepGrid, load_result, parse_axis, result_path
from md.scene import MDScene
from powdershear import ParameterError

ROOT = Path(__file__).resolve().parents[1]
BASE = MDScene(N=500, steps=10)


@pytest.fixture(autouse=True)
def _doubles_on_the_workers_path(monkeypatch):
    # the processes a test starts (the CLI, the LocalCluster's workers) import the doubles
    monkeypatch.setenv("PYTHONPATH", worker_env()["PYTHONPATH"])


@pytest.fixture
def fast_fake(monkeypatch):
    monkeypatch.setenv("POWDERSHEAR_FAKE_SECONDS", "0.01")
    monkeypatch.delenv("POWDERSHEAR_FAKE_FAIL", raising=False)


def small_grid(**kw):
    d = dict(densities=(0.305,), shear_rates=(0.01, 0.1), dissipations=(0.1, 10.0), seeds=(0, 1),
             base=BASE)
    d.update(kw)
    return SweepGrid(**d)


def all_files(out: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for p in sorted((out / "runs").glob("*/seed*.json"))}


# ---- grid -----------------------------------------------------------------------------------
def test_parse_axis_lists_and_log_ranges():
    assert parse_axis("shear-rate", "0.1,0.3") == (0.1, 0.3)
    assert parse_axis("shear-rate", 0.5) == (0.5,)
    vals = parse_axis("shear-rate", "-2:0:5")
    assert np.allclose(np.log10(vals), [-2, -1.5, -1, -0.5, 0], rtol=0, atol=1e-15)
    assert parse_axis("dissipation", "0.2:0.2:1") == (10**0.2,)
    # a density list is never read as a log range
    with pytest.raises(ParameterError, match="density"):
        parse_axis("density", "0.1:0.3:3", log_range=False, lo=0.0, hi=1.2, lo_open=True)


@pytest.mark.parametrize("text", ["", "a,b", "0.1,0.1", "-0.1", "1:2:x", "1:2:0", "100"])
def test_parse_axis_rejects_bad_text(text):
    with pytest.raises(ParameterError, match="shear-rate"):
        parse_axis("shear-rate", text, hi=10.0)


def test_grid_is_the_product_and_validates_every_point():
    g = small_grid(densities=(0.156, 0.305), seeds=(0, 1, 2))
    runs = g.runs()
    assert len(runs) == 2 * 2 * 2 * 3
    assert len({(s.density, s.shear_rate, s.dissipation, k) for s, k in runs}) == len(runs)
    assert all(s.N == 500 and s.steps == 10 for s, _ in runs)
    with pytest.raises(ParameterError, match="N"):  # box below the minimum-image limit at n*=1
        small_grid(densities=(0.305, 1.0), base=BASE.replace(N=100))
    with pytest.raises(ParameterError, match="seeds"):
        small_grid(seeds=(1, 1))


def test_result_paths_are_deterministic_and_separate_scenes():
    s = BASE.replace(density=0.305, shear_rate=0.1, dissipation=1.0)
    p = result_path("/x", s, 3)
    assert p == result_path("/x", MDScene.from_dict(s.to_dict()), 3)
    assert p.name == "seed3.json" and p.parent.parent == Path("/x/runs")
    others = {result_path("/x", s.replace(N=501), 3), result_path("/x", s.replace(steps=11), 3),
              result_path("/x", s.replace(shear_rate=0.1 + 1e-12), 3), result_path("/x", s, 4)}
    assert p not in others and len(others) == 4


def test_load_result_accepts_only_complete_records(tmp_path, fast_fake):
    grid = small_grid(shear_rates=(0.1,), dissipations=(1.0,), seeds=(0,))
    res = run_sweep(grid, tmp_path, scheduler="synchronous", task=FAKE)
    path = Path(res["runs"][0]["path"])
    scene = grid.scenes()[0]
    rec = load_result(path, scene, 0)
    assert rec["status"] == "done" and rec["phase"] == fake_phase(scene, 0)
    assert rec["scene"] == scene.to_dict() and rec["seed"] == 0
    assert rec["toolkit_version"] and rec["timings"]["run_seconds"] >= 0.01
    assert load_result(path, scene, 1) is None
    assert load_result(path, scene.replace(N=600), 0) is None
    text = path.read_text()
    for broken in (text[: len(text) // 2], "", json.dumps({k: v for k, v in rec.items() if k != "complete"}),
                   json.dumps(dict(rec, status="running"))):
        path.write_text(broken)
        assert load_result(path) is None


# ---- sweeps ---------------------------------------------------------------------------------
def test_sweep_then_resume_skips_every_done_run(tmp_path, fast_fake):
    grid = small_grid()
    first = run_sweep(grid, tmp_path, scheduler="threads", workers=2, task=FAKE)
    n = len(grid.runs())
    assert first["counts"] == {"done": n, "failed": 0, "skipped": 0, "total": n}
    for e in first["runs"]:
        scene = BASE.replace(density=e["density"], shear_rate=e["shear_rate"], dissipation=e["dissipation"])
        assert e["phase"] == fake_phase(scene, e["seed"])
        assert load_result(e["path"], scene, e["seed"])["phase"] == e["phase"]
    before = all_files(tmp_path)
    assert len(before) == n
    again = run_sweep(grid, tmp_path, scheduler="threads", workers=2, task=FAKE)
    assert again["counts"] == {"done": 0, "failed": 0, "skipped": n, "total": n}
    assert [e["phase"] for e in again["runs"]] == [e["phase"] for e in first["runs"]]
    assert all_files(tmp_path) == before  # nothing was rewritten
    # a larger grid on the same folder runs only the new points
    bigger = small_grid(dissipations=(0.1, 10.0, 100.0))
    third = run_sweep(bigger, tmp_path, scheduler="synchronous", task=FAKE)
    assert third["counts"] == {"done": 4, "failed": 0, "skipped": n, "total": n + 4}


def test_failures_are_recorded_and_rerun(tmp_path, fast_fake, monkeypatch):
    grid = small_grid()
    monkeypatch.setenv("POWDERSHEAR_FAKE_FAIL", "0.01")  # every run at gamma-dot* = 0.01 blows up
    res = run_sweep(grid, tmp_path, scheduler="threads", task=FAKE)
    failed = [e for e in res["runs"] if e["status"] == "failed"]
    assert len(failed) == 4 and all(e["shear_rate"] == 0.01 for e in failed)
    assert res["counts"] == {"done": 4, "failed": 4, "skipped": 0, "total": 8}
    for e in failed:
        assert "blow-up" in e["message"] and e["phase"] is None
        rec = load_result(e["path"])
        assert rec["status"] == "failed" and "RuntimeError: blow-up" in rec["message"]
        assert any("blow-up" in line for line in rec["summary"]["traceback"])
    monkeypatch.setenv("POWDERSHEAR_FAKE_FAIL", "")
    res2 = run_sweep(grid, tmp_path, scheduler="threads", task=FAKE)
    assert res2["counts"] == {"done": 4, "failed": 0, "skipped": 4, "total": 8}
    assert all(load_result(e["path"])["status"] == "done" for e in res2["runs"])


def test_synchronous_and_dask_agree(tmp_path, fast_fake):
    grid = small_grid()
    a = run_sweep(grid, tmp_path / "a", scheduler="synchronous", task=FAKE)
    b = run_sweep(grid, tmp_path / "b", scheduler="threads", workers=2, task=FAKE)
    strip = lambda r: [(e["density"], e["shear_rate"], e["dissipation"], e["seed"], e["status"], e["phase"])
                       for e in r["runs"]]
    assert strip(a) == strip(b)
    assert a["points"] == b["points"]


def test_interrupted_writes_and_garbage_are_not_results(tmp_path, fast_fake):
    grid = small_grid(shear_rates=(0.1,), dissipations=(1.0,), seeds=(0, 1))
    s = grid.scenes()[0]
    p0, p1 = result_path(tmp_path, s, 0), result_path(tmp_path, s, 1)
    p0.parent.mkdir(parents=True)
    tmp = p0.parent / ".seed0.json.abc123.tmp"  # what a kill in atomic_write_json leaves behind
    tmp.write_text('{"status": "done", "phase": "pl')
    p1.write_text('{"status": "done"}')  # a truncated or foreign file
    res = run_sweep(grid, tmp_path, scheduler="synchronous", task=FAKE)
    assert res["counts"] == {"done": 2, "failed": 0, "skipped": 0, "total": 2}
    assert not tmp.exists()
    assert load_result(p1, s, 1)["status"] == "done"


def test_one_sweep_per_folder(tmp_path, fast_fake):
    fh = _lock(tmp_path)
    try:
        with pytest.raises(ParameterError, match="another sweep"):
            run_sweep(small_grid(), tmp_path, scheduler="synchronous", task=FAKE)
    finally:
        fh.close()
    assert run_sweep(small_grid(), tmp_path, scheduler="synchronous", task=FAKE)["counts"]["done"] == 8


def test_missing_dask_is_a_clear_error(tmp_path, fast_fake, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(ParameterError, match="pip install 'powdershear\\[dask\\]'"):
        run_sweep(small_grid(), tmp_path, scheduler="local", task=FAKE)
    assert run_sweep(small_grid(), tmp_path, scheduler="synchronous", task=FAKE)["counts"]["done"] == 8


def test_point_phases_marks_seed_disagreement():
    e = lambda seed, status, phase, z=1.0: dict(density=0.3, shear_rate=0.1, dissipation=z, seed=seed,
                                                status=status, phase=phase)
    pts = point_phases([e(0, "done", "plate"), e(1, "done", "plate"),
                        e(0, "done", "plate", 2.0), e(1, "done", "cylinder", 2.0),
                        e(0, "failed", None, 3.0), e(1, "done", "droplet", 3.0),
                        e(0, "failed", None, 4.0)])
    assert [p["phase"] for p in pts] == ["plate", "varies", "droplet", None]
    assert [p["failed"] for p in pts] == [0, 0, 1, 1]


def test_scheduling_overhead_table():
    from md.jobs.sweep import scheduling_overhead

    rows = scheduling_overhead(runs=4, seconds=0.02, schedulers=("synchronous", "threads"))
    assert [r["scheduler"] for r in rows] == ["synchronous", "threads"]
    for r in rows:
        assert r["runs"] == 4 and r["failed"] == 0 and r["wall_seconds"] >= r["ideal_seconds"]


# ---- the figure -----------------------------------------------------------------------------
def test_markers_follow_the_caption():
    # every verdict a record can carry (the patterns, unclear, heating) has its own symbol
    assert set(MARKERS) == set(VERDICTS)
    styles = [MARKERS[p] for p in VERDICTS]
    assert len(set(styles)) == len(styles)
    assert MARKERS["uniform"] == ("o", "red", True) and MARKERS["droplet+gas"] == ("o", "blue", False)
    assert MARKERS["plate"] == ("s", "black", True) and MARKERS["inverse-cylinder"] == ("v", "black", True)


def test_figure_from_results(tmp_path, fast_fake):
    grid = small_grid(densities=(0.156, 0.305), dissipations=(0.1, 1.0, 100.0), seeds=(0, 1, 2))
    res = run_sweep(grid, tmp_path, scheduler="synchronous", task=FAKE)
    pts = points_from_dir(tmp_path)
    key = lambda p: (p["density"], p["shear_rate"], p["dissipation"])
    assert sorted((key(p), p["phase"]) for p in pts) == sorted((key(p), p["phase"]) for p in res["points"])
    assert any(p["phase"] == "varies" for p in pts)  # the fake map has seed dependence at 10^2
    png = plot_phase_diagram(pts, tmp_path / "pd.png")
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "pd.png").read_bytes() == png
    from md.jobs.phase_diagram import _main

    assert _main([str(tmp_path)]) == 0 and (tmp_path / "phase_diagram.png").read_bytes()[:4] == b"\x89PNG"


# ---- the command line -----------------------------------------------------------------------
def sweep_args(out, *extra):
    return ("sweep", "--density", "0.305", "--shear-rate", "0.1,0.3", "--dissipation", "0.01,0.1",
            "--seeds", "2", "--N", "500", "--steps", "10", "--out", str(out), "--task", FAKE, *extra)


def test_cli_on_a_real_local_cluster(tmp_path, cli):
    env = {"POWDERSHEAR_FAKE_SECONDS": "0.05"}
    r = cli("md", *sweep_args(tmp_path, "--scheduler", "local", "--workers", "2", "--json"), env=env)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["counts"] == {"done": 8, "failed": 0, "skipped": 0, "total": 8}
    assert len(d["runs"]) == 8
    for e in d["runs"]:
        assert set(e) >= {"density", "shear_rate", "dissipation", "seed", "status", "phase", "path"}
        assert e["status"] == "done" and e["phase"] in PHASES
        rec = load_result(e["path"])
        assert rec["scene"]["N"] == 500 and rec["scene"]["steps"] == 10 and rec["seed"] == e["seed"]
    pids = {load_result(e["path"])["pid"] for e in d["runs"]}
    assert len(pids) == 2  # ran in the two worker processes of the LocalCluster
    assert Path(d["figure"]).read_bytes()[:4] == b"\x89PNG"
    assert d["meta"]["scene"]["N"] == 500 and d["meta"]["toolkit_version"]
    assert json.loads((tmp_path / "result.json").read_text())["counts"] == d["counts"]
    r2 = cli("md", *sweep_args(tmp_path, "--scheduler", "threads", "--json"), env=env)
    assert r2.returncode == 0, r2.stderr
    assert json.loads(r2.stdout)["counts"] == {"done": 0, "failed": 0, "skipped": 8, "total": 8}


def test_a_dead_worker_is_recorded_as_failed(tmp_path, cli):
    env = {"POWDERSHEAR_FAKE_SECONDS": "0.05", "POWDERSHEAR_FAKE_FAIL": "die=0.3",
           "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0",  # no retries of the dying task
           "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0"}  # one task in flight per worker
    r = cli("md", *sweep_args(tmp_path, "--scheduler", "local", "--workers", "2", "--json"), env=env)
    assert r.returncode == 2, r.stderr  # failed runs: exit 2, after the records and the JSON
    assert "4 of 8 runs failed" in r.stderr.strip().splitlines()[-1]
    d = json.loads(r.stdout)
    assert d["counts"] == {"done": 4, "failed": 4, "skipped": 0, "total": 8}
    for e in d["runs"]:
        rec = load_result(e["path"])
        assert rec["status"] == e["status"] == ("failed" if e["shear_rate"] == 0.3 else "done")
        if e["status"] == "failed":
            assert "KilledWorker" in rec["message"] and rec["phase"] is None


@pytest.mark.parametrize("bad", [("--shear-rate", "0.1,x"), ("--dissipation=-1:1:0",), ("--density", "2"),
                                 ("--seeds", "0"), ("--workers", "0"), ("--set", "N=10"),
                                 ("--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1"),
                                 ("--scheduler", "lcoal"), ("--scheduler", "missing.json")])
def test_cli_bad_input_exits_2(tmp_path, capsys, bad):
    from md.__main__ import main

    args = list(sweep_args(tmp_path, "--scheduler", "synchronous"))
    args += list(bad)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "error" in err


def test_cli_needs_out(cli):
    r = cli("md", "sweep", "--shear-rate", "0.1", "--task", FAKE, "--scheduler", "synchronous")
    assert r.returncode == 2 and "out" in r.stderr


# ---- faults ---------------------------------------------------------------------------------
def _live_in_group(pgid: int) -> list[int]:
    import psutil

    pids = []
    for p in psutil.process_iter(["pid", "status"]):
        try:
            if os.getpgid(p.info["pid"]) == pgid and p.info["status"] != psutil.STATUS_ZOMBIE:
                pids.append(p.info["pid"])
        except (ProcessLookupError, psutil.Error):
            pass
    return pids


def test_sigkill_mid_sweep_loses_nothing_and_rerun_completes(tmp_path):
    out = tmp_path / "sweep"
    args = ["sweep", "--density", "0.305", "--shear-rate=-2:0:8", "--dissipation", "0.1,10",
            "--seeds", "2", "--N", "500", "--steps", "10", "--out", str(out), "--task", FAKE,
            "--scheduler", "local", "--workers", "2", "--json"]
    total = 8 * 2 * 2
    env = dict(os.environ, CI="true", POWDERSHEAR_FAKE_SECONDS="0.4")
    env.pop("POWDERSHEAR_FAKE_FAIL", None)
    proc = subprocess.Popen([sys.executable, "-m", "md", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        t0 = time.monotonic()
        while len(list(out.glob("runs/*/seed*.json"))) < 4:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() - t0 < 180, "the sweep did not start"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the client, the nannies and the Dask workers
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()
    t0 = time.monotonic()
    while _live_in_group(proc.pid) and time.monotonic() - t0 < 20:
        time.sleep(0.1)
    assert not _live_in_group(proc.pid), "Dask workers survived the kill"

    before = all_files(out)
    assert 4 <= len(before) < total  # killed mid-way
    for path in before:
        rec = load_result(path)  # every result file parses and is complete
        assert rec is not None and rec["status"] == "done" and rec["phase"] in PHASES
        scene = MDScene.from_dict(rec["scene"])
        assert rec["phase"] == fake_phase(scene, rec["seed"])
        assert Path(path) == result_path(out, scene, rec["seed"])
    stray = [p for p in out.rglob("*") if p.is_file() and str(p) not in before]
    assert all(p.name.endswith(".tmp") or p.name in ("sweep.json", ".sweep.lock") for p in stray), stray

    r = subprocess.run([sys.executable, "-m", "md", *args], cwd=ROOT, env=dict(env, POWDERSHEAR_FAKE_SECONDS="0.02"),
                       capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["counts"] == {"done": total - len(before), "failed": 0, "skipped": len(before), "total": total}
    after = all_files(out)
    assert len(after) == total
    assert all(after[p] == b for p, b in before.items())  # finished runs were not redone
    skipped = {e["path"] for e in d["runs"] if e["skipped"]}
    assert skipped == set(before)
    assert not list(out.rglob(".seed*.tmp"))


# ---- the real engine ------------------------------------------------------------------------
def test_real_engine_with_a_stub_classifier(tmp_path, monkeypatch):
    """run_point drives md.engine at a tiny size and hands the final frame to the classifier."""
    import types

    import md.jobs.sweep as sweep
    from md.core.frame import Frame

    seen = []

    def classify(frame):
        assert isinstance(frame, Frame)
        seen.append((frame.N, frame.shear_rate, frame.box_length))
        return types.SimpleNamespace(label="plate")

    monkeypatch.setattr(sweep, "classify", classify)
    base = MDScene(N=200, steps=40, equilibration_time=0.25)
    grid = SweepGrid(densities=(0.305,), shear_rates=(0.1,), dissipations=(1.0,), seeds=(0, 1), base=base)
    res = run_sweep(grid, tmp_path, scheduler="synchronous", task="md")
    assert res["counts"] == {"done": 2, "failed": 0, "skipped": 0, "total": 2}, res["runs"]
    assert seen == [(200, 0.1, base.box_length)] * 2
    recs = [load_result(e["path"]) for e in res["runs"]]
    assert all(r["phase"] == "plate" and r["summary"]["steps"] == 40 for r in recs)
    assert not any(r["summary"]["reused_engine_output"] for r in recs)
    assert recs[0]["summary"]["temperature"] != recs[1]["summary"]["temperature"]  # seeds differ
    # the record lost (killed after the MD): the rerun classifies the kept MD output again
    Path(res["runs"][0]["path"]).unlink()
    again = run_sweep(grid, tmp_path, scheduler="synchronous", task="md")
    assert again["counts"] == {"done": 1, "failed": 0, "skipped": 1, "total": 2}
    rec = load_result(res["runs"][0]["path"])
    assert rec["summary"]["reused_engine_output"] and rec["summary"]["temperature"] == recs[0]["summary"]["temperature"]


def test_checkpointed_run_continues_after_a_kill(tmp_path, monkeypatch):
    """With checkpoint_every, a run killed mid-way continues from its checkpoint and ends
    bit for bit where an uninterrupted run ends, with the same thermo samples."""
    import md.jobs.sweep as sweep
    from md.jobs.sweep import _simulate_resumable

    monkeypatch.setattr(sweep, "classify", lambda f: "plate")
    base = MDScene(N=200, steps=300, equilibration_time=0.25)
    grid = SweepGrid(densities=(0.305,), shear_rates=(0.3,), dissipations=(1.0,), seeds=(5,), base=base)
    scene = grid.scenes()[0]
    opts = {"checkpoint_every": 100}
    a = run_sweep(grid, tmp_path / "a", scheduler="synchronous", task="md", task_options=opts)
    assert a["counts"]["done"] == 1
    # the same run killed after its checkpoint at step 200: no summary, no final frame
    run_b = result_path(tmp_path / "b", scene, 5).with_suffix("")
    run_b.mkdir(parents=True)
    _simulate_resumable(scene.replace(steps=200), 5, run_b, 100)
    (run_b / "summary.json").unlink()
    (run_b / "final.npz").unlink()
    b = run_sweep(grid, tmp_path / "b", scheduler="synchronous", task="md", task_options=opts)
    assert b["counts"]["done"] == 1
    ra, rb = (load_result(r["runs"][0]["path"])["summary"] for r in (a, b))
    assert ra["resumed_from_step"] is None and rb["resumed_from_step"] == 200
    run_a = Path(a["runs"][0]["path"]).with_suffix("")
    with np.load(run_a / "final.npz") as fa, np.load(run_b / "final.npz") as fb:
        assert np.array_equal(fa["positions"], fb["positions"]) and np.array_equal(fa["velocities"], fb["velocities"])
    with np.load(run_a / "thermo.npz") as ta, np.load(run_b / "thermo.npz") as tb:
        assert np.array_equal(ta["step"], [0, 100, 200, 300])
        assert np.array_equal(ta["step"], tb["step"]) and np.array_equal(ta["temperature"], tb["temperature"])
    assert ra["temperature"] == rb["temperature"] and ra["steps"] == rb["steps"] == 300
    with pytest.raises(ParameterError, match="multiple of 100"):
        run_sweep(grid, tmp_path / "c", scheduler="synchronous", task="md", task_options={"checkpoint_every": 50})


def test_a_failing_classifier_is_recorded_and_the_md_is_reused(tmp_path, monkeypatch):
    import md.jobs.sweep as sweep

    def broken(frame):
        raise RuntimeError("the classifier broke")

    grid = SweepGrid(densities=(0.305,), shear_rates=(0.1,), dissipations=(1.0,), seeds=(0,),
                     base=MDScene(N=200, steps=10, equilibration_time=0.1))
    with monkeypatch.context() as m:
        m.setattr(sweep, "classify", broken)
        res = run_sweep(grid, tmp_path, scheduler="synchronous", task="md")
    assert res["counts"]["failed"] == 1
    assert "the classifier broke" in res["runs"][0]["message"]
    again = run_sweep(grid, tmp_path, scheduler="synchronous", task="md")
    assert again["counts"]["done"] == 1
    assert load_result(again["runs"][0]["path"])["summary"]["reused_engine_output"] is True


def test_blow_up_is_recorded(tmp_path):
    """A real blow-up of the engine (a time step far too large) becomes a failed record."""
    grid = SweepGrid(densities=(0.723,), shear_rates=(1.0,), dissipations=(0.0,), seeds=(0,),
                     base=MDScene(N=300, steps=200, equilibration_time=0.0, dt=0.02, init_temperature=50.0))
    res = run_sweep(grid, tmp_path, scheduler="synchronous", task="md")
    e = res["runs"][0]
    assert e["status"] == "failed" and "blow-up" in e["message"], e


@pytest.mark.lammps
def test_lammps_decks_round_trip(tmp_path, monkeypatch, cli):
    """Export decks for the runs not done, run them in LAMMPS, record them with --from-lammps."""
    from md.formats.lammps import import_lammps, lammps_available

    if not lammps_available():
        pytest.skip("the lammps wheel is not installed")
    import md.jobs.sweep as sweep

    args = ["sweep", "--density", "0.305", "--shear-rate", "0.1", "--dissipation", "1", "--seeds", "2",
            "--N", "300", "--steps", "50", "--set", "equilibration_time=0.5", "--out", str(tmp_path)]
    r = cli("md", *args, "--export-lammps", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["count"] == 2 and Path(d["list"]).read_text().split() == [e["deck"] for e in d["decks"]]
    grid = SweepGrid(densities=(0.305,), shear_rates=(0.1,), dissipations=(1.0,), seeds=(0, 1),
                     base=MDScene(N=300, steps=50, equilibration_time=0.5))
    frames = []
    monkeypatch.setattr(sweep, "classify", lambda f: frames.append(f) or "droplet")
    res = run_sweep(grid, tmp_path, scheduler="synchronous", task="lammps")  # decks not run yet
    assert res["counts"]["failed"] == 2 and "run the exported deck first" in res["runs"][0]["message"]
    lammps = import_lammps()
    for e in d["decks"]:
        assert Path(e["path"]).parent == Path(e["deck"]).parent.parent.parent
        monkeypatch.chdir(Path(e["deck"]).parent)
        lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none"])
        lmp.file("deck.in")
        lmp.close()
    res = run_sweep(grid, tmp_path, scheduler="synchronous", task="lammps")
    assert res["counts"] == {"done": 2, "failed": 0, "skipped": 0, "total": 2}, res["runs"]
    assert [f.N for f in frames] == [300, 300] and not np.array_equal(frames[0].positions, frames[1].positions)
    for f in frames:  # the Lees-Edwards offset of 50 (+1, LAMMPS's clock) steps of shear
        assert f.step == 51 and np.isfinite(f.velocities).all()
        L = grid.base.box_length
        expect = (0.1 * L * 51 * grid.base.dt + L / 2) % L - L / 2
        assert abs(f.shear_offset - expect) < 1e-9 * L
    r = cli("md", *args, "--export-lammps", "--json")
    assert json.loads(r.stdout)["count"] == 0  # everything is done now


# ---- the real engine and classifier -----------------------------------------------------------
@pytest.mark.slow
def test_real_engine_tiny_sweep(tmp_path):
    """The sweep on a real LocalCluster gives what a direct run of the engine and the classifier
    gives for the same scene and seed (the workers run 1 numba thread each, this process more)."""
    from md.analysis.phases import classify
    from md.core.frame import Frame
    from md.engine import simulate

    assert TASKS["md"].__name__ == "run_point"
    base = MDScene(N=400, steps=400, equilibration_time=2.0)
    grid = SweepGrid(densities=(0.305,), shear_rates=(0.1,), dissipations=(0.01, 1.0), seeds=(0, 1), base=base)
    res = run_sweep(grid, tmp_path / "sweep", scheduler="local", workers=2, task="md")
    assert res["counts"] == {"done": 4, "failed": 0, "skipped": 0, "total": 4}, res["runs"]
    for e in res["runs"]:
        rec = load_result(e["path"])
        assert rec["phase"] in PHASES and rec["summary"]["classification"]["phase"] == rec["phase"]
        scene = MDScene.from_dict(rec["scene"])
        direct = simulate(scene, e["seed"], out=tmp_path / f"direct{e['seed']}")
        with np.load(tmp_path / f"direct{e['seed']}" / "final.npz") as d:
            frame = Frame(d["positions"], d["velocities"], float(d["box_length"]),
                          shear_offset=float(d["shear_offset"]), shear_rate=float(d["shear_rate"]))
        with np.load(Path(e["path"]).with_suffix("") / "final.npz") as d:
            assert np.allclose(d["positions"], frame.positions, rtol=0, atol=1e-6)
        assert rec["summary"]["steps"] == direct["steps"] == 400
        assert classify(frame).label == rec["phase"]
    again = run_sweep(grid, tmp_path / "sweep", scheduler="synchronous", task="md")
    assert again["counts"] == {"done": 0, "failed": 0, "skipped": 4, "total": 4}


def test_tasks_by_name_or_import_path():
    assert resolve_task("md") is TASKS["md"] and resolve_task(FAKE) is _sweep_doubles.fake_task
    assert "fake" not in TASKS  # the doubles live in tests/, not in the library
    for bad in ("nope", "no_such_module_xyz:f", "_sweep_doubles:nope", "_sweep_doubles:FAKE", "a:b:c"):
        with pytest.raises(ParameterError, match="task"):
            resolve_task(bad)


def test_a_run_pins_numba_threads_to_the_running_pool(tmp_path, monkeypatch):
    """numba refuses a NUMBA_NUM_THREADS that differs from its running pool at the next
    compilation; a run sets the variable back to the pool's width before its task starts."""
    import numba

    from md.jobs.sweep import execute_run

    monkeypatch.setenv("NUMBA_NUM_THREADS", str(numba.config.NUMBA_NUM_THREADS + 7))
    scene = MDScene().replace(N=125, steps=5)
    rec = execute_run(FAKE, scene.to_dict(), 0, str(tmp_path / "r.json"))
    assert rec["status"] == "done"
    assert os.environ["NUMBA_NUM_THREADS"] == str(numba.config.NUMBA_NUM_THREADS)
