"""A full disk (here: a file size limit, RLIMIT_FSIZE, which fails writes with EFBIG) ends a
command in one line with exit status 2, leaves no file that looks finished, and ``md run
--resume`` afterwards continues from the last good checkpoint to the files of an uninterrupted
run, byte for byte."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from md.engine.checkpoint import load_checkpoint
from md.formats.xyz import read_xyz
from powdershear import ParameterError

ROOT = Path(__file__).resolve().parents[1]
RUN = ["run", "--N", "200", "--steps", "100", "--set", "equilibration_time=0.2",
       "--checkpoint-every", "20", "--trajectory-every", "10", "--thermo-every", "10", "--json"]
#: the files whose bytes do not depend on the wall clock
SAME = ("final.npz", "final.xyz", "trajectory.xyz", "checkpoint.npz")


def _cli(package, *args, limit=None):
    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    env = dict(os.environ, PYTHONPATH=str(ROOT), CI="true")
    return subprocess.run([sys.executable, "-m", package, *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=300, stdin=subprocess.DEVNULL,
                          preexec_fn=limited if limit else None)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    r = _cli("md", *RUN, "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def _looks_finished(out: Path) -> bool:
    return any((out / n).exists() for n in ("summary.json", "result.json"))


def test_md_run_on_a_full_disk_is_one_line_and_resumes(reference, tmp_path):
    out = tmp_path / "full"
    r = _cli("md", *RUN, "--out", str(out), limit=100_000)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "trajectory.xyz" in lines[0] and "EFBIG" in lines[0]
    assert not _looks_finished(out) and not (out / "final.npz").exists()
    assert not list(out.glob(".*.tmp"))  # no temporary of an atomic write left
    with pytest.raises(ParameterError, match="truncated"):  # md analyze refuses the torn file
        read_xyz(out / "trajectory.xyz")
    step = load_checkpoint(out / "checkpoint.npz")["step"]  # the last good checkpoint
    assert 0 < step < 100
    r = _cli("md", *RUN, "--out", str(out), "--resume")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["resumed_from_step"] == step
    for name in SAME:
        assert (out / name).read_bytes() == (reference / name).read_bytes(), name


@given(st.integers(20_000, 300_000))
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_any_full_disk_point_resumes_to_the_uninterrupted_files(reference, tmp_path_factory, limit):
    out = tmp_path_factory.mktemp("lim") / "run"
    r = _cli("md", *RUN, "--out", str(out), limit=limit)
    largest = max(p.stat().st_size for p in reference.iterdir())
    if limit >= largest:
        assert r.returncode == 0, r.stderr
    else:
        assert r.returncode == 2 and r.stdout == "" and len(r.stderr.strip().splitlines()) == 1
        assert "EFBIG" in r.stderr
        assert not _looks_finished(out)
        assert not list(out.glob(".*.tmp"))
    r = _cli("md", *RUN, "--out", str(out), "--resume")
    assert r.returncode == 0, r.stderr
    for name in SAME:
        assert (out / name).read_bytes() == (reference / name).read_bytes(), name
    with open(out / "thermo.csv") as a, open(reference / "thermo.csv") as b:
        cut = [line.rsplit(",", 1)[0] for line in a]  # wall_seconds is the last column
        assert cut == [line.rsplit(",", 1)[0] for line in b]


def test_langevin_run_on_a_full_disk_leaves_nothing_that_looks_done(tmp_path):
    out = tmp_path / "l"
    r = _cli("langevin", "run", "--tracers", "1000", "--steps", "100", "--out", str(out), "--json",
             limit=4000)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "histograms.npz" in lines[0] and "EFBIG" in lines[0]
    assert not out.exists() or not any(out.iterdir())


def test_export_lammps_on_a_full_disk_is_one_line(tmp_path):
    r = _cli("md", "export-lammps", "--scene", "interface", "--out", str(tmp_path / "deck"),
             "--json", limit=2000)
    assert r.returncode == 2 and r.stdout == "" and len(r.stderr.strip().splitlines()) == 1
    assert "deck" in r.stderr and "EFBIG" in r.stderr
