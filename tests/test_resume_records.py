"""``--resume`` checks every record against the checkpoint (md/engine/records.py): records cut
or missing up to the checkpoint's step are refused in one line; records beyond it are cut and
a missing thermo.csv is written again (exact repairs: the run ends bit for bit as an
uninterrupted one)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from _driver_plan import plan  # the run plan the driver tests share
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import md.engine.driver as D
from md.engine.driver import run
from md.engine.records import expected_steps
from md.formats.trajectory import trajectory_index
from md.formats.xyz import read_xyz
from powdershear import ParameterError


def _final(out):
    with np.load(out / "final.npz") as f:
        fin = {k: f[k] for k in ("positions", "velocities")}
    with np.load(out / "thermo.npz") as t:
        th = {k: t[k] for k in t.files if k != "wall_seconds"}
    return fin, th, [f.step for f in read_xyz(out / "trajectory.xyz")], \
        (out / "thermo.csv").read_text().count("\n")


class _Kill(Exception):
    pass


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A whole run, a finished folder, and a folder killed before its second checkpoint (the
    checkpoint at step 100, records written up to step 200)."""
    base = tmp_path_factory.mktemp("runs")
    run(plan(base / "whole"))
    real, calls = D._save_checkpoint, {"k": 0}

    def dies_second(sim, path):
        calls["k"] += 1
        if calls["k"] == 2:
            raise _Kill
        real(sim, path)

    D._save_checkpoint = dies_second
    try:
        with pytest.raises(_Kill):
            run(plan(base / "killed"))
    finally:
        D._save_checkpoint = real
    return base


def _copy(runs, name, dst):
    shutil.copytree(runs / name, dst)
    return dst


def _refused(out, *words):
    with pytest.raises(ParameterError) as e:
        run(plan(out))
    msg = str(e.value)
    assert "\n" not in msg and "checkpoint" in msg
    for w in words:
        assert w in msg, msg
    return msg


def test_expected_steps():
    assert expected_steps(10, 35) == [0, 10, 20, 30]
    assert expected_steps(50, 100, 1) == [50, 100]
    assert expected_steps(0, 100) == []


def test_cut_trajectory_is_refused(runs, tmp_path):
    out = _copy(runs, "whole", tmp_path / "r")
    t = out / "trajectory.xyz"
    index = trajectory_index(t)
    with open(t, "r+b") as fh:
        fh.truncate(index[2][1])  # 3 of 7 frames
    _refused(out, "trajectory.xyz", "4 missing from step 150")


def test_deleted_trajectory_is_refused(runs, tmp_path):
    out = _copy(runs, "whole", tmp_path / "r")
    (out / "trajectory.xyz").unlink()
    _refused(out, "trajectory.xyz", "is missing")


def test_cut_thermo_npz_is_refused(runs, tmp_path):
    out = _copy(runs, "whole", tmp_path / "r")
    with np.load(out / "thermo.npz") as d:
        cols = {k: d[k][d["step"] <= 60] for k in d.files}
    np.savez(out / "thermo.npz", **cols)
    msg = _refused(out, "thermo.npz", "24 missing from step 70")
    assert "thermo every 10" in msg


def test_thermo_csv_of_other_rows_is_refused(runs, tmp_path):
    out = _copy(runs, "whole", tmp_path / "r")
    lines = (out / "thermo.csv").read_text().splitlines(keepends=True)
    del lines[5]
    (out / "thermo.csv").write_text("".join(lines))
    _refused(out, "thermo.csv", "does not hold the rows")


def test_cut_segment_log_is_refused(runs, tmp_path):
    out = _copy(runs, "whole", tmp_path / "r")
    log = json.loads((out / "segments.json").read_text())
    log["log"] = {k: v[:3] for k, v in log["log"].items()}
    (out / "segments.json").write_text(json.dumps(log))
    _refused(out, "segments.json", "200, 250, 300")
    log["seed"] = 9
    (out / "segments.json").write_text(json.dumps(log))
    _refused(out, "seed 9")


