"""langevin: kernels against NumPy references, random streams, estimators, reproducibility, CLI."""

import json
import math

import numba
import numpy as np
import pytest
from scipy import stats
from scipy.integrate import simpson
from scipy.linalg import expm

from langevin import _kernels
from langevin.ensemble import Save, integrate
from langevin.estimators import batch_statistics, drift_evidence
from langevin.schemes import EulerMaruyama, ExactSplitting, LieSplitting, get_scheme, linear_flow
from powdershear import ParameterError

MASK = (1 << 64) - 1


# ---- random streams -----------------------------------------------------------------------
def _splitmix(x):
    z = (x + 0x9E3779B97F4A7C15) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def _rotl(x, k):
    return ((x << k) | (x >> (64 - k))) & MASK


def _xoroshiro_pp(s0, s1, n):
    out = []
    for _ in range(n):
        out.append((_rotl((s0 + s1) & MASK, 17) + s0) & MASK)
        s1 ^= s0
        s0, s1 = _rotl(s0, 49) ^ s1 ^ ((s1 << 21) & MASK), _rotl(s1, 28)
    return out


def test_streams_match_pure_python_reference():
    seed, first = 12345, 7
    st = np.empty((3, 2), dtype=np.uint64)
    _kernels.seed_streams(seed, first, st)
    base = _splitmix(seed)
    for k in range(3):
        key = base ^ _splitmix(((first + k) * 0x9E3779B97F4A7C15) & MASK)
        s0 = _splitmix(key)
        s1 = _splitmix(s0)
        assert (int(st[k, 0]), int(st[k, 1])) == (s0, s1)
        got = _kernels.draw_u64(st[k:k + 1].copy(), 20)
        assert [int(v) for v in got] == _xoroshiro_pp(s0, s1, 20)


def test_ziggurat_normals_are_standard_normal():
    st = np.empty((1, 2), dtype=np.uint64)
    _kernels.seed_streams(2024, 0, st)
    x = _kernels.draw_normals(st, 1_000_000).ravel()
    assert stats.kstest(x, "norm").pvalue > 1e-4
    n = x.size
    for m, exact in ((1, 0.0), (2, 1.0), (4, 3.0)):  # 5 sigma of the sample moment
        sd = math.sqrt({1: 1.0, 2: 2.0, 4: 96.0}[m] / n)
        assert abs(np.mean(x**m) - exact) < 5 * sd
    # tail beyond the base layer (r = 3.4426) and the wedge region 2 < |x| < 3
    for lo, hi in ((3.442619855899, np.inf), (2.0, 3.0)):
        p = 2 * (stats.norm.sf(lo) - stats.norm.sf(hi))
        cnt = np.sum((np.abs(x) > lo) & (np.abs(x) < hi))
        assert abs(cnt - n * p) < 5 * math.sqrt(n * p * (1 - p))
    # pairs are uncorrelated
    y = _kernels.draw_normals(st, 200_000)
    assert abs(np.corrcoef(y[:, 0], y[:, 1])[0, 1]) < 5 / math.sqrt(2e5)


def test_box_muller_reference_normals():
    st = np.empty((1, 2), dtype=np.uint64)
    _kernels.seed_streams(5, 0, st)
    x = _kernels.draw_normals_box_muller(st, 200_000).ravel()
    assert stats.kstest(x, "norm").pvalue > 1e-4


# ---- sub-flows and steps ---------------------------------------------------------------------
@pytest.mark.parametrize("g,nu", [(0.0, 0.0), (0.7, 0.0), (0.7, 0.3), (-1.3, 2.0)])
def test_linear_flow_is_the_exact_gaussian_step(g, nu):
    h = 0.37
    A = np.array([[-nu, -g], [0.0, -nu]])
    E = expm(A * h)
    s = np.linspace(0, h, 201)
    integrand = np.array([expm(A * u) @ expm(A * u).T for u in s])
    Sigma = 2 * simpson(integrand, x=s, axis=0)
    lin = linear_flow(h, g, nu)
    assert np.allclose([[lin[0], lin[1]], [0, lin[0]]], E, rtol=1e-12, atol=1e-14)
    C = np.array([[lin[2], lin[3]], [0.0, lin[4]]])
    assert np.allclose(C @ C.T, Sigma, rtol=1e-9, atol=1e-12)


