"""langevin physics: exact g = 0 law, weak order of the splitting against the exact discrete
chain, energy balance, stationarity, small-g response, positions, and (slow) the kramers FEM.

Tolerances are 5 standard errors computed by the run (batch means / independent chunks), or
p-value thresholds stated in each test.
"""

import math

import numpy as np
import pytest
from scipy import integrate as sint
from scipy import special, stats

from langevin.chain import stationary_chain_moments
from langevin.ensemble import Save, integrate
from langevin.estimators import histogram_fit
from langevin.spatial import SpatialTracerScene, integrate_spatial

P_MIN = 1e-4  # goodness-of-fit threshold (Hotelling T^2 across chunks): fails 1 in 10^4


def _close(res, name, exact, k=5.0):
    m, se = res.moments[name], res.moments[name + "_stderr"]
    assert abs(m - exact) < k * se, f"{name}: {m} +- {se} vs {exact}"


@pytest.fixture(scope="module")
def free_run():
    """Strang splitting at g = nu = 0, dt = 0.1 (its bias of <q^2> is 4.6e-3, from the exact
    chain, i.e. < 0.3 standard errors of this run)."""
    return integrate({"g": 0.0, "nu": 0.0}, "strang", tracers=10000, steps=2000, dt=0.1, seed=11,
                     burn_in=50, save=Save(bins=60, q_max=12.0), chunks=256)


def test_exact_moments_at_g0(free_run):
    r = free_run
    for name, exact in (("mean_abs_q", 2.0), ("mean_q2", 6.0), ("mean_qy_qz", 0.0),
                        ("mean_qy2", 3.0), ("mean_qz2", 3.0), ("mean_qy4", 45.0),
                        ("mean_qz4", 45.0), ("mean_q4", 120.0), ("mean_qy", 0.0),
                        ("mean_q2_cv", 6.0)):
        _close(r, name, exact)
    eb = r.energy_balance
    assert abs(eb["residual"]) < 5 * eb["stderr"]
    assert r.stationary and r.steady_state_exists
    assert 0.5 < r.autocorrelation_times["mean_q2"] < 50  # sanity: tau units, not steps


def test_histogram_matches_the_exact_discrete_chain(free_run):
    """At dt = 0.1 the splitting's density near the cusp q = 0 is biased at O(dt) per bin
    (+0.011 in the first bin of width 0.2, from the exact chain), much more than its moments
    are; the sampled radial histogram must match the discrete chain's law (p > 1e-4)."""
    h = free_run.marginal("r")
    e = h.bin_edges[0]
    ch = stationary_chain_moments(0.1, "strang", k=2, cdf_at=e)
    cdf = ch["cdf"].copy()
    cdf[0] = 0.0  # the atom at q = 0 is counted in the first bin
    fit = histogram_fit(h, np.diff(cdf) / np.diff(e))
    assert fit["bins"] > 12 and fit["p_value"] > P_MIN, fit
    cont = histogram_fit(h, np.diff(special.gammainc(2.0, e)) / np.diff(e))
    assert cont["p_value"] < P_MIN  # this run resolves the O(dt) distortion of the density


@pytest.fixture(scope="module")
def fine_run():
    """dt = 0.01: the chain's per-bin density bias is < 3e-4, below a third of the errors."""
    return integrate({"g": 0.0, "nu": 0.0}, "strang", tracers=10000, steps=4000, dt=0.01,
                     seed=12, burn_in=100, save=Save(bins=60, q_max=12.0), chunks=128)


def test_exact_density_at_g0(fine_run):
    r = fine_run
    # KS of the final |q| of the independent tracers against the Gamma(2, 1) law of q e^{-q}
    rad = np.hypot(r.final_q[:, 0], r.final_q[:, 1])
    assert stats.kstest(rad, lambda x: special.gammainc(2.0, x)).pvalue > P_MIN
    # radial histogram (time and ensemble averaged) against q e^{-q}, errors across chunks
    h = r.marginal("r")
    e = h.bin_edges[0]
    fit = histogram_fit(h, np.diff(special.gammainc(2.0, e)) / np.diff(e))
    assert fit["bins"] > 10 and fit["p_value"] > P_MIN, fit
    # marginal P(q_y) = |q_y| K1(|q_y|) / pi, bin-averaged by Gauss-Legendre
    ey = r.marginal("y").bin_edges[0]

    def pmarg(x):
        a = np.abs(x)
        return np.where(a > 0, a * special.k1(np.maximum(a, 1e-300)), 1.0) / math.pi

    gx, gw = np.polynomial.legendre.leggauss(8)
    lo, hi = ey[:-1], ey[1:]
    pts = 0.5 * (hi - lo)[:, None] * gx + 0.5 * (hi + lo)[:, None]
    expected = (pmarg(pts) * gw).sum(axis=1) / 2.0
    for axis in ("y", "z"):
        fit = histogram_fit(r.marginal(axis), expected)
        assert fit["bins"] > 10 and fit["p_value"] > P_MIN, (axis, fit)
    # 2D histogram against exp(-|q|)/(2 pi), bin-averaged with 8 x 8 Gauss points
    Y = pts[:, None, :, None]
    Z = pts[None, :, None, :]
    f = np.exp(-np.sqrt(Y**2 + Z**2)) / (2 * math.pi)
    exp2 = (f * gw[None, None, :, None] * gw[None, None, None, :]).sum(axis=(2, 3)) / 4.0
    fit = histogram_fit(r.hist2d, exp2)
    assert fit["bins"] > 12 and fit["p_value"] > P_MIN, fit


