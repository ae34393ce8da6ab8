"""md.engine: energy budget order, lists against rebuild-every-step, reproducibility, model
selection, blow-up detection, files and the ``md run`` command line."""

import copy
import json

import numba
import numpy as np
import pytest

from md.core import _kernels as K
from md.engine import BlowUpError, Simulation, block_average, simulate
from md.engine.observers import BlowUpGuard, CheckpointWriter
from md.scene import MDScene
from powdershear import ParameterError


def small_scene(**kw):
    base = dict(N=300, density=0.305, equilibration_time=1.0, dt=0.004, steps=100)
    base.update(kw)
    return MDScene(**base)


@pytest.fixture(scope="module")
def equilibrated():
    sim = Simulation(small_scene(), seed=3)
    sim.equilibrate()
    return sim


def _residuals(sim0, T, dts):
    out = []
    for dt in dts:
        s = copy.deepcopy(sim0)
        s.dt = dt
        s.run(int(round(T / dt)))
        b = s.energy_budget()
        out.append(b)
    return out


def test_energy_budget_closes_to_second_order(equilibrated):
    """Delta(K + U) - W + Q - C over 0.3 t0 under Lees-Edwards shear, halving dt: slope 2."""
    dts = np.array([0.004, 0.002, 0.001])
    b = _residuals(equilibrated, 0.3, dts)
    res = np.array([abs(x["residual"]) for x in b])
    assert all(x["work_jumps"] != 0.0 and x["work_forces"] != 0.0 and x["dissipation"] > 0
               for x in b)
    slope = np.polyfit(np.log(dts), np.log(res), 1)[0]
    assert 1.7 < slope < 2.3, (res, slope)
    # each term converges: the terms at dt and dt/2 differ far less than the terms themselves
    assert abs(b[-1]["work"] - b[-2]["work"]) < 1e-2 * abs(b[-1]["work"])


def test_energy_budget_walls_closes():
    """Walls (App. A): no force acts across them, the work is the reflections' jumps; the budget
    closes to 0.1% at dt = 0.002 (it is second order too, docs/md.md)."""
    for seed in (4, 5):
        sim = Simulation(small_scene(boundary="walls"), seed=seed)
        sim.equilibrate()
        (b,) = _residuals(sim, 0.3, [0.002])
        assert b["work_jumps"] != 0.0 and b["work_forces"] == 0.0
        assert b["relative_residual"] < 1e-3
        assert np.all(np.abs(sim.pos[:, 2]) <= sim.L / 2)


def test_lists_equal_rebuild_every_step(equilibrated):
    a = copy.deepcopy(equilibrated)
    b = copy.deepcopy(equilibrated)
    b.always_rebuild = True
    a.run(150)
    b.run(150)
    assert b.rebuilds >= 150 and a.rebuilds < 60
    fa, fb = a.frame(), b.frame()
    np.testing.assert_allclose(fa.positions, fb.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fa.velocities, fb.velocities, rtol=0, atol=1e-9)
    assert a.energy_budget()["work"] == pytest.approx(b.energy_budget()["work"], rel=1e-9)


def test_same_seed_same_trajectory_for_any_thread_count():
    sc = small_scene(equilibration_time=0.2)
    nmax = numba.config.NUMBA_NUM_THREADS
    ref = Simulation(sc, seed=9, threads=nmax).run(40).frame()
    again = Simulation(sc, seed=9, threads=nmax).run(40).frame()
    np.testing.assert_array_equal(ref.positions, again.positions)
    np.testing.assert_array_equal(ref.velocities, again.velocities)
    one = Simulation(sc, seed=9, threads=1).run(40).frame()
    np.testing.assert_array_equal(ref.positions, one.positions)  # bit for bit
    np.testing.assert_array_equal(ref.velocities, one.velocities)
    other = Simulation(sc, seed=10).run(40).frame()
    assert not np.allclose(ref.positions, other.positions)


def test_only_what_the_scene_needs():
    s0 = Simulation(small_scene(shear_rate=0.0, equilibration_time=0.2), seed=1).run(20)
    assert s0.model["boundary"] == "periodic" and s0.box.offset == 0.0
    assert s0.observables()["work"] == 0.0
    s1 = Simulation(small_scene(dissipation=0.0, equilibration_time=0.2), seed=1).run(20)
    assert not s1.model["dashpot_kernel"] and not s1.use_dashpot
    o = s1.observables()
    assert o["dissipation"] == 0.0 and o["Pdash_yz"] == 0.0 and o["work"] != 0.0
    s2 = Simulation(small_scene(equilibration_time=0.2), seed=1).run(20)
    assert s2.model["boundary"] == "lees-edwards" and s2.model["dashpot_kernel"]


