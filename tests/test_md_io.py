"""md.formats (xyz, dump, gsdfile, trajectory, writer): extended XYZ, LAMMPS dumps, GSD; round trips, a hand-written triclinic dump, faults."""

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from md.core.frame import Frame
from md.formats.common import TruncatedFrameWarning, guess_format, to_cube
from md.formats.dump import dump_box_bounds, read_lammps_dump
from md.formats.gsdfile import gsd_positions
from md.formats.trajectory import read_trajectory
from md.formats.writer import TrajectoryWriter, write_gsd, write_lammps_dump, write_xyz
from md.formats.xyz import iter_xyz, read_xyz, xyz_frame_text
from powdershear import ParameterError


def _frame(seed=0, N=30, L=6.0, delta=1.7, gdot=0.4, step=120, ids=None):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-L / 2, L / 2, (N, 3))
    vel = rng.normal(size=(N, 3))
    return Frame(pos, vel, L, shear_offset=delta, shear_rate=gdot, time=step * 0.005, step=step,
                 ids=ids)


def _same(a: Frame, b: Frame, tol=0.0):
    assert a.N == b.N
    assert a.box_length == b.box_length
    assert abs(a.shear_offset - b.shear_offset) <= tol * a.box_length
    assert np.abs(a.positions - b.positions).max() <= tol * a.box_length
    assert np.abs(a.velocities - b.velocities).max() <= tol * max(1.0, np.abs(a.velocities).max())
    assert a.step == b.step


# ---- round trips ---------------------------------------------------------------------------
def test_xyz_round_trip_is_exact(tmp_path):
    """wrap="none" writes the Frame's cube coordinates with Origin (-L/2)^3: exact."""
    frames = [_frame(0), _frame(1, delta=-2.9, step=240), _frame(2, delta=0.0, gdot=0.0)]
    p = write_xyz(tmp_path / "t.xyz", frames, wrap="none")
    back = read_xyz(p)
    assert len(back) == 3
    for a, b in zip(frames, back, strict=True):
        _same(a, b)
        assert b.shear_rate == a.shear_rate and b.time == a.time
    head = p.read_text().splitlines()[1]
    assert 'Lattice="6.0 0 0 0 6.0 0 0 1.7 6.0"' in head and 'Origin="-3.0 -3.0 -3.0"' in head
    assert "Properties=species:S:1:pos:R:3:velo:R:3:type_name:S:1" in head
    for key in ("Time=", "Step=120", "shear_offset=1.7", "shear_rate=0.4"):
        assert key in head


def test_xyz_default_layout(tmp_path):
    """The default: element Ar, the type's name in type_name, the cell's corner at the origin,
    every particle inside the tilted cell; read back within a rounding of L."""
    L, d = 6.0, -2.9
    f = _frame(15, N=200, L=L, delta=d, ids=np.arange(200))
    p = write_xyz(tmp_path / "t.xyz", f)
    lines = p.read_text().splitlines()
    assert 'Origin="0.0 0.0 0.0"' in lines[1]
    assert "Properties=species:S:1:pos:R:3:velo:R:3:id:I:1:type_name:S:1" in lines[1]
    rows = [ln.split() for ln in lines[2:]]
    assert {r[0] for r in rows} == {"Ar"} and {r[-1] for r in rows} == {"A"}
    xyz = np.array([r[1:4] for r in rows], float)
    lam_z = xyz[:, 2] / L
    lam_y = (xyz[:, 1] - d * lam_z) / L
    for lam in (xyz[:, 0] / L, lam_y, lam_z):
        assert np.all((lam >= 0) & (lam < 1))
    # the file position is the frame's + L/2, y moved by whole box lengths only
    shift = xyz - (f.positions + L / 2)
    assert np.abs(shift[:, [0, 2]]).max() <= 1e-15 * L
    assert np.abs(shift[:, 1] / L - np.round(shift[:, 1] / L)).max() <= 1e-15
    assert np.array_equal(np.array([r[4:7] for r in rows], float), f.velocities)
    _same(f, read_xyz(p)[0], tol=1e-15)