def _ref_step(code, q, x, h, g, nu, lin):
    """Plain NumPy reference of one step from the measurement point."""
    def fric(v, s):
        r = np.hypot(*v)
        return v * max(r - s, 0.0) / r if r > 0 else v * 0.0

    def linear(v):
        E = np.array([[lin[0], lin[1]], [0.0, lin[0]]])
        C = np.array([[lin[2], lin[3]], [0.0, lin[4]]])
        return E @ v + C @ x

    if code == 0:
        r = np.hypot(*q)
        b = -q / r if r > 0 else np.zeros(2)
        b = b - nu * q - np.array([g * q[1], 0.0])
        return q + b * h + math.sqrt(2 * h) * x
    if code == 1:
        return fric(linear(fric(q, h / 2)), h / 2)
    return fric(linear(q), h)


@pytest.mark.parametrize("scheme", [EulerMaruyama(), ExactSplitting(), LieSplitting()])
def test_kernel_trajectories_match_numpy_reference(scheme):
    n, steps, h, g, nu, seed = 5, 64, 0.3, 0.4, 0.25, 99
    q0 = np.array([[0.1, -0.05], [2.0, 1.0], [0.0, 0.0], [-3.0, 0.5], [0.2, 0.1]])
    res = integrate({"g": g, "nu": nu}, scheme, tracers=n, steps=steps, dt=h, seed=seed,
                    burn_in=0, q0=q0, warn=False, save=Save(batches=32), chunks=2)
    st = np.empty((n, 2), dtype=np.uint64)
    _kernels.seed_streams(seed, 0, st)
    lin = linear_flow(h, g, nu)
    mean_abs = 0.0
    for i in range(n):
        xs = _kernels.draw_normals(st[i:i + 1].copy(), steps)
        q = q0[i].copy()
        for k in range(steps):
            q = _ref_step(scheme.code, q, xs[k], h, g, nu, lin)
            mean_abs += np.hypot(*q)
        assert np.allclose(res.final_q[i], q, rtol=1e-10, atol=1e-12)
    assert res.moments["mean_abs_q"] == pytest.approx(mean_abs / (n * steps), rel=1e-10)
    # the single-step reference kernel agrees with the NumPy reference too
    xs = np.array([0.3, -1.1])
    got = _kernels.step_reference_point(scheme.code, 0.4, -0.2, xs[0], xs[1], h, g, nu, lin)
    assert np.allclose(got, _ref_step(scheme.code, np.array([0.4, -0.2]), xs, h, g, nu, lin))


def test_friction_flow_sticks_at_zero():
    assert _kernels.step_reference_point(2, 0.05, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0,
                                         np.array([1.0, 0.0, 0.0, 0.0, 0.0])) == (0.0, 0.0)


def test_scheme_objects_declare_weak_order():
    assert get_scheme("em").weak_order == 1 and get_scheme("strang").weak_order == 2
    assert get_scheme(LieSplitting).name == "LieSplitting"
    with pytest.raises(ParameterError):
        get_scheme("rk4")


# ---- reproducibility ------------------------------------------------------------------------
def test_same_seed_same_numbers_whatever_the_thread_count():
    old = numba.get_num_threads()
    out = []
    try:
        for nt in (1, 2):
            numba.set_num_threads(nt)
            r = integrate({"g": 0.3, "nu": 0.2}, "strang", tracers=3001, steps=128, dt=0.1,
                          seed=7, warn=False)
            out.append(r)
    finally:
        numba.set_num_threads(old)
    a, b = out
    assert np.array_equal(a.final_q, b.final_q)
    assert a.moments == b.moments
    for k in a.histograms:
        assert np.array_equal(a.histograms[k].bin_counts, b.histograms[k].bin_counts)
    c = integrate({"g": 0.3, "nu": 0.2}, "strang", tracers=3001, steps=128, dt=0.1, seed=8,
                  warn=False)
    assert not np.array_equal(a.final_q, c.final_q)