def test_default_start_is_boundary_driven():
    """The paper's protocol (Sec. II B): after the WCA stage only the sheared boundary is
    switched on; no velocity profile is added. Fails if the default start changes."""
    assert MDScene().impose_profile is False and MDScene().start == "boundary-driven"
    for name in MDScene.PRESETS:
        assert MDScene.preset(name).start == "boundary-driven", name
    sim = Simulation(small_scene(equilibration_time=0.2), seed=2)
    assert sim.model["start"] == "boundary-driven"
    sim.equilibrate()
    # no imposed profile: the mean v_y does not grow with z at t = 0
    z, vy = sim.pos[:, 2], sim.vel[:, 1]
    slope = np.polyfit(z - z.mean(), vy, 1)[0]
    assert abs(slope) < 0.3 * sim.scene.shear_rate, slope


@pytest.mark.slow
def test_interface_scene_from_random_start_reaches_plate_gas():
    """The paper's protocol at N = 4000 (random placement, WCA 100 t0, boundary-driven onset):
    the interface scene (Table I (d)) is classified plate+gas within 50 t0 of shear (measured at
    N = 10^4 it is from t = 10 on; with the imposed profile it stays uniform to t = 80)."""
    from md.jobs.patterns import run_pattern

    r = run_pattern("interface", N=4000, time_units=50.0, frames=25, equilibration_time=100.0,
                    seed=0)
    assert r["start"] == "boundary-driven"
    assert "plate+gas" in r["labels"], r["history"]


def test_impose_profile_option():
    for flag in (True, False):
        sim = Simulation(small_scene(impose_profile=flag, equilibration_time=0.2), seed=2)
        sim.equilibrate()
        fr = sim.frame()
        z, vy = fr.positions[:, 2], fr.velocities[:, 1]
        slope, icpt = np.polyfit(z, vy, 1)
        expect = sim.gamma if flag else 0.0
        # standard error of a least-squares slope: sqrt(var(residuals) / sum (z - <z>)^2)
        resid = vy - (slope * z + icpt)
        se = np.sqrt(resid.var(ddof=2) / np.sum((z - z.mean()) ** 2))
        assert abs(slope - expect) < 5 * se


def test_blow_up_stops_and_keeps_last_checkpoint(tmp_path, equilibrated):
    sim = copy.deepcopy(equilibrated)
    ck = tmp_path / "ck.npz"
    sim.run(20, observers=[CheckpointWriter(10, ck)])
    sim.vel[0] = [0.0, 0.0, 500.0]
    with pytest.raises(BlowUpError) as e:
        sim.run(5)
    msg = str(e.value)
    assert "half the skin" in msg and str(ck) in msg and "\n" not in msg
    back = Simulation.from_checkpoint(ck)
    assert back.step == 20
    sim2 = copy.deepcopy(equilibrated)
    sim2.pos[3, 0] = np.nan
    with pytest.raises(BlowUpError, match="NaN"):
        sim2.run(3)
    sim3 = copy.deepcopy(equilibrated)
    sim3.vel *= 200.0  # an energy runaway (checked on the thermo schedule)
    with pytest.raises(BlowUpError, match="energy runaway"):
        BlowUpGuard(1)(sim3)


def test_bad_input_is_refused():
    with pytest.raises(ParameterError, match="minimum-image"):
        MDScene(N=80, density=0.305)
    with pytest.raises(ParameterError):
        MDScene(dt=0.5)
    with pytest.raises(ParameterError):
        MDScene.load("no-such-preset")
    with pytest.raises(ParameterError, match="density"):
        MDScene(density=2.0)


def test_block_average_standard_error():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, 10000)
    m, e = block_average(x)
    assert abs(m - 3.0) < 5 * 2.0 / 100 and e == pytest.approx(0.02, rel=0.5)


