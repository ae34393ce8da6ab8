"""Our trajectory files opened by the field's own readers: OVITO, MDAnalysis, ASE, gsd (+ freud).

A short sheared Lees-Edwards run of md.engine.Simulation (N = 300, shear rate 1, so the offset
is far from 0 and of either sign over the frames) is written as extended XYZ, LAMMPS dump and
GSD. Each reader's positions, velocities, ids and cell are compared particle by particle with
the engine's frames, and every particle must lie inside the cell the reader declares
(fractional coordinates in [0, 1)). Writers wrap y by multiples of L only, so a file position
minus the declared cell corner equals the frame position + L/2 up to a multiple of L in y and
rounding; velocities are untouched.
"""

import warnings

import numpy as np
import pytest

from md.engine import Simulation
from md.formats.trajectory import read_trajectory
from md.formats.writer import write_gsd, write_lammps_dump, write_xyz
from md.formats.xyz import XYZ_SPECIES, XYZ_TYPE
from md.scene import MDScene

STEPS = (60, 120)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two frames of a sheared run and the three files written from them."""
    scene = MDScene(N=300, equilibration_time=0.1, steps=0, shear_rate=1.0)
    sim = Simulation(scene, 3).equilibrate()
    frames = []
    for k in np.diff((0,) + STEPS):
        sim.run(int(k))
        frames.append(sim.frame())
    d = tmp_path_factory.mktemp("readers")
    files = {"xyz": write_xyz(d / "t.xyz", frames), "dump": write_lammps_dump(d / "t.dump", frames),
             "gsd": write_gsd(d / "t.gsd", frames)}
    return scene, frames, files


def test_the_run_is_sheared(run):
    scene, frames, _ = run
    L = frames[0].box_length
    assert frames[1].step - frames[0].step == STEPS[1] - STEPS[0]
    assert frames[0].shear_offset * frames[1].shear_offset < 0  # both signs of the tilt
    for f in frames:
        assert f.shear_rate == scene.shear_rate and abs(f.shear_offset) > 0.1 * L
        assert np.array_equal(f.ids, np.arange(f.N))


def fractional(pos, cell, origin):
    """Fractional coordinates of ``pos`` in the cell whose vectors are the columns of ``cell``."""
    return np.linalg.solve(np.asarray(cell, float), (np.asarray(pos, float) - origin).T).T


def assert_same_particles(pos, corner, frame, rtol=1e-12, what=""):
    """pos = frame.positions + (corner + L/2) + (0, n L, 0) with integer n, within rtol * L.

    ``corner`` is where the frame's cube corner (-L/2)^3 lies in the reader's coordinates."""
    L = frame.box_length
    d = np.asarray(pos, float) - np.asarray(corner, float) - (frame.positions + 0.5 * L)
    n = np.round(d[:, 1] / L)
    d[:, 1] -= n * L
    err = np.abs(d).max()
    assert err <= rtol * L, f"{what}: positions differ by {err:.3g} (L = {L:.6g})"


def assert_inside(pos, cell, origin, what=""):
    s = fractional(pos, cell, origin)
    out = ~((s >= 0) & (s < 1)).all(axis=1)
    assert not out.any(), f"{what}: {out.mean():.1%} of the particles outside the declared cell"


def le_cell(frame):
    L, d = frame.box_length, frame.shear_offset
    return np.array([[L, 0.0, 0.0], [0.0, L, d], [0.0, 0.0, L]])  # columns a, b, c


# ---- OVITO ---------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["xyz", "dump", "gsd"])
def test_ovito_reads_our_files(run, kind):
    from ovito.io import import_file

    _, frames, files = run
    pipeline = import_file(str(files[kind]))
    assert pipeline.source.num_frames == len(frames)
    single = kind == "gsd"  # the GSD file holds positions and velocities in float32
    rtol = 2e-7 if single else 1e-12
    for k, f in enumerate(frames):
        data = pipeline.compute(k)
        M = np.array(data.cell[...])
        cell, origin = M[:, :3], M[:, 3]
        assert np.allclose(cell, le_cell(f), rtol=0, atol=rtol * f.box_length), (kind, cell)
        assert tuple(data.cell.pbc) == (True, True, True)
        p = data.particles
        pos = np.array(p.positions)
        vel = np.array(p["Velocity"])
        if "Particle Identifier" in p:
            ids = np.array(p["Particle Identifier"])
            assert np.array_equal(ids, f.ids)
        else:  # GSD has no ids: particles are stored in id order
            assert kind == "gsd"
        expect_origin = {"xyz": np.zeros(3), "dump": np.full(3, -0.5 * f.box_length),
                         "gsd": np.array([-0.5, -0.5, -0.5]) * f.box_length
                         + np.array([0.0, -0.5 * f.shear_offset, 0.0])}[kind]
        assert np.allclose(origin, expect_origin, rtol=0, atol=rtol * f.box_length), (kind, origin)
        corner = np.zeros(3) if kind == "xyz" else np.full(3, -0.5 * f.box_length)
        assert_same_particles(pos, corner, f, rtol=rtol * 4, what=f"OVITO {kind}")
        assert_inside(pos, cell, origin, f"OVITO {kind}")
        assert np.allclose(vel, f.velocities, rtol=rtol * 4, atol=rtol * 4), kind


# ---- MDAnalysis ----------------------------------------------------------------------------
def _mda():
    import MDAnalysis

    warnings.filterwarnings("ignore", module="MDAnalysis")
    return MDAnalysis


def test_mdanalysis_reads_our_dump(run):
    mda = _mda()
    scene, frames, files = run
    u = mda.Universe(str(files["dump"]), format="LAMMPSDUMP", dt=scene.dt)
    assert u.trajectory.n_frames == len(frames)
    assert np.array_equal(u.atoms.ids, frames[0].ids)
    for ts, f in zip(u.trajectory, frames, strict=True):
        assert ts.data["step"] == f.step and ts.time == pytest.approx(f.time, rel=1e-12)
        cell = ts.triclinic_dimensions.T  # MDAnalysis: rows are the cell vectors
        assert np.allclose(cell, le_cell(f), rtol=0, atol=1e-6 * f.box_length)
        # MDAnalysis moves the box corner (xlo, ylo, zlo) to the origin; float32 positions
        assert_same_particles(ts.positions, np.zeros(3), f, rtol=1e-6, what="MDAnalysis dump")
        assert_inside(ts.positions, le_cell(f), np.zeros(3), "MDAnalysis dump")
        assert ts.has_velocities
        assert np.allclose(ts.velocities, f.velocities, rtol=1e-6, atol=1e-6)


def test_mdanalysis_reads_positions_of_xyz_and_gsd(run):
    """MDAnalysis's XYZ reader is plain XYZ (names and positions, no cell); its GSD reader takes
    positions but no velocities, and misreads HOOMD's tilt factors as cosines of angles (it
    reports arccos(yz) as gamma), so the cell of a sheared GSD file is wrong there: use the
    dump with MDAnalysis."""
    mda = _mda()
    _, frames, files = run
    u = mda.Universe(str(files["xyz"]))
    assert list(set(u.atoms.names)) == [XYZ_SPECIES]
    for ts, f in zip(u.trajectory, frames, strict=True):
        assert_same_particles(ts.positions, np.zeros(3), f, rtol=1e-6, what="MDAnalysis xyz")
        assert_inside(ts.positions, le_cell(f), np.zeros(3), "MDAnalysis xyz")
    u = mda.Universe(str(files["gsd"]))
    for ts, f in zip(u.trajectory, frames, strict=True):
        assert_same_particles(ts.positions, np.full(3, -0.5 * f.box_length), f, rtol=1e-6,
                              what="MDAnalysis gsd")


# ---- ASE -----------------------------------------------------------------------------------
def test_ase_reads_our_xyz(run):
    import ase.io

    _, frames, files = run
    atoms = ase.io.read(str(files["xyz"]), index=":")
    assert len(atoms) == len(frames)
    for a, f in zip(atoms, frames, strict=True):
        assert set(a.get_chemical_symbols()) == {XYZ_SPECIES}
        assert a.pbc.all()
        assert np.allclose(np.array(a.cell).T, le_cell(f), rtol=0, atol=1e-14 * f.box_length)
        assert_same_particles(a.positions, np.zeros(3), f, rtol=1e-14, what="ASE xyz")
        # ASE's cell has no origin: the scaled positions are the fractional coordinates
        s = a.get_scaled_positions(wrap=False)
        assert ((s >= 0) & (s < 1)).all(), "ASE xyz: particles outside the cell"
        assert np.array_equal(a.arrays["velo"], f.velocities)
        assert np.array_equal(a.arrays["id"], f.ids)
        assert a.info["Step"] == f.step and a.info["Time"] == f.time
        assert a.info["shear_offset"] == f.shear_offset and a.info["shear_rate"] == f.shear_rate


def test_ase_reads_our_dump(run):
    """ASE's LAMMPS reader converts from LAMMPS 'metal' units by default; LJ numbers are
    kept as they are with units="ASE" (the identity)."""
    import ase.io

    _, frames, files = run
    atoms = ase.io.read(str(files["dump"]), index=":", format="lammps-dump-text", units="ASE")
    assert len(atoms) == len(frames)
    for a, f in zip(atoms, frames, strict=True):
        assert np.allclose(np.array(a.cell).T, le_cell(f), rtol=0, atol=1e-14 * f.box_length)
        origin = np.asarray(a.get_celldisp()).ravel()
        assert np.allclose(origin, -0.5 * f.box_length, rtol=1e-15)
        assert_same_particles(a.positions, origin, f, rtol=1e-14, what="ASE dump")
        assert_inside(a.positions, le_cell(f), origin, "ASE dump")
        assert np.allclose(a.get_velocities(), f.velocities, rtol=1e-14, atol=1e-14)


# ---- gsd.hoomd and HOOMD's box (freud implements HOOMD's convention) -----------------------
def test_gsd_is_in_hoomds_convention(run):
    import freud
    import gsd.hoomd

    _, frames, files = run
    with gsd.hoomd.open(str(files["gsd"]), mode="r") as traj:
        assert len(traj) == len(frames)
        for g, f in zip(traj, frames, strict=True):
            L, d = f.box_length, f.shear_offset
            box = np.asarray(g.configuration.box, dtype=np.float64)
            assert np.allclose(box, [L, L, L, 0, 0, d / L], rtol=1e-7, atol=0)
            assert g.configuration.step == f.step and g.configuration.dimensions == 3
            assert g.particles.N == f.N and list(g.particles.types) == [XYZ_TYPE]
            pos = np.asarray(g.particles.position)
            fbox = freud.box.Box.from_box(g.configuration.box)
            assert fbox.contains(pos).all(), "particles outside HOOMD's box"
            s = fbox.make_fractional(pos)
            assert ((s >= 0) & (s < 1)).all()
            # HOOMD's box is centred on 0 (its corner is -(a1 + a2 + a3) / 2), as the Frame's cube
            assert_same_particles(pos, np.full(3, -0.5 * L), f, rtol=3e-7, what="gsd")
            assert np.allclose(g.particles.velocity, f.velocities, rtol=1e-6, atol=1e-6)
            assert np.array_equal(g.log["md/ids"], f.ids)
            assert g.log["md/shear_offset"][0] == d and g.log["md/time"][0] == f.time


def test_our_readers_give_back_the_engine_frames(run):
    scene, frames, files = run
    for kind, tol in (("xyz", 1e-15), ("dump", 1e-15), ("gsd", 3e-7)):
        back = read_trajectory(files[kind], shear_rate=scene.shear_rate)
        assert len(back) == len(frames)
        for b, f in zip(back, frames, strict=True):
            L = f.box_length
            assert b.N == f.N and b.step == f.step and np.array_equal(b.ids, f.ids)
            assert abs(b.shear_offset - f.shear_offset) <= tol * L
            assert np.abs(b.positions - f.positions).max() <= 2 * tol * L, kind
            assert np.abs(b.velocities - f.velocities).max() <= tol * 8, kind
            assert np.all(b.positions >= -L / 2) and np.all(b.positions < L / 2)