# ---- estimators -----------------------------------------------------------------------------
def test_batch_means_standard_error_of_ar1_series():
    """AR(1) x_t = rho x_{t-1} + sqrt(1 - rho^2) e_t: the z-scores of 300 independent
    replicate means with the estimated standard errors must have unit variance (5 sigma of the
    sample variance: sqrt(2/300) = 0.08), and tau_int = dt (1 + rho) / (2 (1 - rho))."""
    rng = np.random.default_rng(1)
    rho, C, B, L, dt = 0.8, 16, 32, 64, 0.5
    T = B * L
    zs, taus = [], []
    for _ in range(300):
        e = rng.standard_normal((C, T))
        x = np.empty((C, T))
        x[:, 0] = rng.standard_normal(C)
        for t in range(1, T):
            x[:, t] = rho * x[:, t - 1] + math.sqrt(1 - rho * rho) * e[:, t]
        cells = x.reshape(C, B, L).sum(axis=2)
        s = batch_statistics(cells, np.ones(C), L, dt, one_sample_var=1.0)
        zs.append(s["mean"] / s["stderr"])
        taus.append(s["tau_int"])
    assert abs(np.var(zs) - 1) < 5 * math.sqrt(2 / 300) + 0.05  # + the max() of two estimates
    tau_exact = dt * (1 + rho) / (2 * (1 - rho))
    assert abs(np.mean(taus) - tau_exact) < 5 * np.std(taus) / math.sqrt(300) + 0.05 * tau_exact


def test_drift_evidence_sees_a_trend_and_not_noise():
    rng = np.random.default_rng(3)
    C, B = 64, 32
    noise = rng.standard_normal((C, B))
    assert abs(drift_evidence(noise, np.ones(C))["z"]) < 5
    trend = noise + np.linspace(0, 2, B)[None, :]
    assert drift_evidence(trend, np.ones(C))["z"] > 5


# ---- validation and CLI ---------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(dt=0.0), dict(dt=-1.0), dict(dt=float("nan")),
                                dict(tracers=0), dict(steps=1), dict(seed=-1)])
def test_bad_input_raises_parameter_error(kw):
    args = dict(tracers=10, steps=10, dt=0.1, seed=0)
    args.update(kw)
    with pytest.raises(ParameterError):
        integrate({"g": 0.0}, "strang", warn=False, **args)
    with pytest.raises(ParameterError):
        integrate({"g": 0.0, "nu": -1.0}, "strang", tracers=10, steps=10, warn=False)


def test_large_step_warns_and_says_why():
    with pytest.warns(UserWarning, match="friction kick"):
        r = integrate({"g": 0.0}, "strang", tracers=50, steps=10, dt=0.8)
    assert any("noise kick" in w for w in r.warnings)
    r = integrate({"g": 0.0}, "strang", tracers=50, steps=10, dt=0.4, warn=False)
    assert not any("friction kick" in w for w in r.warnings)


