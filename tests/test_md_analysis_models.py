"""Forward models of the tracer fits (md.analysis.models, kramers.fem.AffineSolver): the affine
FEM against the adaptive solver and its own derivatives, the moment-tensor algebra against
samples, FEM against first order at small (g, a), and fits that recover the parameters of
synthetic data drawn from each model (first order: exact samples; FEM: noisy tensors with the
covariance of real samples; Langevin samples of the same equation fitted with the FEM)."""

import math

import numpy as np
import pytest

from kramers import fem
from md.analysis import RotatedMoments
from md.analysis.fit import fit_model, fit_tracer
from md.analysis.models import (
    FEMModel,
    FirstOrderModel,
    central_tensor,
    raw_tensor,
    rotate_tensor,
)
from md.analysis.synthetic import sample_tracer
from powdershear import ParameterError

LABELS = [(n, k) for n in (2, 3, 4) for k in range(n + 1)]


@pytest.fixture(scope="module")
def small_fem():
    # a coarse mesh: fast, and accurate to ~1e-4 in the moments (enough for these tests)
    return FEMModel(radius=16.0, order=2, h_max=1.5, h_min=0.02, grading=0.5)


def test_affine_solver_matches_solve_and_its_derivatives():
    S = fem.AffineSolver(radius=16.0, order=3, h_max=1.5, h_min=0.01, grading=0.4)
    g, nu, a = 0.3, 0.4, 0.02
    # the reference: kramers.fem.solve's own assembly, same weight exp(-|q|), finer P4 mesh
    # (tail=0: its default tail coarsening, tuned for a = 0, moves <q_z> by 1e-4 relative)
    ref = fem.solve(g=g, nu=nu, a=a, options=fem.SolveOptions(radius=16.0, order=4, h_max=0.8, weight="none", adapt=False, estimate=False, tail=0.0))
    sol = S.solution(g, nu, a)
    assert sol.mass == pytest.approx(1.0, abs=1e-12)
    # its sparse interpolation matrix is skfem's interpolation
    u = sol.coeffs
    assert np.allclose(S.weights(u), np.asarray(S.basis.interpolate(u)).ravel() * S._wdx, rtol=1e-13, atol=1e-16)
    assert fem.relative_l2_difference(ref, sol) < 1e-4
    for k, l in ((2, 0), (1, 1), (0, 4), (3, 0)):
        assert sol.raw_moment(k, l) == pytest.approx(ref.raw_moment(k, l), rel=1e-4, abs=1e-6)
    # the exact derivatives from the same LU against central differences
    s = S.solve(g, nu, derivatives=True)
    h = 1e-5
    for key, dg, dn in (("d_g", h, 0.0), ("d_nu", 0.0, h)):
        sp, sm = S.solve(g + dg, nu + dn), S.solve(g - dg, nu - dn)
        for f in fem.affine.FIELDS:
            fd = (sp[f] - sm[f]) / (2 * h)
            assert np.max(np.abs(fd - s[key][f])) < 1e-6 * np.max(np.abs(s[key][f])) + 1e-12


def test_density_gradient_response_is_the_exact_first_order_solution():
    """At g = nu = 0 the response v_z to the density-gradient source q_z f00
    (kramers.forms.source_ngrad) is exactly -q (3 + q) sin(theta) f00 / 2: u = f / exp(-|q|) =
    -(3 + q) q_z / (4 pi) at the quadrature points inside |q| < 8 (the disk of radius 20 has a
    natural boundary), <q_z> = -21/2 and <q_z^3> = -405/2 (radial integrals of q^3 (3 + q) and
    q^5 (3 + q) against exp(-q) with the angular means 1/2 and 3/8, up to the tail beyond the
    disk); v_y is the same along q_y; the first-order joint model's term is the same density."""
    S = fem.AffineSolver(radius=20.0, order=3, h_max=1.0, h_min=0.01, grading=0.4)
    s = S.solve(0.0, 0.0)
    qy, qz = S.qp
    r = np.hypot(qy, qz)
    u = np.asarray(S._interp @ s["v_z"])
    exact = -(3 + r) * qz / (4 * np.pi)
    inner = r < 8
    assert np.max(np.abs(u - exact)[inner]) < 1e-4 * np.max(np.abs(exact[inner]))
    w = S.weights(s["v_z"])
    assert np.sum(w * qz) == pytest.approx(-10.5, rel=1e-4)
    assert np.sum(w * qz**3) == pytest.approx(-202.5, rel=1e-3)
    assert abs(np.sum(w)) < 1e-10 and abs(np.sum(w * qy)) < 1e-8
    wy = S.weights(s["v_y"])
    assert np.sum(wy * qy) == pytest.approx(-10.5, rel=1e-4)
    from md.analysis._joint_models import first_order_density_q

    fo = first_order_density_q(qy, qz, 0.0, 0.0, 0.0, 0.0, 1.0) - first_order_density_q(qy, qz, 0.0, 0.0,
                                                                                            0.0, 0.0, 0.0)
    assert np.allclose(fo, exact * np.exp(-r), rtol=0, atol=1e-14)


