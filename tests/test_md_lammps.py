"""md.formats.lammps: the exported deck, and our MD against LAMMPS from the same start.

The cross-check is a chain, each link tested to round-off or within statistical error:

1. LAMMPS running the deck == a NumPy brute-force integrator of LAMMPS's scheme (velocity
   Verlet, dashpot at the half-step velocity, Lees-Edwards images with the velocity offset;
   with run_lammps's exact start and with the exported deck's clock shift),
   positions and velocities to ~1e-10, and its thermo columns == our definitions of T, U/N
   and the pressure-tensor parts evaluated on that state. This pins the deck: dpd/ext/tstat at
   T = 0 with exponent 0 and cutoff sigma is the paper's dashpot, lj/cut is not shifted, the
   ghost velocities carry gamma-dot L.
2. Our engine == a NumPy integrator of its scheme (dashpot at the predicted velocity).
3. The two schemes converge to the same trajectory: their difference at a fixed time falls as
   dt^1 (LAMMPS's half-step velocity is a first-order error in the velocity-dependent force;
   fix mvv/dpd, which would remove it, refuses ``fix deform ... remap v``).
   Without the dashpot both are plain velocity Verlet with the same Lees-Edwards offset at
   every step: engine == LAMMPS to ~1e-9, with and without shear.
4. After the deterministic transient the trajectories decorrelate (chaos); the means of T,
   U/N and the shear stress over a window, paired by start state over independent starts
   (seeds), agree within 5 standard errors of the paired differences.
"""

import dataclasses
import math

import numpy as np
import pytest

from md.core.box import wrap_offset
from md.core.frame import Frame
from md.formats import lammps as ml
from md.formats import lammps_input as mli
from md.formats.common import to_cube
from md.formats.dump import read_lammps_dump
from md.formats.writer import write_xyz
from md.scene import MDScene
from powdershear import ParameterError

HAVE_LAMMPS = ml.lammps_available()
needs_lammps = pytest.mark.skipif(not HAVE_LAMMPS, reason="the optional lammps wheel is missing")
try:
    from md.engine import Simulation  # noqa: F401

    HAVE_ENGINE = True
except ImportError:  # pragma: no cover
    HAVE_ENGINE = False
needs_engine = pytest.mark.skipif(not HAVE_ENGINE, reason="md.engine not available")


# ---- a NumPy brute-force reference ---------------------------------------------------------
def ref_forces(x, v, L, delta, gdot, zeta, rc=3.0):
    """Forces, U and pair virials (LJ, dashpot) with Lees-Edwards minimum images, O(N^2)."""
    dr = x[:, None, :] - x[None, :, :]
    dv = v[:, None, :] - v[None, :, :]
    k = np.round(dr[..., 2] / L)
    dr[..., 2] -= k * L
    dr[..., 1] -= k * delta
    dv[..., 1] -= k * gdot * L
    for a in (0, 1):
        dr[..., a] -= L * np.round(dr[..., a] / L)
    r2 = (dr**2).sum(-1)
    np.fill_diagonal(r2, np.inf)
    inv2 = 1.0 / r2
    inv6 = inv2**3
    inside = r2 < rc * rc
    lj = np.where(inside, 24.0 * inv6 * (2.0 * inv6 - 1.0) * inv2, 0.0)
    U = 0.5 * np.where(inside, 4.0 * inv6 * (inv6 - 1.0), 0.0).sum()
    dash = np.where(r2 < 1.0, -zeta * (dv * dr).sum(-1) * inv2, 0.0)
    F = ((lj + dash)[..., None] * dr).sum(1)
    vir_lj = 0.5 * (lj * dr[..., 1] * dr[..., 2]).sum()
    vir_d = 0.5 * (dash * dr[..., 1] * dr[..., 2]).sum()
    return F, U, vir_lj, vir_d