def test_cli_run_json(cli):
    p = cli("langevin", "run", "--g", "0.2", "--nu", "0.5", "--dt", "0.1", "--tracers", "500",
            "--steps", "200", "--seed", "3", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["scheme"] == "ExactSplitting" and isinstance(d["stationary"], bool)
    assert d["tracer_steps_per_s"] > 0
    for k in ("mean_abs_q", "mean_q2", "mean_qy_qz"):
        assert math.isfinite(d["moments"][k]) and d["moments"][k + "_stderr"] > 0
    assert d["meta"]["seed"] == 3


def test_cli_bad_input_and_warning(cli):
    for args in (["--dt", "0"], ["--dt", "nan"], ["--tracers", "0"], ["--nu", "-1"]):
        p = cli("langevin", "run", *args, "--json")
        assert p.returncode == 2 and "Traceback" not in p.stderr and "parameter" in p.stderr
    p = cli("langevin", "run", "--dt", "0.9", "--tracers", "100", "--steps", "20", "--json")
    assert p.returncode == 0
    d = json.loads(p.stdout)
    assert "friction kick" in p.stderr and any("friction kick" in w for w in d["warnings"])


@pytest.mark.slow
def test_bench_quick_writes_table_and_png(cli, tmp_path):
    p = cli("langevin", "bench", "--quick", "--out", str(tmp_path), "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert (tmp_path / "langevin_bench.png").stat().st_size > 1000
    names = {r["scheme"] for r in d["rows"]}
    assert names == {"EulerMaruyama", "LieSplitting", "ExactSplitting"}
    assert any("baseline" in k for k in d["speed_tracer_steps_per_s"])


def test_init_exponential_draws_the_free_law():
    n = 200_000
    st = np.empty((n, 2), dtype=np.uint64)
    _kernels.seed_streams(4, 0, st)
    qy, qz = np.empty(n), np.empty(n)
    _kernels.init_exponential(qy, qz, st)
    r = np.hypot(qy, qz)
    from scipy import special

    assert stats.kstest(r, lambda x: special.gammainc(2.0, x)).pvalue > 1e-4
    assert stats.kstest(np.arctan2(qz, qy), "uniform", args=(-np.pi, 2 * np.pi)).pvalue > 1e-4


def test_spatial_kernel_matches_numpy_reference():
    """run_spatial with friction and drag per side, a D(z) profile, shear and noise, against a plain
    NumPy transcription of X(h/2) M(h) X(h/2) fed with the same normals."""
    n, steps, dt = 3, 50, 0.02
    gd, m, f_d, f_g, z0, d_d, d_g, w = 0.6, 1.5, 2.0, 0.3, 0.1, 1.2, 0.5, 0.7
    lin = linear_flow(dt, gd, 0.0, diffusion=1.0)
    lin_gas = linear_flow(dt, gd, 0.4, diffusion=1.0)
    py0, pz0 = np.array([0.5, -0.2, 0.0]), np.array([0.3, 0.9, -1.0])
    y0, z0s = np.zeros(n), np.array([-0.5, 0.2, 0.05])
    st = np.empty((n, 2), dtype=np.uint64)
    _kernels.seed_streams(17, 0, st)
    ref_states = st.copy()
    py, pz, y, z = py0.copy(), pz0.copy(), y0.copy(), z0s.copy()
    _kernels.run_spatial(py, pz, y, z, st, np.array([0, 2, 3]), dt, gd, m, f_d, f_g, z0, d_d,
                         d_g, w, lin, lin_gas, 0, steps, -5.0, 5.0, np.zeros((2, 2, 7)),
                         np.zeros(2, dtype=np.int64), np.zeros((2, 10), dtype=np.int64))

    def fric(v, s):
        r = np.hypot(*v)
        return v * max(r - s, 0.0) / r if r > 0 else v * 0.0

    def EC(li):
        return (np.array([[li[0], li[1]], [0.0, li[0]]]), np.array([[li[2], li[3]], [0.0, li[4]]]))

    for i in range(n):
        xs = _kernels.draw_normals(ref_states[i:i + 1].copy(), steps)
        p = np.array([py0[i], pz0[i]])
        yy, zz = y0[i], z0s[i]
        for k in range(steps):
            s = dt / 2
            yy += p[0] / m * s + gd * (zz * s + p[1] / m * s * s / 2)
            zz += p[1] / m * s
            fr = f_d if zz < z0 else f_g
            E, C = EC(lin if zz < z0 else lin_gas)
            dz = d_g + (d_d - d_g) * 0.5 * (1 - np.tanh((zz - z0) / w))
            p = fric(E @ fric(p, fr * s) + math.sqrt(dz) * (C @ xs[k]), fr * s)
            yy += p[0] / m * s + gd * (zz * s + p[1] / m * s * s / 2)
            zz += p[1] / m * s
        assert np.allclose([py[i], pz[i], y[i], z[i]], [p[0], p[1], yy, zz], rtol=1e-10,
                           atol=1e-12)


def test_cli_spatial_json(cli):
    p = cli("langevin", "spatial", "--scene", "interface-crossing", "--tracers", "300", "--steps",
            "500", "--seed", "2", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert "positions" in d["model"] and d["meta"]["scene"]["kind"] == "tracer-spatial"
    fr = d["sides"]["dense"]["time_fraction"] + d["sides"]["gas"]["time_fraction"]
    assert abs(fr - 1) < 1e-12 and sum(d["z_bin_counts"]) > 0


def test_cli_reports_not_stationary_at_g1_without_drag(cli):
    p = cli("langevin", "run", "--g", "1", "--dt", "0.1", "--tracers", "2000", "--steps", "400",
            "--seed", "1", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["stationary"] is False and d["drift"]["max_abs_z"] > 5
    assert "no steady state" in p.stderr