def test_xyz_origin_is_honoured(tmp_path):
    """A cell whose corner is elsewhere (or absent: ASE writes none, i.e. 0) reads the same."""
    L, d = 6.0, 1.1
    f = _frame(16, N=40, L=L, delta=d)
    text = xyz_frame_text(f, wrap="none").splitlines()
    for corner in (np.array([0.0, 0.0, 0.0]), np.array([2.5, -7.0, 1.0])):
        head = text[1].replace('Origin="-3.0 -3.0 -3.0"',
                               'Origin="{} {} {}"'.format(*corner) if corner.any() else "")
        rows = []
        for ln in text[2:]:
            t = ln.split()
            r = np.array(t[1:4], float) + corner + L / 2
            rows.append(" ".join([t[0], *map(repr, r.tolist()), *t[4:]]))
        p = tmp_path / "o.xyz"
        p.write_text("\n".join([text[0], head] + rows) + "\n")
        _same(f, read_xyz(p)[0], tol=1e-14)


@pytest.mark.parametrize("delta,gdot", [(0.0, 0.0), (1.7, 0.4), (-2.2, 0.4)])
def test_lammps_dump_round_trip(tmp_path, delta, gdot):
    f = _frame(4, delta=delta, gdot=gdot)
    p = write_lammps_dump(tmp_path / "t.dump", [f, f])
    text = p.read_text()
    assert ("BOX BOUNDS xy xz yz pp pp pp" in text) == (delta != 0 or gdot != 0)
    assert "ITEM: TIME\n" not in text and text.startswith("ITEM: TIMESTEP\n120\n")  # MDAnalysis
    back = read_lammps_dump(p, shear_rate=gdot)
    assert len(back) == 2
    _same(f, back[1], tol=1e-15)  # y moved into the cell and back: a rounding of L at most
    assert np.isnan(back[0].time)  # a dump holds steps; time = step * dt with dt given
    assert read_lammps_dump(p, shear_rate=gdot, dt=0.005)[0].time == f.time
    q = write_lammps_dump(tmp_path / "time.dump", f, time=True)  # LAMMPS's dump_modify time yes
    assert q.read_text().startswith(f"ITEM: TIME\n{f.time!r}\nITEM: TIMESTEP\n")
    assert read_lammps_dump(q, shear_rate=gdot)[0].time == f.time


def test_dump_positions_lie_in_the_sheared_cell(tmp_path):
    L, d = 6.0, 2.1
    f = _frame(5, L=L, delta=d)
    p = write_lammps_dump(tmp_path / "t.dump", f)
    lines = p.read_text().splitlines()
    i = lines.index("ITEM: ATOMS id type x y z vx vy vz")
    xyz = np.array([ln.split()[2:5] for ln in lines[i + 1:]], float)
    lam_z = (xyz[:, 2] + L / 2) / L
    lam_y = (xyz[:, 1] + L / 2 - d * lam_z) / L
    assert np.all((lam_y >= 0) & (lam_y < 1)) and np.all((lam_z >= 0) & (lam_z < 1))


def test_bounding_box_convention():
    # LAMMPS: ylo_bound = ylo + min(0, yz), yhi_bound = yhi + max(0, yz); x and z untouched
    assert dump_box_bounds(4.0, 1.5, True) == [(-2.0, 2.0, 0.0), (-2.0, 3.5, 0.0),
                                                  (-2.0, 2.0, 1.5)]
    assert dump_box_bounds(4.0, -1.5, True) == [(-2.0, 2.0, 0.0), (-3.5, 2.0, 0.0),
                                                   (-2.0, 2.0, -1.5)]
    assert dump_box_bounds(4.0, 0.0, False) == [(-2.0, 2.0)] * 3


# ---- a hand-written LAMMPS triclinic dump ---------------------------------------------------
HAND_DUMP = """\
ITEM: TIMESTEP
400
ITEM: NUMBER OF ATOMS
3
ITEM: BOX BOUNDS xy xz yz pp pp pp
0.0000000000000000e+00 1.0000000000000000e+01 0.0000000000000000e+00
-2.5000000000000000e+00 1.0000000000000000e+01 0.0000000000000000e+00
0.0000000000000000e+00 1.0000000000000000e+01 -2.5000000000000000e+00
ITEM: ATOMS id type x y z vx vy vz
3 1 1.0 -2.0 9.0 0.1 0.2 0.3
1 1 5.0 5.0 5.0 -1.0 0.5 0.0
2 1 9.5 3.0 10.25 0.0 0.7 -0.2
"""