def ref_run(frame, L, gdot, zeta, dt, steps, scheme):
    """'lammps': fix nve, dashpot at v(t + dt/2), step n at delta(t_n) (run_lammps's exact
    start); 'deck': the same with the exported deck's clock (step 1 sees the start offset);
    'engine': dashpot at the predicted v(t + dt/2) + dt/2 F(t), step n at delta(t_n).
    Returns x, v and the last step's observables."""
    x, v = frame.positions.copy(), frame.velocities.copy()
    d0 = frame.shear_offset
    F, U, *_ = ref_forces(x, v, L, d0, gdot, zeta)
    for n in range(1, steps + 1):
        vh = v + 0.5 * dt * F
        x = x + dt * vh
        if scheme == "deck":
            d, vf = d0 + gdot * L * dt * (n if n > 1 else 0), vh
        elif scheme == "lammps":
            d, vf = d0 + gdot * L * dt * n, vh
        else:
            d, vf = d0 + gdot * L * dt * n, vh + 0.5 * dt * F
        F, U, vlj, vd = ref_forces(x, vf, L, d, gdot, zeta)
        v = vh + 0.5 * dt * F
    N, V = len(x), L**3
    u = v.copy()
    u[:, 1] -= gdot * x[:, 2]
    obs = {"temperature": (u**2).sum() / (3 * N), "potential_energy_per_particle": U / N,
           "P_yz_kinetic": (u[:, 1] * u[:, 2]).sum() / V, "P_yz_lj": vlj / V,
           "P_yz_dashpot": vd / V}
    obs["shear_stress"] = -(obs["P_yz_kinetic"] + obs["P_yz_lj"] + obs["P_yz_dashpot"])
    return x, v, obs


def _start(scene, seed=0):
    """A start Frame: LAMMPS's own placement and a short WCA equilibration (no engine needed)."""
    sc = dataclasses.replace(scene, equilibration_time=1.0)
    return ml.run_lammps(sc, None, steps=0, threads=1, seed=seed).frame


SMALL = MDScene.preset("interface").replace(N=200, equilibration_time=2.0)


# ---- the deck as text (no LAMMPS needed) ---------------------------------------------------
def test_deck_maps_the_model_onto_lammps_styles():
    sc = MDScene.preset("interface")
    deck = mli.lammps_deck(sc, seed=7, data_file="start.data", steps=2000)
    for line in ("units           lj", "atom_style      atomic", "comm_modify     vel yes",
                 "read_data       start.data", "timestep        0.005",
                 "fix             integrate all nve", "pair_modify     shift no tail no",
                 "fix             shear all deform 1 yz erate ${gdot} remap v flip yes",
                 "pair_coeff      * * lj/cut 1.0 1.0 3.0",
                 "pair_coeff      * * dpd/ext/tstat ${zeta} 0.0 0.0 0.0 1.0",
                 "run             2000 start 0"):
        assert line in deck.splitlines(), line
    assert "pair_style      hybrid/overlay lj/cut 3.0 dpd/ext/tstat 0.0 0.0 1.0 " in deck
    assert f"variable        gdot equal {sc.shear_rate!r}" in deck
    assert f"variable        zeta equal {sc.dissipation!r}" in deck
    # only what the scene needs: no dashpot at zeta = 0, no deformation at gamma-dot = 0
    plain = mli.lammps_deck(sc.replace(dissipation=0.0, shear_rate=0.0), data_file="s.data")
    assert "dpd/ext/tstat" not in plain and "deform" not in plain and "start 0" not in plain
    # the self-contained deck does the set-up of Sec. II B
    own = mli.lammps_deck(sc, seed=1)
    assert "create_atoms    1 random 10000" in own and "fix             bath all langevin" in own
    assert f"run             {round(sc.equilibration_time / sc.dt)}" in own
    # the paper's start is boundary-driven: no velocity ramp unless the profile is asked for
    assert "velocity        all ramp vy" not in own
    assert "velocity        all ramp vy" in mli.lammps_deck(sc.replace(impose_profile=True), seed=1)


