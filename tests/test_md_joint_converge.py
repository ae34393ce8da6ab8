"""Convergence of the joint fits (md.analysis.joint): the cost stays smooth where the model's
expected count in a cell with data changes sign (a truncated density has negative tails, MD
data have counts there), Migrad converges within a stated budget of evaluations with an
accurate covariance, recovers the parameters, and the FEM fit starts from the first-order one."""

import math

import numpy as np
import pytest

from md.analysis.joint import (
    FLOOR_COUNTS,
    JointHistogram,
    JointVDF,
    fit_joint,
    fit_models,
    joint_cost,
    joint_model,
    sample_first_order,
)
from md.analysis.joint import _log_floored as log_floored
from md.analysis.models import FEMModel

EDGES = np.linspace(-6.0, 6.0, 41)
# near the fits of the MD interface slab: a = eps A / kappa^4 = 0.012, negative mass 3.5e-3
NEGATIVE_TAILS = {"kappa": 1.22, "g": 0.034, "epsA": 0.0256, "psi": 0.77}
# the small-a truth of tests/test_md_joint.py (negative mass < 5e-4)
TRUTH = {"kappa": 1.3, "g": 0.05, "epsA": 0.004 * 1.3**4, "psi": 0.7}


def budget(k: int) -> int:
    """Evaluations allowed for a fit with k free parameters on a smooth cost: 25 Migrad
    iterations (quasi-Newton needs about k on a quadratic, a few more from a start several sigma
    away), each a central-difference gradient (2k calls) and a line search (about 1), and
    Hesse's 2k^2 + 1."""
    return 25 * (2 * k + 1) + 2 * k * k + 1


def _model_counts(model, p, n, rng):
    P = model.density_bins(p, EDGES).ravel()
    cells = np.maximum(np.append(P, 1 - P.sum()), 0.0)
    c = rng.multinomial(n, cells / cells.sum())
    return c[:-1].reshape(40, 40).astype(float), n


@pytest.fixture(scope="module")
def tailed():
    """Counts of the first order with negative tails plus 20 samples of a broad Gaussian: the
    MD tails are fatter than the truncated density, so some counts fall where it is negative."""
    rng = np.random.default_rng(5)
    m = joint_model("first-order")
    C, n = _model_counts(m, NEGATIVE_TAILS, 200000, rng)
    extra = rng.normal(scale=2.5, size=(20, 2))
    hb = np.searchsorted(EDGES, extra, side="right") - 1
    ok = np.all((hb >= 0) & (hb < 40), axis=1)
    np.add.at(C, (hb[ok, 0], hb[ok, 1]), 1.0)
    P = m.density_bins(NEGATIVE_TAILS, EDGES)
    assert m.negative_mass(NEGATIVE_TAILS) > 1e-3
    assert np.any((C > 0) & (P <= 0))  # the case the floor is for
    return JointHistogram(counts=C, edges=EDGES, total=n + 20)


def test_log_floor_is_exact_above_and_twice_differentiable_at_the_floor():
    s = FLOOR_COUNTS
    mu = np.array([s, 1.5 * s, 1.0, 1e5])
    assert np.array_equal(log_floored(mu), np.log(mu))
    h = 1e-3 * s

    def f(x):
        return float(log_floored(np.array([x]))[0])

    # one-sided first and second differences from either side of s agree with log's
    # derivatives 1/s and -1/s^2 to their truncation error O(h/s) (relative)
    for side in (-1, 1):
        d1 = side * (f(s + side * h) - f(s)) / h
        d2 = (f(s + 2 * side * h) - 2 * f(s + side * h) + f(s)) / h**2
        assert abs(d1 * s - 1) < 5 * h / s
        assert abs(d2 * s * s + 1) < 10 * h / s
    # finite, increasing and concave through mu <= 0
    x = np.linspace(-10.0, s, 201)
    y = log_floored(x)
    assert np.all(np.isfinite(y)) and np.all(np.diff(y) > 0) and np.all(np.diff(y, 2) < 0)