@pytest.mark.parametrize("g,nu,aniso", [(0.0, 0.0, (0.3, 0.0)), (0.0, 0.0, (0.0, -0.2)),
                                         (0.2, 0.3, (0.2, 0.1))])
def test_anisotropic_noise_obeys_the_second_moment_identity(g, nu, aniso):
    """With the noise D (I + B), B = [[b0, b1], [b1, -b0]], the zero-flux steady state obeys
    <b_i q_j + b_j q_i> = 2 (I + B)_ij exactly (the drift b = q/|q| + (nu I + g N) q; the
    boundary term at R = 20 is of order exp(-20)): the identity that checks the operator's
    anisotropic part, at g = nu = 0 and with shear and drag."""
    S = fem.AffineSolver(radius=20.0, order=3, h_max=1.0, h_min=0.01, grading=0.4)
    w = S.weights(S.solve(g, nu, aniso=aniso)["u_h"])
    qy, qz = S.qp
    r = np.hypot(qy, qz)
    by, bz = qy / r + nu * qy + g * qz, qz / r + nu * qz
    b0, b1 = aniso
    assert np.sum(w * 2 * by * qy) == pytest.approx(2 * (1 + b0), rel=1e-5)
    assert np.sum(w * 2 * bz * qz) == pytest.approx(2 * (1 - b0), rel=1e-5)
    assert np.sum(w * (by * qz + bz * qy)) == pytest.approx(2 * b1, abs=1e-5)
    with pytest.raises(ParameterError, match="aniso"):
        S.solve(0.0, 0.0, aniso=(0.8, 0.8))


@pytest.mark.parametrize("nu,delta", [(0.3, 0.0), (2.0, 0.5)])
def test_density_gradient_source_nu_derivative(nu, delta):
    """kramers.forms.source_ngrad_dnu against central differences of source_ngrad."""
    from kramers import forms

    x = np.random.default_rng(2).uniform(-6, 6, size=(2, 40))
    h = 1e-5
    fd = (forms.source_ngrad(x, 0.7, nu + h, delta) - forms.source_ngrad(x, 0.7, nu - h, delta)) / (2 * h)
    assert np.allclose(forms.source_ngrad_dnu(x, 0.7, nu, delta), fd, rtol=1e-6, atol=1e-12)
    assert np.allclose(forms.source_ngrad(x, 0.7, nu, delta),
                       0.7 * x[1] * forms.base_state(np.hypot(*x), nu, delta), rtol=1e-14)


def test_tensor_algebra_matches_samples():
    rng = np.random.default_rng(3)
    x = np.vstack([rng.gamma(2.0, 1.0, 4000) - 1.0, rng.normal(0.3, 0.7, 4000)])
    x[1] += 0.4 * x[0]
    w = np.full(x.shape[1], 1.0 / x.shape[1])
    psi = 0.7
    c, s = math.cos(psi), math.sin(psi)
    xr = np.vstack([c * x[0] - s * x[1], s * x[0] + c * x[1]])
    T = rotate_tensor(raw_tensor(x, w), psi)
    assert np.allclose(T, raw_tensor(xr, w), atol=1e-12)
    C = central_tensor(T)
    xc = xr - xr.mean(axis=1, keepdims=True)
    assert np.allclose(C, raw_tensor(xc, w), atol=1e-12)


def test_fem_model_agrees_with_first_order_to_second_order(small_fem):
    # differences are O(g^2, a^2): halving (g, a) divides them by ~4 (first-order effect by 2)
    an = FirstOrderModel()
    K, PSI, PG = 1.4, 0.4, 0.9
    edges = np.linspace(-5, 5, 26)
    diffs, effects = [], []
    for g, a in ((0.04, 0.004), (0.02, 0.002)):
        m_fem = small_fem.moments(LABELS, K, g, a * K**4, PSI, PG, 0.0, True)
        m_an = an.moments(LABELS, K, g, a * K**4, PSI, PG, 0.0, True)
        m_iso = an.moments(LABELS, K, 0.0, 0.0, PSI, None, 0.0, True)
        py, pz = small_fem.marginals(edges, K, g, a * K**4, PSI, 0.0, True)
        qy, qz = an.marginals(edges, K, g, a * K**4, PSI, 0.0, True)
        diffs.append((np.max(np.abs(m_fem - m_an)), np.max(np.abs(np.r_[py - qy, pz - qz]))))
        effects.append(np.max(np.abs(m_an - m_iso)))
    (dm1, dv1), (dm2, dv2) = diffs
    assert 3.0 < dm1 / dm2 < 5.5 and 3.0 < dv1 / dv2 < 5.5, diffs
    assert 1.8 < effects[0] / effects[1] < 2.2
    assert dm2 < 0.3 * effects[1]