def test_deck_refuses_what_it_cannot_express():
    with pytest.raises(ParameterError, match="boundary"):
        mli.lammps_deck(MDScene.preset("interface").replace(boundary="walls"))
    with pytest.raises(ParameterError, match="seed"):
        mli.lammps_deck(MDScene.preset("interface"), seed=-1)


def test_data_file_layout(tmp_path):
    rng = np.random.default_rng(0)
    L = 7.0
    f = Frame(rng.uniform(-L / 2, L / 2, (5, 3)), rng.normal(size=(5, 3)), L,
                 shear_offset=-1.25, shear_rate=0.3)
    text = mli.write_lammps_data(f, tmp_path / "s.data").read_text().splitlines()
    assert "5 atoms" in text and "0.0 0.0 -1.25 xy xz yz" in text
    assert "-3.5 3.5 zlo zhi" in text
    i = text.index("Atoms # atomic") + 2
    rows = np.array([r.split() for r in text[i:i + 5]], float)
    assert np.array_equal(rows[:, 0], np.arange(1, 6))
    # y moved into the cell by multiples of L only; x, z unchanged
    assert np.array_equal(rows[:, 2], f.positions[:, 0]) and np.array_equal(rows[:, 4], f.positions[:, 2])
    k = (rows[:, 3] - f.positions[:, 1]) / L
    assert np.allclose(k, np.round(k), atol=1e-12)


# ---- LAMMPS against the NumPy reference of its scheme -------------------------------------
@needs_lammps
@pytest.mark.parametrize("exact_start", [True, False])
def test_lammps_deck_equals_reference_integrator(exact_start):
    sc = SMALL
    f0 = dataclasses.replace(_start(sc), shear_offset=0.7, time=0.0, step=0)
    L, steps = sc.box_length, 30
    r = ml.run_lammps(sc, f0, steps=steps, threads=1, thermo_every=steps, exact_start=exact_start)
    x, v, obs = ref_run(f0, L, sc.shear_rate, sc.dissipation, sc.dt, steps,
                        "lammps" if exact_start else "deck")
    x, v = to_cube(x, v, L, f0.shear_offset + sc.shear_rate * L * sc.dt * steps, sc.shear_rate)
    assert np.abs(r.frame.positions - x).max() < 1e-10 * L
    assert np.abs(r.frame.velocities - v).max() < 1e-9
    assert r.frame.step == steps and r.frame.time == pytest.approx(steps * sc.dt)
    d_exp = wrap_offset(0.7 + sc.shear_rate * L * sc.dt * steps, L)
    assert r.frame.shear_offset == pytest.approx(d_exp, abs=1e-12)
    assert r.thermo["shear_offset"][-1] == pytest.approx(d_exp, abs=1e-12)
    assert list(r.thermo["step"]) == [0, steps]
    for k, val in obs.items():
        assert r.thermo[k][-1] == pytest.approx(val, rel=1e-8, abs=1e-11), k
    u0 = f0.peculiar_velocities()  # the first row is the start state itself
    assert r.thermo["temperature"][0] == pytest.approx((u0**2).sum() / (3 * f0.N), rel=1e-12)
    assert r.thermo["shear_offset"][0] == pytest.approx(0.7, abs=1e-14)