def test_simulate_writes_files(tmp_path):
    from md.formats.trajectory import read_trajectory

    sc = small_scene(equilibration_time=0.2)
    s = simulate(sc, 5, steps=40, out=tmp_path, thermo_every=10, trajectory_every=20,
                 checkpoint_every=20)
    for key in ("atom_steps_per_s", "neighbor_rebuilds", "energy_budget_residual"):
        assert np.isfinite(s[key])
    assert s["samples"] == 5
    head = (tmp_path / "thermo.csv").read_text().splitlines()
    cols = head[0].split(",")
    for c in ("temperature", "potential_energy", "P_yz", "Pkin_yz", "Pvir_yz", "Pdash_yz",
              "shear_stress", "work_forces", "work_jumps", "dissipation", "cutoff_term",
              "neighbor_rebuilds", "wall_seconds"):
        assert c in cols
    assert len(head) == 6
    th = np.load(tmp_path / "thermo.npz", allow_pickle=False)
    np.testing.assert_allclose(th["P_yz"], th["Pkin_yz"] + th["Pvir_yz"] + th["Pdash_yz"])
    frames = read_trajectory(tmp_path / "trajectory.xyz")
    assert len(frames) == 3 and frames[-1].step == 40
    last = frames[-1]
    assert last.shear_offset == pytest.approx(s["steps"] * sc.dt * sc.shear_rate * sc.box_length
                                              - sc.box_length * np.floor(
                                                  s["steps"] * sc.dt * sc.shear_rate + 0.5))
    fin = np.load(tmp_path / "final.npz", allow_pickle=False)
    np.testing.assert_allclose(fin["positions"], last.positions, atol=1e-6)
    back = Simulation.from_checkpoint(tmp_path / "checkpoint.npz")
    assert back.step == 40
    assert json.loads((tmp_path / "summary.json").read_text())["steps"] == 40


def test_cli_run(cli, tmp_path):
    r = cli("md", "run", "--scene", "interface", "--N", "300", "--steps", "40", "--set",
            "equilibration_time=0.2", "--thermo-every", "10", "--out", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for k in ("atom_steps_per_s", "neighbor_rebuilds", "energy_budget_residual"):
        assert k in d
    for k in ("temperature", "potential_energy_per_particle", "shear_stress"):
        assert set(d[k]) == {"mean", "sem"}
    assert d["meta"]["seed"] == 0 and d["meta"]["scene"]["N"] == 300
    assert (tmp_path / "result.json").exists() and d["checkpoint_path"].endswith("checkpoint.npz")
    assert d["model"]["start"] == "boundary-driven" and d["model"]["initial"] == "random"
    assert d["resumed_from_step"] is None


@pytest.mark.parametrize("args,word", [
    (["--scene", "nonsense"], "scene"),
    (["--set", "density=2"], "density"),
    (["--dt", "0.5"], "dt"),
    (["--N", "50"], "minimum-image"),
])
def test_cli_bad_input(cli, tmp_path, args, word):
    r = cli("md", "run", *args, "--out", str(tmp_path), "--steps", "1")
    assert r.returncode == 2
    assert word in r.stderr and "Traceback" not in r.stderr


def test_force_accumulators_have_no_stale_slots(equilibrated):
    sim = copy.deepcopy(equilibrated)
    sim.run(3)
    a = sim.acc.sum(axis=0)
    assert a[K.A_PAIRS] > 0 and a[K.A_DISS] >= 0


def test_cli_bench_small(cli, tmp_path):
    r = cli("md", "bench", "--N", "2000", "--steps", "20", "--sizes", "1000", "--size-steps", "10",
            "--equilibration-time", "0.1", "--skins", "0.3", "--no-lammps", "--out", str(tmp_path),
            "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["ours"]["atom_steps_per_s"] > 0 and d["ratio"] is None and "lammps" in d["lammps_note"]
    assert [c["N"] for c in d["size_curve"]] == [1000]
    for st in d["states"].values():  # the list build against the naive pair search, same frame
        lb = st["list_build"]
        assert lb["same_pairs"] and lb["method"] == "sphere" and lb["pairs"] > 0
        assert lb["seconds"] > 0 and lb["naive_seconds"] > 0
    assert (tmp_path / "bench.png").read_bytes()[:4] == b"\x89PNG"


def test_too_dense_to_place_is_a_parameter_error(monkeypatch):
    """The overlap removal gives up with a ParameterError naming the density (here forced by
    allowing only a handful of descent steps at the highest density a scene accepts)."""
    import md.engine.simulation as E

    monkeypatch.setattr(E, "_OVERLAP_MAX_ITER", 3)
    with pytest.raises(ParameterError, match="density") as e:
        Simulation(MDScene(N=500, density=1.2), seed=0)
    assert "smallest distance" in str(e.value)


@pytest.mark.parametrize("seed", [-1, 2**32, 2**63 - 1])
def test_engine_and_plans_take_the_clis_seed_range(seed):
    # the engine, the run plan and the sweep refuse what the CLIs refuse: seeds in [0, 2^32 - 1]
    from md.engine.driver import RunPlan
    from md.jobs.sweep_grid import SweepGrid

    with pytest.raises(ParameterError, match=r"'seed"):
        Simulation(small_scene(), seed=seed)
    with pytest.raises(ParameterError, match=r"'seed"):
        RunPlan(small_scene(), seed=seed)
    with pytest.raises(ParameterError, match=r"'seeds'"):
        SweepGrid(densities=(0.3,), shear_rates=(0.1,), dissipations=(1.0,), seeds=(seed,))