def test_euler_maruyama_mean_abs_q_is_2_plus_half_dt():
    dt = 0.2
    r = integrate({"g": 0.0}, "em", tracers=10000, steps=1000, dt=dt, seed=5, burn_in=100)
    _close(r, "mean_abs_q", 2.0 + dt / 2)
    assert abs(r.moments["mean_abs_q"] - 2.0) > 10 * r.moments["mean_abs_q_stderr"]


@pytest.mark.parametrize("scheme", ["strang", "lie", "em"])
def test_kernel_samples_the_exact_discrete_chain(scheme):
    """The Monte Carlo stationary moments at dt = 0.4 agree with the exact stationary law of
    the same discrete chain (langevin.chain), and for the splitting the estimator resolves its
    bias against the continuum value 6 (more than 5 standard errors away)."""
    dt = 0.4
    ch = stationary_chain_moments(dt, scheme, k=2)
    r = integrate({"g": 0.0}, scheme, tracers=20000, steps=1000, dt=dt, seed=21, burn_in=25)
    for name in ("mean_abs_q", "mean_q2", "mean_q4"):
        _close(r, name, ch[name])
    # control variate: E = E[q^2] - beta E[|q| - 2] for the chain
    beta = r.statistics["mean_q2_cv"]["beta"]
    _close(r, "mean_q2_cv", ch["mean_q2"] - beta * (ch["mean_abs_q"] - 2.0))
    if scheme == "strang":
        m, se = r.moments["mean_q2_cv"], r.moments["mean_q2_cv_stderr"]
        assert abs(m - 6.0) > 5 * se


def test_weak_order_of_the_splitting_bias():
    """Bias of the stationary <q^2> from the exact chain (no sampling noise, grid error <1e-5).

    ExactSplitting (Strang) is weak order 2 for a smooth drift; the jump of the friction at
    q = 0 lowers the local order to 1.55 (dt 0.8 -> 0.4) and 1.66 (0.4 -> 0.2), approaching 2
    slowly (1.72 at 0.2 -> 0.1, docs/langevin.md). Lie is order 1; Euler-Maruyama's <|q|> bias
    is exactly dt/2.
    """
    dts = (0.8, 0.4, 0.2)
    strang = [stationary_chain_moments(h, "strang", k=2) for h in dts]
    lie = [stationary_chain_moments(h, "lie", k=2) for h in dts]
    bs = [c["mean_q2"] - 6.0 for c in strang]
    bl = [c["mean_q2"] - 6.0 for c in lie]
    orders = [math.log2(bs[i] / bs[i + 1]) for i in range(2)]
    assert all(1.45 < p < 2.05 for p in orders), orders
    assert orders[1] > orders[0]  # the order grows towards 2 as dt -> 0
    lorders = [math.log2(bl[i] / bl[i + 1]) for i in range(2)]
    assert all(0.85 < p < 1.15 for p in lorders), lorders
    em = stationary_chain_moments(0.4, "em", k=2)
    assert em["mean_abs_q"] == pytest.approx(2.2, abs=1e-5)
    # the target: relative bias of <q^2> at dt = 0.1 below 1e-3 (extrapolated along the
    # measured order from dt = 0.2, conservative because the order still grows)
    b01 = bs[2] / 2 ** orders[1]
    assert b01 / 6.0 < 1e-3


def test_energy_balance_with_shear_and_drag():
    r = integrate({"g": 1.0, "nu": 0.5}, "strang", tracers=5000, steps=1000, dt=0.05, seed=3)
    eb = r.energy_balance
    assert abs(eb["residual"]) < 5 * eb["stderr"], eb
    assert r.stationary and r.steady_state_exists
    # the balance is not trivially satisfied term by term: the shear term carries weight
    assert abs(r.moments["mean_qy_qz"]) > 10 * r.moments["mean_qy_qz_stderr"]


def test_not_stationary_without_drag_at_g1():
    r = integrate({"g": 1.0, "nu": 0.0}, "strang", tracers=2000, steps=400, dt=0.1, seed=4,
                  warn=False)
    assert r.stationary is False and r.steady_state_exists is False
    assert r.drift["no_drift_seen"] is False and r.drift["max_abs_z"] > 5
    assert r.drift["mean_q2"]["second_half"] > r.drift["mean_q2"]["first_half"]
    assert r.tail["q0.99"]["end"] > r.tail["q0.99"]["mid"]


