"""Checkpoints: bit-for-bit restart, no pickle, clear errors for truncated or foreign files."""

import io
import json
import zipfile

import numpy as np
import pytest

from md.engine import Simulation
from md.engine.checkpoint import MAGIC, load_checkpoint
from md.engine.observers import CheckpointWriter
from md.scene import MDScene
from powdershear import ParameterError


@pytest.fixture(scope="module")
def run_with_checkpoint(tmp_path_factory):
    d = tmp_path_factory.mktemp("ck")
    sc = MDScene(N=300, density=0.305, equilibration_time=0.4, dt=0.005)
    sim = Simulation(sc, seed=21)
    sim.run(60, observers=[CheckpointWriter(30, d / "ck30.npz")])
    # the checkpoint at step 30 was replaced at 60: keep a copy of the step-30 one by rerunning
    sim30 = Simulation(sc, seed=21)
    sim30.run(30, observers=[CheckpointWriter(30, d / "mid.npz")])
    return sim, d


def test_restart_is_bit_for_bit(run_with_checkpoint):
    full, d = run_with_checkpoint
    back = Simulation.from_checkpoint(d / "mid.npz")
    assert back.step == 30
    back.run(30, observers=[CheckpointWriter(30, d / "again.npz")])
    a, b = full.frame(), back.frame()
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    assert a.shear_offset == b.shear_offset
    ea, eb = full.energy_budget(), back.energy_budget()
    assert ea == eb
    assert full.rebuilds == back.rebuilds


def test_loads_without_pickle_and_has_header(run_with_checkpoint):
    _, d = run_with_checkpoint
    with np.load(d / "mid.npz", allow_pickle=False) as z:
        header = json.loads(z["header"].tobytes().decode())
        assert all(z[k].dtype != object for k in z.files)
    assert header["magic"] == MAGIC and header["format_version"] == 1
    assert header["step"] == 30 and "density" in header["scene_toml"]
    assert header["rng"]["bit_generator"] == "PCG64" and len(header["checksum"]) == 64


def test_truncated_file_is_refused(run_with_checkpoint, tmp_path):
    _, d = run_with_checkpoint
    raw = (d / "mid.npz").read_bytes()
    for cut in (10, len(raw) // 2, len(raw) - 30):
        p = tmp_path / f"cut{cut}.npz"
        p.write_bytes(raw[:cut])
        with pytest.raises(ParameterError, match="checkpoint") as e:
            load_checkpoint(p)
        assert "\n" not in str(e.value)


def test_foreign_and_corrupted_files_are_refused(run_with_checkpoint, tmp_path):
    _, d = run_with_checkpoint
    p = tmp_path / "foreign.npz"
    np.savez(p, positions=np.zeros((3, 3)))
    with pytest.raises(ParameterError, match="foreign"):
        load_checkpoint(p)
    p = tmp_path / "text.npz"
    p.write_text("hello")
    with pytest.raises(ParameterError, match="unreadable"):
        load_checkpoint(p)
    p = tmp_path / "pickle.npz"  # an object array would need pickle: refused, never unpickled
    buf = io.BytesIO()
    np.savez(buf, header=np.array([{"magic": MAGIC}], dtype=object))
    p.write_bytes(buf.getvalue())
    with pytest.raises(ParameterError, match="checkpoint"):
        load_checkpoint(p)
    # flip one value of the velocities: the checksum catches it
    src = d / "mid.npz"
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays["velocities"][0, 0] += 1e-12
    p = tmp_path / "corrupt.npz"
    np.savez(p, **arrays)
    with pytest.raises(ParameterError, match="checksum"):
        load_checkpoint(p)
    with pytest.raises(ParameterError, match="no such file"):
        load_checkpoint(tmp_path / "missing.npz")
    assert zipfile.is_zipfile(src)
