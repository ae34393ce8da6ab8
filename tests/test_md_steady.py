"""The steady-window rule and the block covariance, on synthetic series with known answers."""

import math

import numpy as np
import pytest

from md.analysis.covariance import block_covariance, blocks_of_runs, chi2
from md.analysis.steady import (
    SteadyRule,
    detect_equilibration,
    statistical_inefficiency,
    steady_window,
    trend_t,
)
from powdershear import ParameterError


def ar1(rng, T, phi, sigma=1.0, shape=()):
    """Stationary AR(1): x_t = phi x_{t-1} + e_t, var(e) = sigma^2 (1 - phi^2) so var(x) = sigma^2."""
    e = rng.standard_normal((T, *shape)) * sigma * math.sqrt(1 - phi * phi)
    x = np.empty_like(e)
    x[0] = rng.standard_normal(shape) * sigma
    for t in range(1, T):
        x[t] = phi * x[t - 1] + e[t]
    return x


def test_statistical_inefficiency_predicts_the_spread_of_means():
    # AR(1): g = (1 + phi) / (1 - phi) = 4; the variance of the mean is g var / T
    rng = np.random.default_rng(1)
    phi, T, R = 0.6, 2000, 200
    means, pred, gs = [], [], []
    for _ in range(R):
        x = ar1(rng, T, phi)
        g = statistical_inefficiency(x)
        gs.append(g)
        means.append(x.mean())
        pred.append(g * x.var() / T)
    gs = np.array(gs)
    exact = (1 + phi) / (1 - phi)
    assert abs(gs.mean() - exact) < 5 * gs.std(ddof=1) / math.sqrt(R) + 0.05 * exact
    ratio = np.var(means, ddof=1) / np.mean(pred)
    assert abs(ratio - 1) < 5 * math.sqrt(2 / (R - 1))


def test_constant_and_white_series():
    assert statistical_inefficiency(np.ones(50)) == 1.0
    rng = np.random.default_rng(2)
    g = [statistical_inefficiency(rng.standard_normal(4000)) for _ in range(20)]
    assert abs(np.mean(g) - 1.0) < 0.1


def test_detected_start_removes_the_transient():
    rng = np.random.default_rng(3)
    T, tau = 600, 40.0
    t = np.arange(T)
    hits_detected, hits_naive = 0, 0
    R = 40
    for _ in range(R):
        x = 10.0 * np.exp(-t / tau) + ar1(rng, T, 0.5)
        s, g, n = detect_equilibration(x)
        err = math.sqrt(g / (T - s))  # var(x) = 1
        hits_detected += abs(x[s:].mean()) < 3 * err
        hits_naive += abs(x.mean()) < 3 * math.sqrt(3.0 / T)  # g of the noise alone: 3
        assert n > 0 and s < T - 8
    # after the detected start the mean is unbiased (>= 90 % within 3 sigma); from 0 it is not
    assert hits_detected >= 0.9 * R
    assert hits_naive <= 0.5 * R


def test_trend_test_passes_stationary_and_fails_drift():
    rng = np.random.default_rng(4)
    R, T = 100, 800
    fails = 0
    for _ in range(R):
        x = ar1(rng, T, 0.5)
        _, _, tt = trend_t(np.arange(T), x, 8)
        fails += abs(tt) >= 3
    # Student t with 6 dof: P(|t| >= 3) = 0.024; 10 of 100 lies 5 sigma above the mean 2.4
    assert fails <= 10
    drift = ar1(rng, T, 0.5) + np.linspace(0, 2.0, T)
    assert abs(trend_t(np.arange(T), drift, 8)[2]) > 3


def test_slowly_correlated_stationary_series_keeps_a_long_window():
    # a stationary series correlated over 40 samples (15 correlation times in all): the
    # inefficiency of a short tail is biased low, so an unrestricted search puts the start in
    # the second half for 26 of these 60 series; the rule searches the first half only and
    # keeps a steady window of at least half the series
    rng = np.random.default_rng(9)
    T, phi = 600, math.exp(-1 / 40)
    t = np.arange(T, dtype=float)
    ws = [steady_window(t, {"x": ar1(rng, T, phi)}) for _ in range(60)]
    assert sum(w.steady and w.end - w.start >= T / 2 for w in ws) >= 50