def test_hand_written_triclinic_dump(tmp_path):
    # box: xlo=0, L=10, yz tilt -2.5 -> ylo_bound = 0 + min(0, -2.5) = -2.5, yhi_bound = 10;
    # atom 2 sits above zhi (LAMMPS leaves atoms outside between reneighbourings): folding it
    # through the Lees-Edwards boundary subtracts the tilt from y and gamma-dot L from vy.
    p = tmp_path / "hand.lammpstrj"
    p.write_text(HAND_DUMP)
    gdot = 0.2
    f = read_lammps_dump(p, shear_rate=gdot, dt=0.005)[0]
    assert f.box_length == 10.0 and f.shear_offset == -2.5 and f.step == 400
    assert f.time == pytest.approx(2.0)
    assert np.array_equal(f.ids, [1, 2, 3])  # sorted by id
    # shift of origin: -(lo + L/2) = -5 on every axis
    exp_pos = np.array([[0.0, 0.0, 0.0],
                        [4.5, (3.0 - 5.0) - (-2.5), 10.25 - 5.0 - 10.0],
                        [-4.0, -7.0 + 10.0, 4.0]])
    exp_vel = np.array([[-1.0, 0.5, 0.0], [0.0, 0.7 - gdot * 10.0, -0.2], [0.1, 0.2, 0.3]])
    assert np.allclose(f.positions, exp_pos, atol=1e-14)
    assert np.allclose(f.velocities, exp_vel, atol=1e-14)
    # the cube convention holds
    assert np.all(f.positions >= -5.0) and np.all(f.positions < 5.0)


def test_hand_written_orthogonal_dump_with_scaled_coordinates(tmp_path):
    p = tmp_path / "o.dump"
    p.write_text("ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp pp pp\n"
                 "-1 3\n-1 3\n-1 3\nITEM: ATOMS id type xs ys zs\n1 1 0.5 0.25 0.75\n"
                 "2 1 0 0 0.999\n")
    f = read_lammps_dump(p)[0]
    assert f.box_length == 4.0 and f.shear_offset == 0.0
    assert np.allclose(f.positions, [[0.0, -1.0, 1.0], [-2.0, -2.0, 1.996]])
    assert f.extra["velocities_missing"] and np.all(f.velocities == 0)
    assert np.isnan(f.time)


# ---- faults --------------------------------------------------------------------------------
def _line_of(msg):
    m = re.search(r":(\d+)'", msg)
    return int(m.group(1)) if m else None


@pytest.mark.parametrize("fmt,name", [("xyz", "t.xyz"), ("lammps-dump", "t.dump")])
def test_truncated_last_frame(tmp_path, fmt, name):
    frames = [_frame(6, N=10), _frame(7, N=10, step=121)]
    p = tmp_path / name
    with TrajectoryWriter(p) as w:
        for f in frames:
            w.write(f)
    full = p.read_bytes()
    one = len(full) // 2 + 5  # somewhere inside the second frame
    for cut in (one, len(full) - 7, len(full) - 1):
        p.write_bytes(full[:cut])
        n_lines = full[:cut].count(b"\n") + 1
        with pytest.raises(ParameterError) as e:
            read_trajectory(p)
        msg = str(e.value)
        assert str(p) in msg and "truncated" in msg
        assert _line_of(msg) is not None and 1 <= _line_of(msg) <= n_lines
        with pytest.warns(TruncatedFrameWarning):
            back = read_trajectory(p, drop_truncated=True, shear_rate=0.4)
        assert len(back) == 1
        _same(frames[0], back[0], tol=1e-15)


def test_appending_writer_cuts_a_torn_tail(tmp_path):
    p = tmp_path / "t.xyz"
    write_xyz(p, [_frame(8, N=5), _frame(9, N=5)])
    data = p.read_bytes()
    p.write_bytes(data[:-20])  # a crash inside the second frame
    with pytest.warns(TruncatedFrameWarning):
        w = TrajectoryWriter(p, append=True)
    w.write(_frame(10, N=5, step=7))
    w.close()
    back = read_xyz(p)
    assert [f.step for f in back] == [120, 7]