def test_small_g_linear_response_without_drag():
    """f = f0 - (g / 8 pi) q^2 e^{-q} sin 2 phi + O(g^2) (first order in g, derived in
    docs/langevin.md) gives <q_y q_z> = -7.5 g + O(g^3); at g = 0.02 the O(g^3) term and the
    slow escape of the tail over tau = 200 are far below the statistical error."""
    g = 0.02
    r = integrate({"g": g, "nu": 0.0}, "strang", tracers=20000, steps=2000, dt=0.1, seed=8,
                  warn=False)
    _close(r, "mean_qy_qz", -7.5 * g)
    assert abs(r.moments["mean_qy_qz"]) > 5 * r.moments["mean_qy_qz_stderr"]
    assert r.stationary is False  # the model has no steady state at nu = 0, g != 0


def test_g0_with_drag_radial_moments():
    """At g = 0, nu > 0 the density is exp(-|q| - nu q^2 / 2)/Z: moments by 1D quadrature."""
    nu = 0.3
    w = lambda r, n: r ** (n + 1) * np.exp(-r - nu * r * r / 2)
    Z = sint.quad(w, 0, np.inf, args=(0,))[0]
    exact = {n: sint.quad(w, 0, np.inf, args=(n,))[0] / Z for n in (1, 2, 4)}
    r = integrate({"g": 0.0, "nu": nu}, "strang", tracers=10000, steps=1000, dt=0.05, seed=9)
    _close(r, "mean_abs_q", exact[1])
    _close(r, "mean_q2", exact[2])
    _close(r, "mean_q4", exact[4])
    _close(r, "mean_qy4", exact[4] * 3 / 8)  # <cos^4> = 3/8


# ---- positions -------------------------------------------------------------------------------
def test_spatial_uniform_scene_reduces_to_the_momentum_model():
    sc = SpatialTracerScene.preset("uniform")
    kappa = sc.friction_force / sc.diffusion
    tau_unit = 1.0 / (sc.diffusion * kappa**2)
    res = integrate_spatial(sc, tracers=4000, steps=2000, dt=0.1 * tau_unit, seed=2)
    cnt = {s: res.sides[s]["time_fraction"] for s in res.sides}
    assert abs(sum(cnt.values()) - 1) < 1e-12
    for key, exact in (("mean_abs_p", 2 / kappa), ("mean_p2", 6 / kappa**2)):
        m = sum(res.sides[s][key] * cnt[s] for s in res.sides if cnt[s] > 0)
        # conservative: combine the per-side errors linearly
        se = sum(res.sides[s][key + "_stderr"] * cnt[s] for s in res.sides if cnt[s] > 0)
        assert abs(m - exact) < 5 * se, (key, m, se, exact)


def test_spatial_free_flight_is_exact():
    """Without friction, noise or drag the step is the exact ballistic-shear motion:
    z(t) = z0 + p_z t/m, y(t) = y0 + p_y t/m + gamma-dot (z0 t + p_z t^2 / (2 m))."""
    from langevin import _kernels
    from langevin.schemes import linear_flow

    gd, m, dt, n = 0.7, 2.0, 0.05, 40
    lin = linear_flow(dt, gd, 0.0, diffusion=1.0)
    lin[2:] = 0.0  # no noise
    py, pz = np.array([0.3]), np.array([-0.4])
    y, z = np.array([0.0]), np.array([1.5])
    rng = np.zeros((1, 2), dtype=np.uint64)
    _kernels.seed_streams(1, 0, rng)
    _kernels.run_spatial(py, pz, y, z, rng, np.array([0, 1]), dt, gd, m, 0.0, 0.0, 0.0, 1.0, 1.0,
                         0.0, lin, lin, 0, n, -10.0, 10.0, np.zeros((1, 2, 7)),
                         np.zeros(1, dtype=np.int64), np.zeros((1, 4), dtype=np.int64))
    t = n * dt
    # the momentum shear term -gamma-dot p_z e_y acts too: p_y(t) = p_y0 - gamma-dot p_z t
    pz0, py0, z0 = -0.4, 0.3, 1.5
    assert pz[0] == pytest.approx(pz0, abs=1e-14)
    assert py[0] == pytest.approx(py0 - gd * pz0 * t, abs=1e-12)
    assert z[0] == pytest.approx(z0 + pz0 * t / m, abs=1e-12)
    # y: integral of p_y(s)/m + gd z(s) = py0 t/m - gd pz0 t^2/(2m) + gd (z0 t + pz0 t^2/(2m))
    y_exact = py0 * t / m - gd * pz0 * t**2 / (2 * m) + gd * (z0 * t + pz0 * t**2 / (2 * m))
    assert y[0] == pytest.approx(y_exact, abs=1e-12)


def test_spatial_interface_crossing_is_followed():
    sc = SpatialTracerScene.preset("interface-crossing")
    res = integrate_spatial(sc, tracers=2000, steps=2000, dt=0.002, seed=3)
    assert res.crossings_per_tracer > 5 * res.crossings_per_tracer_stderr > 0
    f = [res.sides[s]["time_fraction"] for s in ("dense", "gas")]
    assert abs(sum(f) - 1) < 1e-12 and min(f) > 0
    assert res.z_bin_counts.sum() > 0 and "Coulomb friction" in res.model