def test_cost_is_smooth_where_a_cell_with_data_changes_sign(tailed):
    m = joint_model("first-order")
    fit = fit_joint(m, tailed)
    cost = joint_cost(m, tailed)
    data = tailed.counts > 0
    # walk eps A from the minimum until a cell with data changes the sign of its probability
    p0 = dict(fit.values)
    sig = fit.errors["epsA"]

    def sign_pattern(e):
        return np.sign(m.density_bins({**p0, "epsA": e}, EDGES))[data]

    base = sign_pattern(p0["epsA"])
    step = next((j * sig for j in range(1, 400) if np.any(sign_pattern(p0["epsA"] + j * sig) != base)), None)
    assert step is not None, "no cell with data changes sign within 400 sigma"
    lo, hi = p0["epsA"] + step - sig, p0["epsA"] + step
    for _ in range(40):  # bisection to the crossing
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.array_equal(sign_pattern(mid), base) else (lo, mid)
    e0 = 0.5 * (lo + hi)

    def d2(h):
        c = [cost({**p0, "epsA": e0 + d * h}) for d in (-1, 0, 1)]
        return (c[0] - 2 * c[1] + c[2]) / h**2

    # a jump J at e0 would make these grow as J / h^2; a cost with two continuous derivatives
    # gives the same curvature to O(h) (h = sigma/10 .. sigma/1000, curvature about 1/sigma^2)
    ref = d2(sig / 1000)
    assert ref > 0
    for h in (sig / 10, sig / 100):
        assert abs(d2(h) - ref) < 0.05 * abs(ref), (h, d2(h), ref)
    # and at the minimum along every parameter
    for k in m.names:
        e = fit.errors[k]

        def d2k(h, k=k):
            c = [cost({**p0, k: p0[k] + d * h}) for d in (-1, 0, 1)]
            return (c[0] - 2 * c[1] + c[2]) / h**2

        r = d2k(e / 1000)
        for h in (e / 10, e / 100):
            assert abs(d2k(h) - r) < 0.05 * abs(r), (k, h, d2k(h), r)


def test_fits_with_counts_in_the_negative_tails_converge_within_budget(tailed):
    res = fit_models(tailed, ("first-order", "first-order-2psi"))
    for name, fit in res["fits"].items():
        assert fit.converged, (name, fit.reason)
        assert fit.evaluations <= budget(fit.n_params), (name, fit.evaluations)
        assert fit.covariance_status.startswith("accurate"), (name, fit.covariance_status)
        assert not fit.degenerate
    # the cells the model has no room for are reported
    assert res["fits"]["first-order"].floor_cells >= 1
    # nested: the larger model's minimum is not above the smaller one's (Migrad's tolerance)
    d = res["fits"]["first-order"].minus2logL - res["fits"]["first-order-2psi"].minus2logL
    assert d > -0.01


@pytest.mark.parametrize("name", ["first-order", "first-order-2psi"])
def test_first_order_fit_converges_within_budget_and_recovers(name):
    model = joint_model(name)
    truth = dict(TRUTH) if name == "first-order" else {**{k: v for k, v in TRUTH.items() if k != "psi"},
                                                       "psi_shear": 0.2, "psi_grad": 0.9}
    rng = np.random.default_rng(31 if name == "first-order" else 32)
    x = sample_first_order(100000, model, truth, rng)
    h = JointVDF(center=False, bins=40, range=(-6, 6)).compute(x).histogram()
    fit = fit_joint(model, h)
    assert fit.converged, fit.reason
    assert fit.evaluations <= budget(model.n_params), fit.evaluations
    assert fit.covariance_status == "accurate" and not fit.degenerate
    for k in model.names:
        d = fit.values[k] - truth[k]
        if k in model.periods:
            d = (d + 0.5 * model.periods[k]) % model.periods[k] - 0.5 * model.periods[k]
        assert abs(d) < 5 * fit.errors[k], (k, fit.values[k], fit.errors[k])


def test_fem_fit_starts_from_the_first_order_fit_and_converges_within_budget():
    fem = FEMModel(radius=16.0, order=2, h_max=1.5, h_min=0.02, grading=0.5)
    model = joint_model("fem", fem=fem)
    C, n = _model_counts(model, TRUTH, 200000, np.random.default_rng(8))
    h = JointHistogram(counts=C, edges=EDGES, total=n)
    res = fit_models(h, ("first-order", "fem"), fem=fem)
    first, fit = res["fits"]["first-order"], res["fits"]["fem"]
    assert first.converged and fit.converged, (first.reason, fit.reason)
    assert fit.evaluations <= budget(4), fit.evaluations
    for k in model.names:
        d = fit.values[k] - TRUTH[k]
        if k in model.periods:
            d = (d + math.pi) % (2 * math.pi) - math.pi
        assert abs(d) < 5 * fit.errors[k], (k, fit.values[k], fit.errors[k])


def test_a_capped_least_squares_fit_says_so():
    """The marginal and moment fits of md.analysis.fit report whether least_squares converged;
    a fit stopped by its evaluation cap is reported with the cap, never silently (issue: no cap
    stops a fit silently)."""
    from md.analysis.pipeline import fit_digest

    class F:  # the fields fit_digest reads, of a fit whose least_squares hit max_nfev
        model, kind, kappa, kappa_err, D, D_err, a, epsA, epsA_err = "fem", "vdf", 1, 0, 1, 0, 0, 0, 0
        psi, psi_err, psi_grad, psi_grad_err, nu, nu_err, A, A_err = 0, 0, None, None, 0, None, 0, 0
        friction_force, chi2_dof, dof, centered, g = 1, 1, 1, True, 0
        extra = {"converged": False, "nfev": 40, "max_nfev": 40, "seconds": 1.0, "solves": 40}

    d = fit_digest(F())
    assert d["converged"] is False and "40" in d["reason"]
    F.extra = dict(F.extra, converged=True)
    assert "reason" not in fit_digest(F())