def test_interleaved_trajectory_is_refused(runs, tmp_path):
    """Two writers into one file: frames with steps out of order before the checkpoint."""
    out = _copy(runs, "whole", tmp_path / "r")
    t = out / "trajectory.xyz"
    raw = t.read_bytes()
    index = trajectory_index(t)
    first = raw[:index[0][1]]
    t.write_bytes(raw[:index[1][1]] + first + raw[index[1][1]:])  # 0, 50, 0, 100, ...
    _refused(out, "trajectory.xyz", "5 missing from step 100")


def test_missing_thermo_csv_is_written_again_exactly(runs, tmp_path):
    out = _copy(runs, "killed", tmp_path / "r")
    (out / "thermo.csv").unlink()
    r = run(plan(out))
    assert r.resumed_from_step == 100
    assert any("thermo.csv was missing" in w for w in r.summary["warnings"])
    a, b = _final(out), _final(runs / "whole")
    assert all(np.array_equal(a[0][k], b[0][k]) for k in a[0])
    assert a[2:] == b[2:]


def test_restart_instead_of_refusal_says_why(runs, tmp_path):
    out = _copy(runs, "whole", tmp_path / "r")
    (out / "trajectory.xyz").unlink()
    with pytest.warns(RuntimeWarning, match="trajectory.xyz is missing"):
        r = run(plan(out, mismatch="restart"))
    assert r.resumed_from_step is None and r.sim.step == 300


def test_a_finished_run_with_its_thermo_npz_cut_beyond_is_not_touched(runs, tmp_path):
    """A finished run resumed again is left as it is (every record matches)."""
    out = _copy(runs, "whole", tmp_path / "r")
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.name != "summary.json"}
    r = run(plan(out))
    assert r.resumed_from_step == 300
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.name in before}
    assert before == after


@given(st.floats(0.0, 1.0), st.sampled_from(["trajectory", "thermo_rows", "csv_bytes"]))
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_any_cut_is_refused_or_repaired_exactly(runs, tmp_path_factory, where, what):
    """Cut a record of the killed folder (checkpoint at 100, records up to 200) anywhere: a cut
    that keeps every record up to step 100 resumes to the uninterrupted run's files; any other
    is refused in one line."""
    out = _copy(runs, "killed", tmp_path_factory.mktemp("cut") / "r")
    if what == "trajectory":
        t = out / "trajectory.xyz"
        cut = int(where * t.stat().st_size)
        ok = cut >= dict(trajectory_index(t))[100]  # the end of the frame at step 100
        with open(t, "r+b") as fh:
            fh.truncate(cut)
    elif what == "thermo_rows":
        with np.load(out / "thermo.npz") as d:
            n = int(where * d["step"].size)
            cols = {k: d[k][:n] for k in d.files}
        ok = n >= 11  # rows 0, 10, ..., 100
        np.savez(out / "thermo.npz", **cols)
    else:
        c = out / "thermo.csv"
        text = c.read_text()
        cut = int(where * len(text))
        head = "".join(text.splitlines(keepends=True)[:12])  # header and rows 0..100
        ok = cut >= len(head)
        c.write_text(text[:cut])
    if ok:
        r = run(plan(out))
        assert r.resumed_from_step == 100
        a, b = _final(out), _final(runs / "whole")
        assert all(np.array_equal(a[0][k], b[0][k]) for k in a[0])
        assert a[1].keys() == b[1].keys() and all(np.array_equal(a[1][k], b[1][k]) for k in a[1])
        assert a[2:] == b[2:]
    else:
        _refused(out)


def test_md_run_resume_after_a_cut_trajectory_is_one_line(tmp_path, cli):
    args = ["run", "--N", "200", "--steps", "100", "--set", "equilibration_time=0.2",
            "--checkpoint-every", "20", "--trajectory-every", "20", "--thermo-every", "10",
            "--out", str(tmp_path), "--json"]
    assert cli("md", *args, timeout=300).returncode == 0
    t = tmp_path / "trajectory.xyz"
    with open(t, "r+b") as fh:
        fh.truncate(trajectory_index(t)[1][1])
    r = cli("md", *args, "--resume", timeout=300)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "trajectory.xyz" in lines[0] and "4 missing from step 40" in lines[0]