@needs_lammps
def test_reading_a_real_lammps_triclinic_dump(tmp_path):
    """LAMMPS's own dump of the sheared run (bounding-box rows, atoms in the tilted cell) reads
    back as the start frame (first dump, written at set-up) and as the final state."""
    sc = SMALL
    f0 = dataclasses.replace(_start(sc), shear_offset=-1.9, time=0.0, step=0)
    steps, L = 20, sc.box_length
    r = ml.run_lammps(sc, f0, steps=steps, threads=1, thermo_every=steps, dump_every=10,
                      workdir=tmp_path, keep=True, exact_start=False)  # the deck as exported
    frames = read_lammps_dump(tmp_path / "traj.lammpstrj", shear_rate=sc.shear_rate)
    assert [f.step for f in frames] == [1, 11, 21]  # the deck's clock runs one step ahead
    text = (tmp_path / "traj.lammpstrj").read_text()
    assert "ITEM: BOX BOUNDS xy xz yz pp pp pp" in text and "ITEM: TIME" in text
    first, last = frames[0], frames[-1]
    assert first.shear_offset == pytest.approx(-1.9, abs=1e-14)
    assert np.abs(first.positions - f0.positions).max() < 1e-12 * L
    assert np.array_equal(first.velocities, f0.velocities)
    # after a step, LAMMPS's box is one step ahead of its atoms (fix deform acts at the end)
    assert last.shear_offset == pytest.approx(
        wrap_offset(r.frame.shear_offset + sc.shear_rate * L * sc.dt, L), abs=1e-12)
    inner = np.abs(r.frame.positions[:, 2]) < L / 2 - 0.5  # no folding through z involved
    assert inner.sum() > 0.5 * sc.N
    assert np.abs(last.positions[inner] - r.frame.positions[inner]).max() < 1e-12 * L
    assert np.abs(last.velocities[inner] - r.frame.velocities[inner]).max() < 1e-12


@needs_lammps
def test_dashpot_pair_force_two_atoms(tmp_path):
    """Two atoms approaching head-on inside sigma: the LAMMPS force is exactly LJ + dashpot."""
    sc = MDScene.preset("interface").replace(N=2, density=2 / 8.0**3, shear_rate=0.0,
                                              dissipation=1.5, skin=0.3)
    L = sc.box_length
    pos = np.array([[0.0, 0.0, -0.45], [0.1, 0.05, 0.45]])
    vel = np.array([[0.0, 0.1, 0.8], [0.0, -0.1, -0.8]])
    f0 = Frame(pos, vel, L)
    r = ml.run_lammps(sc, f0, steps=1, threads=1, thermo_every=1)
    x, v, _ = ref_run(f0, L, 0.0, 1.5, sc.dt, 1, "lammps")
    assert np.abs(r.frame.velocities - v).max() < 1e-12
    # and the dashpot really acted: without it the result differs
    x0, v0, _ = ref_run(f0, L, 0.0, 0.0, sc.dt, 1, "lammps")
    assert np.abs(v0 - v).max() > 1e-4


@needs_lammps
def test_temp_deform_uses_the_lower_face(tmp_path):
    """Why the deck computes its own temperature: LAMMPS's compute temp/deform subtracts
    gamma-dot (z - zlo) e_y (h_ratelo = 0 for a pure tilt), not our centred profile."""
    sc = SMALL
    f0 = _start(sc)
    mli.write_lammps_data(f0, tmp_path / "s.data", triclinic=True)
    deck = mli.lammps_deck(sc, 0, data_file=str(tmp_path / "s.data"), steps=0, thermo_every=1)
    deck = deck.replace("thermo_style    custom ",
                        "compute         tdef all temp/deform\nthermo_style    custom c_tdef ")
    lmp = ml.import_lammps().lammps(cmdargs=["-screen", "none", "-log", str(tmp_path / "log")])
    lmp.commands_string(deck)
    lmp.close()
    run = ml.parse_log((tmp_path / "log").read_text())[-1]
    cols = [c.lower() for c in run["columns"]]
    t_def, t_pec = run["data"][0, cols.index("c_tdef")], run["data"][0, cols.index("v_t_pec")]
    u = f0.peculiar_velocities()
    assert t_pec == pytest.approx((u**2).sum() / (3 * f0.N), rel=1e-12)
    w = u.copy()
    w[:, 1] -= sc.shear_rate * f0.box_length / 2  # streaming measured from z = zlo = -L/2
    assert t_def == pytest.approx((w**2).sum() / (3 * f0.N - 3), rel=1e-12)
    assert t_def > 2 * t_pec