def test_window_starts_after_the_latest_series_and_names_it():
    rng = np.random.default_rng(5)
    T = 400
    t = 0.5 * np.arange(T)
    fast = 3.0 * np.exp(-t / 2.0) + ar1(rng, T, 0.3)
    slow = 6.0 * np.exp(-t / 20.0) + ar1(rng, T, 0.3)
    w = steady_window(t, {"fast": fast, "slow": slow})
    assert w.steady, w.reason
    assert w.series["slow"]["start_index"] >= w.series["fast"]["start_index"]
    assert w.start == w.series["slow"]["start"] and "slow" in w.reason
    assert w.start > 20.0  # the slow transient (6 e^{-t/20}) is still 1.6 sigma at t = 20


def test_drifting_series_is_not_steady():
    rng = np.random.default_rng(6)
    T = 400
    t = np.arange(T, dtype=float)
    x = ar1(rng, T, 0.3) + 0.02 * t  # a steady ramp: no start of a long window helps
    w = steady_window(t, {"U/N": x}, SteadyRule(min_length=200))
    assert not w.steady and "U/N drifts" in w.reason
    short = steady_window(t[:10], {"x": ar1(rng, 10, 0.3)})
    assert not short.steady
    too_short = steady_window(t, {"x": ar1(rng, T, 0.3)}, SteadyRule(min_length=1e4))
    assert not too_short.steady and "shorter" in too_short.reason


def test_window_input_errors():
    with pytest.raises(ParameterError, match="times"):
        steady_window([0, 0, 1], {"x": [1, 2, 3]})
    with pytest.raises(ParameterError, match="series 'x'"):
        steady_window([0, 1, 2], {"x": [1, np.nan, 3]})
    with pytest.raises(ParameterError, match="series 'x'"):
        steady_window([0, 1, 2], {"x": [1, 2]})
    with pytest.raises(ParameterError, match="max_trend_t"):
        SteadyRule(max_trend_t=0)


def test_block_covariance_of_correlated_vectors_is_right_within_its_error():
    # p = 4 correlated AR(1) components; the exact covariance of the mean is
    # Sigma_x (1 + phi) / (1 - phi) / T to O(1/T^2)
    rng = np.random.default_rng(7)
    p, T, phi, runs, blocks = 4, 3000, 0.7, 3, 8
    A = np.array([[1.0, 0, 0, 0], [0.8, 0.6, 0, 0], [0.3, -0.4, 0.87, 0], [0.0, 0.5, 0.5, 0.71]])
    Sx = A @ A.T
    exact = Sx * (1 + phi) / (1 - phi) / (runs * T)
    R = 150
    diag_est, pulls = [], []
    for _ in range(R):
        per_run = [ar1(rng, T, phi, shape=(p,)) @ A.T for _ in range(runs)]
        bc = block_covariance(blocks_of_runs(per_run, blocks))
        assert bc.blocks == runs * blocks
        diag_est.append(np.diag(bc.cov))
        pulls.append(bc.mean / bc.stderr)
    diag_est, pulls = np.array(diag_est), np.array(pulls)
    ratio = diag_est.mean(axis=0) / np.diag(exact)
    ratio_err = diag_est.std(axis=0, ddof=1) / math.sqrt(R) / np.diag(exact)
    assert np.all(np.abs(ratio - 1) < 5 * ratio_err + 0.03), (ratio, ratio_err)
    # the pulls of the means have unit spread (Student t with B - 1 dof: variance (B-1)/(B-3))
    B = runs * blocks
    want = (B - 1) / (B - 3)
    var = pulls.var(axis=0, ddof=1)
    assert np.all(np.abs(var / want - 1) < 5 * math.sqrt(2 / (R - 1))), var


def test_shrinkage_makes_a_wide_covariance_usable():
    rng = np.random.default_rng(8)
    X = rng.standard_normal((10, 40))  # p > B: the sample covariance is singular
    bc = block_covariance(X)
    assert 0 < bc.shrinkage <= 1
    assert np.linalg.eigvalsh(bc.cov).min() > 0
    raw = block_covariance(X, shrink=False)
    assert np.linalg.matrix_rank(raw.cov) < 40
    # shrinkage keeps the variances
    np.testing.assert_allclose(np.diag(bc.cov), np.diag(raw.cov))