@pytest.mark.slow
def test_fem_moment_fit_recovers_parameters_with_drag(small_fem):
    K, g, a, PSI, nu = 1.3, 0.25, 0.01, 0.5, 0.3
    gd = 0.6
    truth = small_fem.moments(LABELS, K, g, a * K**4, PSI, None, nu, True)
    # the covariance of 3e4 real samples of a model of the same size
    D = gd / (g * K**2)
    rm = RotatedMoments().compute(sample_tracer(30000, K, D, 1e-4, PSI, gd, seed=2))
    _, cov, _ = rm.tensor()
    rng = np.random.default_rng(11)
    L = np.linalg.cholesky(cov)
    for _ in range(3):
        data = (truth + L @ rng.normal(size=len(truth)), cov, LABELS)
        f = fit_model(data, gd, small_fem, fit_nu=True)
        for val, err, true in ((f.kappa, f.kappa_err, K), (f.g, f.extra["g_err"], g),
                               (f.epsA, f.epsA_err, a * K**4), (f.psi, f.psi_err, PSI),
                               (f.nu, f.nu_err, nu)):
            assert abs(val - true) < 5 * err, (val, err, true)
        assert f.extra["solves"] >= 1 and f.model == "fem"


def test_first_order_vdf_fit_recovers_parameters():
    K, D, PSI = 1.3, 5.2, 2 * math.pi / 9
    g, a = 0.02, 4e-4
    gd, eA = g * D * K**2, a * K**4
    rm = RotatedMoments(center=True, bins=60, range=(-6, 6))
    # 40 blocks: with 8 the block errors themselves scatter so much that chi^2/dof ~ 2 (the
    # mean of sigma^2/s^2 over 7 degrees of freedom is 1.4, measured 1.8 to 2.4)
    for s in range(40):
        rm.compute(sample_tracer(8000, K, D, eA, PSI, gd, seed=300 + s))
    f = fit_model(rm, gd, "first-order", kind="vdf")
    assert abs(f.kappa - K) < 5 * f.kappa_err and abs(f.g - g) < 5 * f.extra["g_err"]
    assert abs(f.psi - PSI) < 5 * f.psi_err
    assert f.chi2_dof < 1 + 5 * math.sqrt(2 / f.dof)


@pytest.mark.slow
def test_langevin_samples_fitted_by_the_fem(small_fem):
    # Langevin and FEM solve the same equation (a = 0): a FEM fit of Langevin samples recovers
    # the Langevin parameters (q-units: kappa = 1, psi = 0) within its errors
    from langevin.ensemble import integrate

    g, nu = 0.4, 0.5
    res = integrate({"g": g, "nu": nu}, "strang", tracers=40000, steps=400, dt=0.05, seed=7, warn=False)
    rm = RotatedMoments(center=True)
    q = res.final_q
    for b in range(8):  # 8 blocks of independent tracers
        rm.compute(q[b::8])
    f = fit_model(rm, 1.0, small_fem, fit_nu=True)
    assert abs(f.kappa - 1.0) < 5 * f.kappa_err
    assert abs(f.g - g) < 5 * f.extra["g_err"]
    assert abs(f.nu - nu) < 5 * f.nu_err
    assert f.chi2_dof < 1 + 5 * math.sqrt(2 / f.dof)
    # and the first-order model cannot carry the drag
    with pytest.raises(Exception, match="fit_nu"):
        fit_model(rm, 1.0, "first-order", fit_nu=True)
    assert fit_tracer(rm, 1.0).chi2_dof > 0


@pytest.mark.parametrize("delta,nu", [(0.5, 0.0), (1.0, 0.3)])
def test_smoothed_friction_base_state_is_exact(delta, nu):
    """With the friction q / sqrt(q^2 + delta^2) the steady state at g = a = 0 is
    exp(-sqrt(q^2 + delta^2) - nu q^2/2) / Z (zero flux), which the affine solver must give; at
    nu = 0 u is a constant, which the elements hold exactly."""
    from kramers import forms

    S = fem.AffineSolver(radius=20.0, order=3, h_max=1.0, h_min=0.01, grading=0.4, delta=delta)
    w = S.weights(S.solve(0.0, nu)["u_h"])
    f = w / S.basis.dx.ravel()
    ex = forms.base_state(np.hypot(*S.qp), nu, delta)
    assert w.sum() == pytest.approx(1.0, abs=1e-10)
    assert np.max(np.abs(f - ex)) / ex.max() < (1e-7 if nu == 0 else 1e-4)
    with pytest.raises(Exception, match="delta"):
        S.solution(0.0, nu)