def test_malformed_lines_name_file_and_line(tmp_path):
    p = tmp_path / "bad.xyz"
    write_xyz(p, [_frame(11, N=4), _frame(12, N=4)])
    lines = p.read_text().splitlines(keepends=True)
    lines[8] = "Ar 0.1 zero 0.3 0 0 0 A\n"  # line 9: second frame's first atom
    p.write_text("".join(lines))
    it = iter_xyz(p)
    next(it)  # streaming: the first frame is read before the bad line is reached
    with pytest.raises(ParameterError) as e:
        next(it)
    assert f"{p}:9" in str(e.value)
    lines[8] = "Ar 0.1 0.2\n"
    p.write_text("".join(lines))
    with pytest.raises(ParameterError, match=r":9'.*8 columns"):
        read_xyz(p)
    q = tmp_path / "bad.dump"
    write_lammps_dump(q, _frame(13, N=3))
    text = q.read_text().replace("ITEM: NUMBER OF ATOMS\n3", "ITEM: NUMBER OF ATOMS\nthree")
    q.write_text(text)
    with pytest.raises(ParameterError, match=r"bad.dump:4'"):
        read_lammps_dump(q)
    with pytest.raises(ParameterError, match="existing"):
        read_xyz(tmp_path / "missing.xyz")
    r = tmp_path / "foreign.dump"
    r.write_text("hello\n")
    with pytest.raises(ParameterError, match=r"foreign.dump:1'"):
        read_lammps_dump(r)


def test_non_cubic_box_is_refused(tmp_path):
    p = tmp_path / "nc.xyz"
    p.write_text('1\nLattice="4 0 0 0 5 0 0 0 4" Properties=species:S:1:pos:R:3\nA 0 0 0\n')
    with pytest.raises(ParameterError, match="cubic Lees-Edwards"):
        read_xyz(p)


# ---- observer use, Lees-Edwards folding, GSD -----------------------------------------------
class _Sim:
    def __init__(self):
        self.k = 0

    def frame(self):
        self.k += 1
        return _frame(self.k, N=4, step=self.k)


def test_writer_as_observer(tmp_path):
    sim = _Sim()
    with TrajectoryWriter(tmp_path / "o.dump", every=2) as w:
        for _ in range(5):
            w(sim)
    assert w.frames_written == 3
    assert [f.step for f in read_lammps_dump(tmp_path / "o.dump", shear_rate=0.4)] == [1, 2, 3]


def test_to_cube_folds_through_the_lees_edwards_boundary():
    L, d, g = 5.0, 1.2, 0.3
    rng = np.random.default_rng(3)
    r = rng.uniform(-L / 2, L / 2, (50, 3))
    v = rng.normal(size=(50, 3))
    k = rng.integers(-2, 3, 50)
    m = rng.integers(-2, 3, (50, 2))
    img = r + np.column_stack([m[:, 0] * L, m[:, 1] * L + k * d, k * L])
    vimg = v.copy()
    vimg[:, 1] += k * g * L
    back, vback = to_cube(img, vimg, L, d, g)
    assert np.allclose(back, r, atol=1e-12) and np.allclose(vback, v, atol=1e-12)


def test_gsd_round_trip(tmp_path):
    f = _frame(14, ids=np.arange(1, 31))
    p = write_gsd(tmp_path / "t.gsd", [f, f])
    back = read_trajectory(p)
    assert len(back) == 2
    _same(f, back[1], tol=1e-6)  # the HOOMD schema stores single precision
    assert back[0].shear_rate == f.shear_rate and np.array_equal(back[0].ids, f.ids)
    data = p.read_bytes()
    for cut in (len(data) - 10, 100):  # a torn or foreign GSD file: a clear error, no traceback
        p.write_bytes(data[:cut])
        with pytest.raises(ParameterError, match="GSD file"):
            read_trajectory(p)


def test_gsd_positions_lie_in_hoomds_box_at_the_faces():
    """Particles on or a rounding away from every face (where float32 rounding pushes some
    out) are stored inside HOOMD's centred box; the file keeps them within float32 rounding."""
    L, d = 7.3, -2.9
    eps = np.array([0.0, 1e-16, 1e-9, -1e-16]) * L
    h = 0.5 * L
    pts = []
    for e in eps:
        for edge in (-h, h - 2e-16 * L):
            pts += [[edge + e, 0.1, 0.2], [0.3, edge + e, 0.1], [0.2, 0.4, edge + e]]
    pos = np.clip(np.array(pts), -h, np.nextafter(h, 0))
    f = Frame(pos, np.zeros_like(pos), L, shear_offset=d, shear_rate=0.3)
    r32, box = gsd_positions(f)
    Lb, t = box[0], box[5]
    x, y, z = (r32[:, k].astype(np.float64) for k in range(3))
    s = np.column_stack([(x + Lb / 2) / Lb, (y - t * z + Lb / 2) / Lb, (z + Lb / 2) / Lb])
    assert ((s >= 0) & (s < 1)).all()
    back, _ = to_cube(r32.astype(np.float64), np.zeros_like(pos), L, d, 0.3)
    # a particle on a face may come back as its periodic (Lees-Edwards) image
    dr = back - pos
    k = np.round(dr[:, 2] / L)
    dr[:, 2] -= k * L
    dr[:, 1] -= k * d
    dr[:, :2] -= L * np.round(dr[:, :2] / L)
    assert np.abs(dr).max() <= 1e-6 * L