def test_chi2_with_covariance():
    r = np.array([1.0, 2.0, -1.0])
    assert chi2(r, np.zeros(3), np.eye(3)) == (pytest.approx(6.0), 3)
    C = np.diag([4.0, 1.0, 1.0])
    assert chi2(r, np.zeros(3), C)[0] == pytest.approx(0.25 + 4 + 1)
    C2 = np.array([[1.0, 0.5], [0.5, 1.0]])
    x = np.array([1.0, 1.0])
    assert chi2(x, np.zeros(2), C2)[0] == pytest.approx(x @ np.linalg.solve(C2, x))
    assert chi2(r, np.zeros(3), np.eye(3), use=[True, False, False]) == (pytest.approx(math.nan, nan_ok=True), 1)


@pytest.mark.parametrize("tau", [0.0, 0.5])
def test_variance_between_runs_makes_the_pooled_error_hold(tau):
    """Runs whose true means scatter by tau (a random effect) around the ensemble mean, blocks
    i.i.d. with sd 1 inside a run: over replicas, the pooled mean's pulls with the block error
    alone are too wide when tau > 0, and with the DerSimonian-Laird variance added their width is
    1 within 5 sigma (8 runs, 8 blocks each, 400 replicas). With tau = 0 the added variance is
    small and the pulls stay at width 1."""
    from md.analysis.covariance import between_runs

    rng = np.random.default_rng(17 + int(10 * tau))
    R, B, reps = 8, 8, 400
    runs = np.repeat(np.arange(R), B)
    w = np.full(R * B, 100.0)
    p_block, p_all = [], []
    for _ in range(reps):
        X = (rng.normal(0, tau, R)[runs] + rng.normal(0, 1, R * B))[:, None]
        bc = block_covariance(X)
        br = between_runs(X, w, runs)
        assert br.runs == R and br.tau2[0] >= 0
        p_block.append(bc.mean[0] / bc.stderr[0])
        p_all.append(bc.mean[0] / math.sqrt(bc.cov[0, 0] + br.added[0]))
    tol = 5 / math.sqrt(2 * (reps - 1))
    assert abs(np.std(p_all, ddof=1) - 1) < tol, np.std(p_all, ddof=1)
    if tau > 0:
        # the true variance of the mean is tau^2 / R + 1 / (R B), the block error sees ~1 / (R B)
        assert np.std(p_block, ddof=1) > 1 + tol, np.std(p_block, ddof=1)  # tol is 5 sigma already
    with pytest.raises(ParameterError, match="runs"):
        between_runs(X[:9], w[:9], runs[:9])  # the second run has one block


def test_labelled_runs_add_their_variance_to_the_moment_covariance():
    """RotatedMoments with (run, k) labels: the covariance of its Cartesian moments is the block
    covariance plus the variance between runs, which is zero where the runs agree and positive
    where one run's velocities are 5 % wider."""
    from md.analysis.vdf import RotatedMoments

    rng = np.random.default_rng(5)
    same, wide = RotatedMoments(slab=(0, 1), center=False), RotatedMoments(slab=(0, 1), center=False)
    for run in range(3):
        for k in range(6):
            x = rng.normal(size=(4000, 2))
            same.compute(x, block=(run, k))
            wide.compute(x * (1.05 if run == 2 else 1.0), block=(run, k))
    for rm, differ in ((same, False), (wide, True)):
        bc, labels = rm.moment_block_covariance((2,))
        i = labels.index((2, 0))
        assert bc.between is not None and bc.between.runs == 3
        added = bc.between.added[i]
        if differ:
            assert added > bc.cov[i, i] - added
        vec, cov, _ = rm.cartesian_moments((2,))
        assert cov[i, i] == pytest.approx(bc.cov[i, i])
    plain = RotatedMoments(slab=(0, 1), center=False)
    for k in range(4):
        plain.compute(rng.normal(size=(1000, 2)), block=k)
    assert plain.moment_block_covariance((2,))[0].between is None
