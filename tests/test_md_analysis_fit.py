"""Fit of the tracer model to rotated moments (md.analysis.fit): the model against
kramers.analytic's closed forms, recovery of known parameters from exact samples and from noisy
moment tensors, predicted VDFs and their goodness of fit."""

import math

import numpy as np
import pytest

from kramers.analytic import PerturbativeSolution
from kramers.observables import rotated_moments
from md.analysis import RotatedMoments
from md.analysis.fit import fit_tracer, predicted_vdfs
from md.analysis.models import model_cartesian_moments
from md.analysis.synthetic import sample_tracer
from md.analysis.vdf import rotation_weights

K, D, PSI = 1.3, 5.2, 2 * math.pi / 9


def test_model_matches_closed_forms():
    gd, eA = 10**-0.2, 0.2 * 0.088
    sol = PerturbativeSolution(g=gd / (D * K**2), a=eA / K**4, psi=PSI, kappa=K)
    th = np.linspace(0, 2 * np.pi, 11)
    for n in (1, 2, 3, 4):
        M = model_cartesian_moments(n, K, D, eA, PSI, gd, centered=False)
        for ax in ("y", "z"):
            assert np.allclose(rotation_weights(n, th, ax) @ M, sol.moment_p(n, th, ax), atol=1e-12)
    # centering changes the third moments from -765 to -522 eps A kappa^-7 sin(theta - psi)
    c3 = rotation_weights(3, th, "y") @ model_cartesian_moments(3, K, D, eA, PSI, gd, centered=True)
    assert np.allclose(c3, -522 * eA / K**7 * np.sin(th - PSI), atol=1e-12)
    c4 = model_cartesian_moments(4, K, D, eA, PSI, gd, centered=True)
    assert np.allclose(c4, model_cartesian_moments(4, K, D, eA, PSI, gd, centered=False))


def _noisy_tensor(rng, truth, cov):
    return truth + np.linalg.cholesky(cov) @ rng.normal(size=len(truth))


@pytest.mark.parametrize("weights", ["diagonal", "full"])
def test_fit_pulls_on_noisy_closed_form_tensors(weights):
    g, a = 0.07, 0.006
    gd, eA = g * D * K**2, a * K**4
    truth = np.concatenate([model_cartesian_moments(n, K, D, eA, PSI, gd) for n in (2, 3, 4)])
    labels = [(n, k) for n in (2, 3, 4) for k in range(n + 1)]
    # a realistic covariance: that of 2e5 samples of the model
    rm = RotatedMoments().compute(sample_tracer(200000, K, D, 1e-4, PSI, gd, seed=1))
    _, cov, _ = rm.tensor()
    rng = np.random.default_rng(5)
    pulls = []
    for _ in range(20):
        f = fit_tracer((_noisy_tensor(rng, truth, cov), cov, labels), gd, weights=weights)
        pulls.append([(f.kappa - K) / f.kappa_err, (f.D - D) / f.D_err, (f.epsA - eA) / f.epsA_err,
                      (f.psi - PSI) / f.psi_err])
    pulls = np.array(pulls)
    assert np.all(np.abs(pulls) < 5)
    # standard errors are honest: the pull spread is near 1 (20 draws: 5 sigma band)
    sd = pulls.std(axis=0, ddof=1)
    assert np.all(np.abs(sd - 1) < 5 / math.sqrt(2 * 19)), sd


def test_fit_recovers_parameters_from_exact_samples():
    g, a = 0.02, 4e-4
    gd, eA = g * D * K**2, a * K**4
    # at these (g, a) the truncated first-order density is positive where it matters: the
    # moments of max(f, 0) equal the closed forms far below the sampling error
    sol = PerturbativeSolution(g=g, a=a, psi=PSI)
    th = np.linspace(0, np.pi, 5)
    clipped = rotated_moments(lambda q, p: np.maximum(sol.evaluate_polar(q, p), 0), th, (4,),
                              sol.polar_quadrature)
    assert np.max(np.abs(clipped["y4"] - sol.closed_form_moment(4, th, "y"))) < 0.05
    rm = RotatedMoments(center=True)
    for s in range(10):
        rm.compute(sample_tracer(50000, K, D, eA, PSI, gd, seed=s))
    f = fit_tracer(rm, gd, eps=0.2, eps_err=0.01)
    for val, err, true in ((f.kappa, f.kappa_err, K), (f.D, f.D_err, D), (f.epsA, f.epsA_err, eA),
                           (f.psi, f.psi_err, PSI)):
        assert abs(val - true) < 5 * err, (val, err, true)
    assert f.chi2_dof < 1 + 5 * math.sqrt(2 / f.dof)
    assert f.A == pytest.approx(f.epsA / 0.2) and f.friction_force == pytest.approx(f.kappa * f.D)
    # separate node angles for the shear and the gradient terms
    f2 = fit_tracer(rm, gd, shared_psi=False)
    assert abs(f2.psi - PSI) < 5 * f2.psi_err and abs(f2.psi_grad - PSI) < 5 * f2.psi_grad_err


def test_predicted_vdfs_goodness_of_fit():
    g, a = 0.02, 4e-4
    gd, eA = g * D * K**2, a * K**4
    rm = RotatedMoments(center=True, bins=60, range=(-6, 6))
    for s in range(8):
        rm.compute(sample_tracer(40000, K, D, eA, PSI, gd, seed=100 + s))
    f = fit_tracer(rm, gd)
    pred = predicted_vdfs(f, rm)
    du = rm.bin_edges[1] - rm.bin_edges[0]
    for ax in ("y", "z"):
        assert abs(np.sum(pred["analytic"][ax]) * du - 1) < 2e-3
        dof = np.sum(rm.bin_counts[0, 1 if ax == "y" else 2] >= 5)
        assert pred["chi2_dof"][f"analytic_{ax}"] < 1 + 5 * math.sqrt(2 / dof)
    # a wrong model is detected: kappa off by 10 %
    f.kappa *= 1.1
    bad = predicted_vdfs(f, rm)
    assert bad["chi2_dof"]["analytic_y"] > 10


def test_fem_prediction_agrees_with_analytic_to_second_order():
    # FEM and the first-order solution differ at O(g^2, a^2); both differ from the isotropic
    # exp(-kappa p) at first order. A wrong rotation by psi would make the FEM error first order.
    from md.analysis.fit import TracerFit

    g, a = 0.04, 0.002
    f = TracerFit(K, D, a * K**4, PSI, 0, 0, 0, 0, None, None, g * D * K**2, 1.0, 1, False,
                  np.eye(4), (2, 3, 4))
    u = np.linspace(-4, 4, 17)
    p = predicted_vdfs(f, u=u, fem=True, fem_tol=1e-3)
    iso = TracerFit(K, D, 0.0, PSI, 0, 0, 0, 0, None, None, 1e-12, 1.0, 1, False, np.eye(4), (2,))
    p0 = predicted_vdfs(iso, u=u)
    for ax in ("y", "z"):
        first = np.max(np.abs(p["analytic"][ax] - p0["analytic"][ax]))
        second = np.max(np.abs(p["fem"][ax] - p["analytic"][ax]))
        assert second < 0.2 * first, (ax, second, first)
