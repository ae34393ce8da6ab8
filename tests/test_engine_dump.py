"""The engine's LAMMPS dumps carry each frame's time and shear rate on the TIMESTEP line, so
``md analyze`` of a dump the engine wrote reports them without ``--shear-rate``; OVITO,
MDAnalysis and ASE read such a dump as before."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from md.core.frame import Frame
from md.engine.driver import RunPlan, run
from md.formats.dump import lammps_dump_frame_text, read_lammps_dump
from md.formats.trajectory import read_trajectory
from md.formats.xyz import read_xyz
from md.scene import MDScene

SCENE = MDScene(N=200, density=0.305, equilibration_time=0.2, steps=100, shear_rate=0.3)
_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(_finite.filter(lambda x: abs(x) < 1e300), st.floats(-10.0, 10.0), st.integers(0, 10**9))
@settings(max_examples=60, deadline=None)
def test_time_and_shear_rate_round_trip_exactly(tmp_path_factory, t, g, step):
    rng = np.random.default_rng(0)
    f = Frame(rng.uniform(-2.0, 2.0, (3, 3)), rng.normal(size=(3, 3)), 4.0, shear_offset=0.5,
              shear_rate=g, time=t, step=step)
    path = tmp_path_factory.mktemp("d") / "t.dump"
    path.write_text(lammps_dump_frame_text(f, meta=True))
    back = read_lammps_dump(path)[0]
    assert back.time == t and back.shear_rate == g and back.step == step
    assert read_lammps_dump(path, shear_rate=0.1)[0].shear_rate == 0.1  # the caller's wins


def test_a_plain_dump_is_unchanged(tmp_path):
    f = Frame(np.zeros((2, 3)) + [[0, 0, 0], [1, 1, 1]], np.zeros((2, 3)), 4.0, shear_rate=0.2,
              time=1.5, step=7)
    text = lammps_dump_frame_text(f)
    assert text.splitlines()[0] == "ITEM: TIMESTEP"
    (tmp_path / "p.dump").write_text(text)
    back = read_lammps_dump(tmp_path / "p.dump")[0]
    assert back.shear_rate == 0.0 and np.isnan(back.time)


@pytest.fixture(scope="module")
def engine_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("eng")
    for fmt in ("dump", "xyz"):
        run(RunPlan(SCENE, 1, out=base / fmt, trajectory_every=50, trajectory_format=fmt,
                    thermo_every=50))
    return base


def test_the_engines_dump_has_the_xyz_times_and_shear_rates(engine_runs):
    d = read_trajectory(engine_runs / "dump" / "trajectory.dump")
    x = read_xyz(engine_runs / "xyz" / "trajectory.xyz")
    assert [f.step for f in d] == [f.step for f in x] == [0, 50, 100]
    assert [f.time for f in d] == [f.time for f in x]
    assert [f.shear_rate for f in d] == [f.shear_rate for f in x] == [0.3] * 3


def test_md_analyze_of_the_engines_dump_reports_shear_rate_and_time(engine_runs, cli):
    r = cli("md", "analyze", str(engine_runs / "dump" / "trajectory.dump"), "--json", timeout=300)
    assert r.returncode == 0, r.stderr
    a = json.loads(r.stdout)
    x = read_xyz(engine_runs / "xyz" / "trajectory.xyz")[-1]
    assert a["shear_rate"] == 0.3 and a["time"] == x.time


def test_other_readers_read_the_engines_dump(engine_runs):
    path = engine_runs / "dump" / "trajectory.dump"
    ours = read_trajectory(path)
    mda = pytest.importorskip("MDAnalysis")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u = mda.Universe(str(path), format="LAMMPSDUMP", dt=SCENE.dt)
    assert len(u.trajectory) == 3 and u.atoms.n_atoms == SCENE.N
    ase_io = pytest.importorskip("ase.io")
    frames = ase_io.read(str(path), index=":", format="lammps-dump-text")
    assert len(frames) == 3 and len(frames[0]) == SCENE.N
    ovito_io = pytest.importorskip("ovito.io")
    p = ovito_io.import_file(str(path))
    assert p.source.num_frames == 3
    data = p.compute(2)
    assert data.particles.count == SCENE.N and data.attributes["Timestep"] == ours[-1].step