# ---- files written by the earlier layout (tests/data/formats_v0) ---------------------------
OLD = Path(__file__).resolve().parent / "data" / "formats_v0"


def _old_frames():
    d = np.load(OLD / "frames.npz")
    return [Frame(d[f"pos{k}"], d[f"vel{k}"], float(d["L"]), shear_offset=float(d["offsets"][k]),
                  shear_rate=float(d["shear_rate"]), time=float(d["times"][k]), step=int(d["steps"][k]),
                  ids=np.arange(len(d[f"pos{k}"]))) for k in range(2)]


@pytest.mark.parametrize("name,tol", [("old.xyz", 0.0), ("old-cell.xyz", 1e-15), ("old.dump", 1e-15),
                                      ("old.gsd", 1e-6)])
def test_old_files_still_read(name, tol):
    """The earlier writers' files: xyz with species A in cube coordinates or the corner-origin
    cell with Origin (-L/2)^3, dumps with ITEM: TIME before ITEM: TIMESTEP, GSD with the
    corner-origin cell."""
    frames = _old_frames()
    head = (OLD / name).read_bytes()[:200]
    if name.endswith(".xyz"):
        assert b"\nA " in head and b'Origin="-3.0 -3.0 -3.0"' in head
    if name.endswith(".dump"):
        assert head.startswith(b"ITEM: TIME\n0.5\nITEM: TIMESTEP\n100\n")
    back = read_trajectory(OLD / name, shear_rate=frames[0].shear_rate)
    assert len(back) == 2
    for a, b in zip(frames, back, strict=True):
        _same(a, b, tol=tol)
        assert np.array_equal(a.ids, b.ids) and b.time == pytest.approx(a.time, rel=1e-15)


def test_old_gsd_was_outside_hoomds_box():
    """The earlier GSD writer used the corner-origin cell: the HOOMD box check (freud) fails
    on it, and passes on what the writer writes now."""
    import freud
    import gsd.hoomd

    with gsd.hoomd.open(str(OLD / "old.gsd"), mode="r") as t:
        inside = [freud.box.Box.from_box(g.configuration.box).contains(g.particles.position).all()
                  for g in t]
    assert inside == [True, False]  # frame 0: by chance all 12 in the overlap of both cells
    for f in _old_frames():
        r32, box = gsd_positions(f)
        assert freud.box.Box.from_box(box).contains(r32).all()


def test_unknown_format():
    with pytest.raises(ParameterError, match="format"):
        guess_format("x.pdb")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert guess_format("x.lammpstrj") == "lammps-dump"


def test_writer_killed_mid_run_leaves_complete_frames(tmp_path):
    """SIGKILL a process that appends frames: every frame on disk reads back complete, at most
    a torn last one is reported (or dropped on request), and appending resumes the file."""
    import os
    import signal
    import subprocess
    import sys
    import time

    p = tmp_path / "k.dump"
    code = (
        "import numpy as np, sys\n"
        "from md.core.frame import Frame\n"
        "from md.formats.writer import TrajectoryWriter\n"
        "rng = np.random.default_rng(0)\n"
        "w = TrajectoryWriter(sys.argv[1])\n"
        "k = 0\n"
        "while True:\n"
        "    w.write(Frame(rng.uniform(-5, 5, (3000, 3)), rng.normal(size=(3000, 3)), 10.0,"
        " shear_offset=1.0, shear_rate=0.1, step=k))\n"
        "    k += 1\n"
        "    print(k, flush=True)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(p)], stdout=subprocess.PIPE,
                            text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    for _ in range(3):
        proc.stdout.readline()  # three frames are on disk
    time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedFrameWarning)
        frames = read_lammps_dump(p, shear_rate=0.1, drop_truncated=True)
    assert len(frames) >= 3
    assert [f.step for f in frames] == list(range(len(frames)))
    assert all(f.N == 3000 for f in frames)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedFrameWarning)
        with TrajectoryWriter(p, append=True) as w:
            w.write(frames[0])
    again = read_lammps_dump(p, shear_rate=0.1)  # no torn frame left: reads strictly
    assert len(again) == len(frames) + 1