# ---- engine links --------------------------------------------------------------------------
def _engine_start(scene, seed):
    from md.engine import Simulation

    sim = Simulation(scene, seed=seed).equilibrate()
    return sim, sim.frame()


@needs_engine
def test_engine_equals_reference_of_its_scheme():
    sc = SMALL
    sim, f0 = _engine_start(sc, 3)
    steps = 30
    sim.run(steps)
    x, v, _ = ref_run(f0, sc.box_length, sc.shear_rate, sc.dissipation, sc.dt, steps, "engine")
    x, v = to_cube(x, v, sc.box_length, sim.frame().shear_offset, sc.shear_rate)
    f1 = sim.frame()
    assert np.abs(f1.positions - x).max() < 1e-10 * sc.box_length
    assert np.abs(f1.velocities - v).max() < 1e-9


def test_schemes_converge_to_each_other_at_first_order():
    """Engine's and LAMMPS's schemes from one start: their difference at t = 0.01 falls as dt^1.

    Eight dimers at r = 0.93 sigma (inside the dashpot range for the whole window, so the
    discontinuous Theta(sigma - r) is never crossed), one of them straddling the Lees-Edwards
    boundary. LAMMPS's fix nve feeds the dashpot the half-step velocity, an O(dt) error in the
    velocity-dependent force, so the difference is first order (the engine's own order is
    tested with the engine).
    """
    rng = np.random.default_rng(1)
    L = 9.0
    c = np.array(np.meshgrid([-L / 4, L / 4], [-L / 4, L / 4], [0.0, L / 2],
                             indexing="ij")).reshape(3, -1).T
    u = rng.normal(size=(8, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    pos = np.concatenate([c + 0.465 * u, c - 0.465 * u])
    pos, _ = to_cube(pos, pos, L, 0.4, 0.0)
    f0 = Frame(pos, rng.normal(0, 0.3, (16, 3)), L, shear_offset=0.4)
    gdot, zeta, T = 10**-0.2, 10**0.2, 0.01
    err = []
    for dt in (0.00025, 0.000125, 0.0000625, 0.00003125):
        steps = round(T / dt)
        xa, va, _ = ref_run(f0, L, gdot, zeta, dt, steps, "lammps")
        _, vb, _ = ref_run(f0, L, gdot, zeta, dt, steps, "engine")
        err.append(np.abs(va - vb).max())
    dr = xa[:8] - xa[8:]
    k = np.round(dr[:, 2] / L)
    dr[:, 2] -= k * L
    dr[:, 1] -= k * (0.4 + gdot * L * T)  # Lees-Edwards image at the final time
    dr[:, :2] -= L * np.round(dr[:, :2] / L)
    r = np.linalg.norm(dr, axis=1)
    assert np.all(r < 1.0)  # the premise: every dimer stayed inside sigma
    orders = np.log2(np.array(err[:-1]) / np.array(err[1:]))
    assert np.all(orders > 0.85) and np.all(orders < 1.2), (err, orders)


@needs_lammps
@needs_engine
def test_engine_equals_lammps_without_dashpot_and_shear():
    sc = SMALL.replace(shear_rate=0.0, dissipation=0.0)
    sim, f0 = _engine_start(sc, 4)
    steps = 40
    sim.run(steps)
    r = ml.run_lammps(sc, f0, steps=steps, threads=1, thermo_every=steps)
    f1 = sim.frame()
    assert np.array_equal(r.frame.ids, f1.ids)
    assert np.abs(r.frame.positions - f1.positions).max() < 1e-9 * sc.box_length
    assert np.abs(r.frame.velocities - f1.velocities).max() < 1e-8
    o = sim.observables()
    assert r.thermo["potential_energy_per_particle"][-1] == pytest.approx(
        o["potential_energy_per_particle"], rel=1e-9)
    assert r.thermo["temperature"][-1] == pytest.approx(o["temperature"], rel=1e-9)
    assert r.thermo["shear_stress"][-1] == pytest.approx(o["shear_stress"], rel=1e-6, abs=1e-10)


@needs_lammps
@needs_engine
def test_engine_equals_lammps_under_shear_without_dashpot():
    """Lees-Edwards with LJ only: both codes are velocity Verlet with the same offset delta(t_n)
    at step n (run_lammps's exact start), so they agree to round-off (chaos amplifies it)."""
    sc = SMALL.replace(dissipation=0.0)
    sim, f0 = _engine_start(sc, 6)
    steps = 40
    sim.run(steps)
    r = ml.run_lammps(sc, f0, steps=steps, threads=1, thermo_every=steps)
    f1 = sim.frame()
    assert r.frame.shear_offset == pytest.approx(f1.shear_offset, abs=1e-12)
    assert np.abs(r.frame.positions - f1.positions).max() < 1e-9 * sc.box_length
    assert np.abs(r.frame.velocities - f1.velocities).max() < 1e-8
    o = sim.observables()
    for k in ("temperature", "potential_energy_per_particle", "shear_stress"):
        assert r.thermo[k][-1] == pytest.approx(o[k], rel=1e-7, abs=1e-10), k


KEYS = ("temperature", "potential_energy_per_particle", "shear_stress")


class _Recorder:
    def __init__(self, every):
        self.every, self.rows = every, []

    def __call__(self, sim):
        self.rows.append(sim.observables())


def paired_differences(scene, seeds, steps, every, window_start):
    """For each seed: engine start -> engine run and LAMMPS run; window means of KEYS.
    Returns {key: array of (engine - LAMMPS) window means}."""
    diffs = {k: [] for k in KEYS}
    for seed in seeds:
        sim, f0 = _engine_start(scene, seed)
        obs = _Recorder(every)
        sim.run(steps, observers=[obs])
        rows = obs.rows
        r = ml.run_lammps(scene, f0, steps=steps, threads=1, thermo_every=every)
        assert list(r.thermo["step"][1:]) == [o["step"] for o in rows]
        for k in KEYS:
            a = np.array([o[k] for o in rows])
            b = r.thermo[k][1:]
            w = slice(window_start // every, None)
            diffs[k].append(a[w].mean() - b[w].mean())
    return {k: np.array(v) for k, v in diffs.items()}


def _assert_within_5_se(diffs):
    for k, d in diffs.items():
        se = d.std(ddof=1) / math.sqrt(len(d))
        assert abs(d.mean()) < 5 * se, f"{k}: mean difference {d.mean():.4g} +- {se:.3g}"


@needs_lammps
@needs_engine
def test_averages_agree_with_lammps_from_the_same_starts():
    # 12 seeds: the standard error of 4 paired differences (3 dof) is itself too uncertain for a
    # 5-sigma test (4 seeds gave -0.0023 +- 0.0003 in the shear stress, 12 seeds -0.0009 +- 0.0013).
    # The two codes differ at O(dt): LAMMPS's dashpot (pair dpd/ext/tstat with fix nve) sees the
    # half-step velocity, ours the predicted full-step one (docs/lammps.md)
    sc = MDScene.preset("interface").replace(N=250, equilibration_time=1.0)
    _assert_within_5_se(paired_differences(sc, seeds=range(12), steps=300, every=10,
                                           window_start=100))


@pytest.mark.slow
@needs_lammps
@needs_engine
def test_averages_agree_with_lammps_long():
    sc = MDScene.preset("interface").replace(N=1000, equilibration_time=10.0)
    _assert_within_5_se(paired_differences(sc, seeds=range(8), steps=2000, every=10,
                                           window_start=400))


@pytest.mark.slow
@needs_lammps
def test_lammps_bench_reports_the_fastest_skin():
    sc = MDScene.preset("interface").replace(N=500)
    res = ml.lammps_bench(sc, steps=200, threads=1, skin=(0.5, 1.0), equilibration_time=1.0)
    assert len(res["rows"]) == 2 and res["skin"] in (0.5, 1.0)
    assert res["atom_steps_per_s"] == max(r["atom_steps_per_s"] for r in res["rows"])
    assert res["neighbor_builds"] > 0


# ---- CLI -----------------------------------------------------------------------------------
def test_export_lammps_cli(cli, tmp_path):
    out = tmp_path / "deck"
    p = cli("md", "export-lammps", "--scene", "interface", "--N", "400", "--seed", "3",
            "--steps", "20", "--set", "equilibration_time=0.5", "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    import json

    res = json.loads(p.stdout)
    assert (out / "deck.in").exists() and res["deck"].endswith("deck.in")
    deck = (out / "deck.in").read_text()
    assert "create_atoms    1 random 400" in deck and "run             20 start 0" in deck
    assert res["meta"]["seed"] == 3 and res["meta"]["scene"]["N"] == 400
    if HAVE_LAMMPS:  # the exported deck runs as it is, from its folder
        r = ml.run_lammps(out / "deck.in", threads=1)
        assert r.frame.N == 400 and r.frame.step == 21  # LAMMPS's clock: sheared steps + 1
        assert r.frame.box_length == pytest.approx(MDScene.preset("interface").replace(N=400).box_length)
        assert len(r.thermo["temperature"]) == 2 and np.all(np.isfinite(r.thermo["shear_stress"]))
        # after WCA at T = 1, measured against the affine profile that the boundary-driven start
        # does not impose: the peculiar temperature adds m <(gamma-dot z)^2> / 3 = (gamma-dot L)^2 / 36
        sc = MDScene.preset("interface").replace(N=400)
        extra = (sc.shear_rate * sc.box_length) ** 2 / 36.0
        assert r.thermo["temperature"][0] == pytest.approx(1.0 + extra, abs=0.3)
    bad = cli("md", "export-lammps", "--scene", "interface", "--set", "boundary=walls",
              "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and "boundary" in bad.stderr and "Traceback" not in bad.stderr


def test_export_lammps_from_a_trajectory(cli, tmp_path):
    sc = MDScene.preset("interface").replace(N=125)
    rng = np.random.default_rng(2)
    L = sc.box_length
    f = Frame(rng.uniform(-L / 2, L / 2, (125, 3)), rng.normal(size=(125, 3)), L,
                 shear_offset=1.0, shear_rate=sc.shear_rate, time=3.0, step=600)
    write_xyz(tmp_path / "t.xyz", [f, f])
    out = tmp_path / "deck"
    p = cli("md", "export-lammps", "--scene", "interface", "--N", "125", "--from",
            str(tmp_path / "t.xyz"), "--out", str(out))
    assert p.returncode == 0, p.stderr
    data = (out / "start.data").read_text()
    assert "0.0 0.0 1.0 xy xz yz" in data and "125 atoms" in data
    assert "read_data       start.data" in (out / "deck.in").read_text()
    p = cli("md", "export-lammps", "--scene", "interface", "--N", "200", "--from",
            str(tmp_path / "t.xyz"), "--out", str(out))
    assert p.returncode == 2 and "N" in p.stderr


@needs_engine
def test_export_lammps_with_our_start(cli, tmp_path):
    out = tmp_path / "deck"
    p = cli("md", "export-lammps", "--scene", "interface", "--N", "150", "--seed", "2",
            "--start", "engine", "--set", "equilibration_time=0.2", "--steps", "10",
            "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    data = (out / "start.data").read_text()
    assert "150 atoms" in data and "0.0 0.0 0.0 xy xz yz" in data  # offset 0 at the switch
    assert "read_data       start.data" in (out / "deck.in").read_text()
    if HAVE_LAMMPS:
        r = ml.run_lammps(out / "deck.in", threads=1)
        assert r.frame.N == 150 and np.all(np.isfinite(r.thermo["temperature"]))
