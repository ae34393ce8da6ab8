"""Tests of kramers.fem / kramers.forms: exact solutions, perturbative limits, identities, orders.

Every reference here is an exact solution or a derivation in the docstrings of kramers.forms
(f00 = exp(-q)/(2 pi), f_1^(0,1), f_2^(1,0) in q-units), never a number read off a run.
"""

import json
import math
import warnings

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov
from scipy.special import k1

from kramers import analytic, fem, forms
from kramers.fem import adaptive, domain, estimate, linear, locate, mesh, setup
from powdershear import ParameterError


def _rel_l2(sol, fn):
    return fem.relative_l2_difference(sol, fn)


def _polar(y, z):
    r = np.hypot(y, z)
    return r, np.where(r > 0, r, 1.0)


def f2_sin2(y, z):
    r, rr = _polar(y, z)
    return forms.f2_10(r) * 2 * y * z / rr**2


def f1_sin(y, z):
    r, rr = _polar(y, z)
    return forms.f1_01(r) * z / rr


def f00(y, z):
    return forms.f00(np.hypot(y, z))


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


# ---------------------------------------------------------------------------------------------
# closed forms
# ---------------------------------------------------------------------------------------------
def test_g0_exact_exponential():
    s = fem.solve(g=0.0, tol=1e-8)
    assert s.steady and s.converged
    # exact on the truncated domain (zero flux holds pointwise for exp(-|q|)) ...
    err_disk = _rel_l2(s, lambda y, z: fem.exact_g0(y, z, 0.0, s.radius))
    assert err_disk < 1e-9
    # ... and within the truncated mass of the untruncated exp(-|q|)/(2 pi)
    tail = (1 + s.radius) * math.exp(-s.radius)
    assert tail < 1e-8
    assert _rel_l2(s, f00) < 1e-8
    assert abs(s.mass - 1) < 1e-12
    m = s.summary_moments()
    assert abs(m["mean_abs_q"] - 2) < 1e-6 and abs(m["mean_q2"] - 6) < 1e-5
    assert abs(m["mean_qy_qz"]) < 1e-12


def _polygon_integral(s, F):
    """int over the solution's convex polygon (its boundary vertices lie on the circle of
    radius R) of a radial function, from the polar form: the sum over the boundary edges of
    int F(rho(theta)) dtheta, rho the distance from 0 to the edge along theta and
    F(rho) = int_0^rho r h(r) dr in closed form. Independent of the mesh's triangles and of
    the solver's quadratures."""
    from scipy.integrate import quad

    m = s.mesh
    e = m.facets[:, m.boundary_facets()]
    total = 0.0
    for a, b in e.T:
        pa, pb = m.p[:, a], m.p[:, b]
        ta, tb = math.atan2(pa[1], pa[0]), math.atan2(pb[1], pb[0])
        dt = (tb - ta + math.pi) % (2 * math.pi) - math.pi  # the short way round
        n = np.array([pb[1] - pa[1], pa[0] - pb[0]])
        d = abs(n @ pa) / np.linalg.norm(n)  # distance of the edge's line to 0
        phi = math.atan2(*(n * np.sign(n @ pa))[::-1])  # direction of its foot point
        total += quad(lambda t, d=d, phi=phi: F(d / math.cos(t - phi)), min(ta, ta + dt),
                      max(ta, ta + dt), epsabs=0, epsrel=2e-14, limit=200)[0]
    return total


def test_g0_error_is_measured_exactly():
    """At g = 0 the discrete u is a constant c and its only error is the quadrature of the
    weight in the unit mass: the solver reports it (no coarse solve), and it equals
    |c Z - 1| with Z = int exp(-|q|) over the mesh's polygon, here from the polar form; the
    moment errors likewise, with <q^2> = int |q|^3 e^-|q| dtheta dr / Z."""
    for tol in (1e-6, 1e-9):
        s = fem.solve(g=0.0, tol=tol)
        assert s.timings["levels"] == 1 and s.converged and math.isnan(s.convergence_rate)
        assert np.ptp(s.coeffs) <= 1e-11 * np.mean(s.coeffs)  # u = const
        Z = _polygon_integral(s, lambda r: 1 - (1 + r) * math.exp(-r))
        Z2 = _polygon_integral(s, lambda r: 6 - math.exp(-r) * (r**3 + 3 * r**2 + 6 * r + 6))
        true = abs(np.mean(s.coeffs) * Z - 1)
        assert true > 1e-14  # the quadrature error is there to be measured ...
        assert abs(s.discretization_error - true) <= 2e-15 + 0.01 * true  # ... and is
        q2 = Z2 / Z
        m = s.summary_moments()["mean_q2"]
        assert abs(s.moment_error["mean_q2"] - abs(m - q2) / q2) <= 2e-15 + 0.01 * abs(m - q2)


def test_g0_error_measured_on_an_ungraded_mesh():
    """On the uniform mesh (no grading at the cusp) the quadrature of the weight errs by ~1e-5;
    the solver reports that error as it is and does not claim a tol it misses (a Richardson
    estimate from two such meshes says 1.8e-6 for a true 8.3e-6 here)."""
    s = fem.solve(g=0.0, tol=1e-6, options=fem.SolveOptions(radius=16.0, h_max=1.0, mesh="uniform", adapt=False))
    true = _rel_l2(s, lambda y, z: fem.exact_g0(y, z, 0.0, 16.0))
    assert true > 1e-6
    assert abs(s.discretization_error - true) <= 0.01 * true
    assert not s.converged and "tol" in s.message
    assert "would meet it" not in s.message  # no rate was used: no count of dofs is guessed


def test_not_converged_says_how_many_dofs_would_do():
    """A solve stopped by max_dofs names the dofs at which its estimate, at the rate it used,
    meets tol; a solve allowed twice that many meets tol, with dofs within 2x of the number
    named."""
    import re

    s = fem.solve(g=1.0, nu=1.0, tol=1e-9, options=fem.SolveOptions(max_dofs=12000))
    assert not s.converged
    need = float(re.search(r"about ([0-9.e+]+) dofs would meet it", s.message).group(1))
    assert need > s.dofs
    s2 = fem.solve(g=1.0, nu=1.0, tol=1e-9, options=fem.SolveOptions(max_dofs=int(2 * need)))
    assert s2.converged and need / 2 <= s2.dofs <= 2 * need


@pytest.mark.parametrize("nu", [0.0, 0.7])
def test_g0_error_estimate_against_the_closed_form(nu):
    """The reported error (quadrature of the weight + truncated mass) within 3x of the true
    error against the untruncated closed form, at every tol of the bench and beyond."""
    for tol in (1e-6, 1e-8, 1e-9, 1e-11):
        s = fem.solve(g=0.0, nu=nu, tol=tol)
        err = _rel_l2(s, lambda y, z: fem.exact_g0(y, z, nu))
        assert s.converged and err <= tol
        assert err / 3 <= s.error_estimate <= 3 * err, (tol, s.error_estimate, err)


def test_nu_closed_form():
    nu = 0.7
    s = fem.solve(g=0.0, nu=nu, tol=1e-8)
    assert _rel_l2(s, lambda y, z: fem.exact_g0(y, z, nu)) < 1e-8
    # identity: <|q|> + nu <q^2> = 2 - B
    m = s.summary_moments()
    assert abs(m["mean_abs_q"] + nu * m["mean_q2"] - (2 - s.boundary_term)) < 1e-9
    assert 0 < s.boundary_term < 1e-6


def test_ou_covariance_solves_lyapunov():
    for g, nu in [(0.0, 1.0), (1.0, 1.0), (10.0, 0.5), (-3.0, 2.0)]:
        A = -(nu * np.eye(2) + g * np.array([[0, 1], [0, 0]]))
        ref = solve_continuous_lyapunov(A, -2 * np.eye(2))
        assert np.allclose(fem.ou_covariance(g, nu), ref, rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------------------------------------
# first-order sources against the paper's (corrected where needed) solutions
# ---------------------------------------------------------------------------------------------
def test_shear_source_gives_f2_10():
    """S_g = b q_y q_z f00/q at g = 0: f = f00 + b f_2^(1,0) sin 2 theta (u is a quadratic)."""
    b = 0.01
    s = fem.solve(options=fem.SolveOptions(shear_source=b, radius=30.0, order=4, adapt=False))
    assert _rel_l2(s, lambda y, z: f00(y, z) + b * f2_sin2(y, z)) < 1e-9
    # sign check: without the source term the answer is different by the perturbation itself
    assert _rel_l2(s, f00) > 1e-3


def test_eps_source_gives_f1_01():
    a = 0.01
    s = fem.solve(a=a, options=fem.SolveOptions(radius=30.0, order=4, adapt=False))
    # u = 1/(2 pi) - a q_z (3 + |q| + q^2)/(6 pi) has a |q| q_z term: not a polynomial
    assert _rel_l2(s, lambda y, z: f00(y, z) + a * f1_sin(y, z)) < 1e-7
    assert _rel_l2(s, f00) > 1e-3
    # the identity with the source term (which integrates to ~0 by symmetry)
    assert abs(s.identity_residual) < 1e-9


def test_radial_moments_of_the_drag_base_state():
    """I_k of exp(-q - nu q^2/2) against closed forms: I_0 by erfcx, then the recurrence from
    integrating by parts, I_0 + nu I_1 = 1 and k I_{k-1} = I_k + nu I_{k+1}."""
    from scipy.special import erfcx

    for nu in (0.05, 0.4, 3.0):
        I = forms.radial_moments(nu)
        assert I[0] == pytest.approx(math.sqrt(math.pi / (2 * nu)) * erfcx(1 / math.sqrt(2 * nu)), rel=1e-11)
        assert I[0] + nu * I[1] == pytest.approx(1.0, rel=1e-11)
        for k in range(1, 5):
            assert k * I[k - 1] == pytest.approx(I[k] + nu * I[k + 1], rel=1e-10)
    assert forms.radial_moments(0.0) == (1.0, 1.0, 2.0, 6.0, 24.0, 120.0)


@pytest.mark.parametrize("nu,delta", [(0.0, 0.0), (0.3, 0.0), (2.0, 0.0), (0.0, 0.5), (0.3, 0.8)])
def test_eps_source_is_minus_q_z_times_the_kappa_derivative_of_the_base_state(nu, delta):
    """The gradient source of App. A is p_z times (n d/dn - T d/dT) f00, which acts on f00
    through kappa alone: S = -a q_z d f / d kappa at kappa = 1. With drag the base state is
    C(kappa) exp(-kappa p - nu p^2/2); its kappa-derivative at fixed drag, normalised by
    quadrature and differenced independently here, is the source kramers.forms builds. With the
    friction smoothed over delta the base state is C exp(-kappa sqrt(p^2 + delta^2) - nu p^2/2)."""
    def f_p(p, kappa):  # the base state in p at drag nu_p = nu (kappa = 1: the q-units one)
        Z = 2 * math.pi * quad_(lambda r: r * math.exp(-kappa * math.hypot(r, delta) - 0.5 * nu * r * r))
        return np.exp(-kappa * np.hypot(p, delta) - 0.5 * nu * p * p) / Z

    rng = np.random.default_rng(1)
    x = rng.uniform(-6, 6, size=(2, 40))
    r = np.hypot(*x)
    h = 1e-5
    dk = (f_p(r, 1 + h) - f_p(r, 1 - h)) / (2 * h)
    assert np.allclose(forms.source_eps(x, 0.7, nu, delta), -0.7 * x[1] * dk, rtol=1e-7, atol=1e-13)
    assert np.allclose(forms.base_state(r, nu, delta), f_p(r, 1.0), rtol=1e-12)
    # and its nu-derivative (used by the affine solver's exact Jacobian)
    if nu > 0:
        fd = (forms.source_eps(x, 0.7, nu + h, delta) - forms.source_eps(x, 0.7, nu - h, delta)) / (2 * h)
        assert np.allclose(forms.source_eps_dnu(x, 0.7, nu, delta), fd, rtol=1e-6, atol=1e-12)


def quad_(fn):
    from scipy.integrate import quad

    return quad(fn, 0.0, np.inf, epsabs=0.0, epsrel=1e-13, limit=200)[0]


def test_eps_source_with_drag_meets_the_first_moment_identity():
    """With nu > 0 the FEM solves div J = S on the drag's base state: multiplying by q_z and
    integrating, <q_z/|q|> + nu <q_z> = -integral q_z S (no boundary flux), an identity the
    solver does not impose; the source has zero mass and moves <q_z> at order a."""
    a, nu = 0.02, 0.5
    s = fem.solve(a=a, nu=nu, options=fem.SolveOptions(radius=20.0, order=4, adapt=False))
    x, fw = s._quad()
    r = np.sqrt((x**2).sum(0))
    lhs = np.sum(fw * x[1] / r) + nu * np.sum(fw * x[1])
    b = s.basis
    xx = b.mapping.F(b.quadrature[0])
    src = forms.source_eps(xx, a, nu)
    rhs = -float(np.sum(xx[1] * src * b.dx))
    assert abs(float(np.sum(src * b.dx))) < 1e-12
    assert abs(rhs) > 1e-3 and lhs == pytest.approx(rhs, rel=1e-6)
    assert abs(s.identity_residual) < 1e-9


# ---------------------------------------------------------------------------------------------
# small shear
# ---------------------------------------------------------------------------------------------
def test_small_g_limit_and_rate():
    """(f(g) - f00)/g -> f_2^(1,0) sin 2 theta with an observed rate ~1 (next term O(g))."""
    gs = [0.04, 0.02, 0.01]
    devs, mom = [], []
    th = np.array([math.pi / 4, 3 * math.pi / 4])
    for g in gs:
        s = fem.solve(g=g, options=fem.SolveOptions(radius=16.0, order=4, adapt=False, study_radius=False))
        assert not s.steady  # nu = 0: truncation dependent by construction
        b = s.basis
        x = b.mapping.F(b.quadrature[0])
        d = (s.evaluate(*x) - f00(*x)) / g - f2_sin2(*x)
        devs.append(math.sqrt(np.sum(d**2 * b.dx) / np.sum(f2_sin2(*x) ** 2 * b.dx)))
        mom.append((s.moment(2, th, "y") - 3.0) / g)  # -> -7.5 sin 2 theta (paper: 3(1 - 5g/2 ..))
    rate = np.polyfit(np.log(gs), np.log(devs), 1)[0]
    assert 0.85 < rate < 1.15
    assert devs[-1] < 0.1
    errs = [np.abs(m - (-7.5 * np.sin(2 * th))).max() for m in mom]
    assert errs[2] < errs[1] < errs[0]
    assert np.polyfit(np.log(gs), np.log(errs), 1)[0] > 0.8


# ---------------------------------------------------------------------------------------------
# identity, symmetry, convergence
# ---------------------------------------------------------------------------------------------
def test_second_moment_identity_with_boundary_term():
    """nu = 0, g = 0.3 on R = 12: the boundary term is large and the identity still holds."""
    s = fem.solve(g=0.3, options=fem.SolveOptions(radius=12.0, order=3, adapt=False, study_radius=False))
    assert s.boundary_term > 1e-3
    assert abs(s.identity_residual) < 1e-9
    m = s.summary_moments()
    lhs = m["mean_abs_q"] + 0.3 * m["mean_qy_qz"]
    assert abs(lhs - (2 - s.boundary_term)) < 1e-9
    # on the disk B = R oint f ds; the polygon's q.n = R cos(pi/n) differs by ~1e-3 here
    assert abs(s.boundary_term - s.radius * s.boundary["circle_integral_f"]) < 2e-3 * s.boundary_term


def test_identity_p1_converges_at_order_two():
    """P1 cannot represent q^2/2, so the identity holds only up to O(h^2)."""
    res = []
    hs = [1.0, 0.5, 0.25]
    for h in hs:
        s = fem.solve(g=0.3, nu=0.5, options=fem.SolveOptions(radius=8.0, order=1, formulation="plain", mesh="uniform", h_max=h, adapt=False, estimate=False))
        res.append(abs(s.identity_residual))
    slope = np.polyfit(np.log(hs), np.log(res), 1)[0]
    assert 1.6 < slope < 2.6


def test_mirror_negative_g():
    opts = fem.SolveOptions(order=4, adapt=False, radius=10.0)
    s1, s2 = fem.solve(0.7, 0.5, options=opts), fem.solve(-0.7, 0.5, options=opts)
    d = _rel_l2(s2, lambda y, z: s1.evaluate(-y, z))
    assert d < 5 * max(s1.discretization_error, s2.discretization_error)
    m1, m2 = s1.summary_moments(), s2.summary_moments()
    assert abs(m1["mean_qy_qz"] + m2["mean_qy_qz"]) < 1e-6


def test_convergence_order_plain_uniform():
    """Naive plain P1/P2 at g = 0 on uniform meshes: error ~ h^2 (P1) and limited by the cusp."""
    errs = {1: [], 2: []}
    hs = [1.0, 0.5, 0.25]
    for p in (1, 2):
        for h in hs[: 3 if p == 1 else 2]:
            s = fem.solve(g=0.0, options=fem.SolveOptions(radius=10.0, order=p, formulation="plain", mesh="uniform", h_max=h, adapt=False, estimate=False))
            errs[p].append(_rel_l2(s, lambda y, z: fem.exact_g0(y, z, 0.0, 10.0)))
    s1 = np.polyfit(np.log(hs), np.log(errs[1]), 1)[0]
    s2 = np.polyfit(np.log(hs[:2]), np.log(errs[2]), 1)[0]
    assert 1.4 < s1 < 2.2  # measured ~1.65: the cusp of exp(-|q|) at q = 0
    assert 1.7 < s2 < 2.4  # measured ~2.0: P2 gains one decade, not one order, from the cusp
    assert errs[2][-1] < errs[1][1]


def test_convergence_factored_graded():
    """Factored P3 at (g, nu) = (1, 1): error against a fine P4 solve falls like h^p or faster
    when all spacings are scaled together."""
    ref = fem.solve(g=1.0, nu=1.0, options=fem.SolveOptions(order=4, h_max=0.25, grading=0.1, adapt=False, estimate=False))
    errs, scales = [], [1.0, 0.5, 0.25]
    for c in scales:
        s = fem.solve(g=1.0, nu=1.0, options=fem.SolveOptions(order=2, h_max=1.0 * c, grading=0.4 * c, adapt=False, estimate=False, tail=0.0, radius=ref.radius))
        errs.append(_rel_l2(s, ref))
    slope = np.polyfit(np.log(scales), np.log(errs), 1)[0]
    assert slope > 2.5


# ---------------------------------------------------------------------------------------------
# error estimate, truncation radius from the moments, assembly
# ---------------------------------------------------------------------------------------------
def _exact_eps(a):
    return lambda y, z: f00(y, z) + a * f1_sin(y, z)


@pytest.mark.parametrize("a", [0.3])
def test_error_estimate_within_factor_3_of_the_exact_error(a):
    """The eps source at g = 0 has the exact solution f00 + a f_1^(0,1) sin theta, whose u
    contains |q| q_z (not a polynomial): the FEM error is real and known. The estimate of
    the returned solution (from the 1.5x coarser solve) is within a factor 3 of it."""
    for tol in (1e-6, 1e-7):
        s = fem.solve(a=a, tol=tol, options=fem.SolveOptions(radius=30.0))
        err = _rel_l2(s, _exact_eps(a))
        assert s.converged and err <= tol
        assert err / 3 <= s.discretization_error <= 3 * err, (tol, s.discretization_error, err)


def test_moments_meet_tol_at_g0():
    """Radius from the moments reported: <q^2> = 6 and <|q|^4> = 5!/1! = 120 exactly at g = 0,
    and the radius chosen from the mass alone would leave more than tol of <q^2> outside."""
    tol = 1e-9
    s = fem.solve(g=0.0, tol=tol)
    assert abs(s.summary_moments()["mean_q2"] - 6.0) / 6.0 <= tol
    s4 = fem.solve(g=0.0, tol=tol, options=fem.SolveOptions(moment_order=4))
    q4 = s4.raw_moment(4, 0) + 2 * s4.raw_moment(2, 2) + s4.raw_moment(0, 4)
    assert abs(q4 - 120.0) / 120.0 <= tol
    assert abs(s4.summary_moments()["mean_q2"] - 6.0) / 6.0 <= tol
    assert s4.radius > s.radius > fem.choose_radius(0.0, 0.0, tol / 10)
    # the tail share of <q^2> at the mass-only radius is exp(-R)(R^3 + 3R^2 + 6R + 6)/6 > tol
    r0 = fem.choose_radius(0.0, 0.0, tol / 10)
    assert math.exp(-r0) * (r0**3 + 3 * r0**2 + 6 * r0 + 6) / 6 > tol


@pytest.mark.parametrize("n", [0, 2, 4])
def test_ellipse_radius_is_the_gaussian_moment_tail(n):
    from scipy.integrate import quad

    rx = domain.ellipse_radius(1e-9, n)
    share = quad(lambda x: x ** (n + 1) * math.exp(-x * x / 2), rx, np.inf)[0] / \
        quad(lambda x: x ** (n + 1) * math.exp(-x * x / 2), 0, np.inf)[0]
    assert abs(share - 1e-9) < 1e-12


@pytest.mark.parametrize("order", [2, 4])
def test_vectorised_assembly_equals_the_weak_form(order):
    from skfem import Basis, ElementTriP2, ElementTriP4

    m = fem.disk_mesh(6.0, h_max=1.2)
    b = Basis(m, (ElementTriP2 if order == 2 else ElementTriP4)(), intorder=2 * order)
    M = np.linalg.inv(fem.ou_covariance(1.0, 1.0))
    C = forms.drift_matrix(1.0, 1.0) - M
    wt = forms.weight(np.asarray(b.global_coordinates()), M)
    K1 = forms.factored_operator.assemble(b, wt=wt, c00=C[0, 0], c01=C[0, 1], c10=C[1, 0],
                                          c11=C[1, 1])
    K2 = forms.assemble_factored(b, wt, C)
    assert abs(K1 - K2).max() <= 1e-13 * abs(K1).max()


def _level_on(m, g=1.0, nu=1.0):
    st = setup.make_setup(g, nu, 0.0, 1e-6, fem.SolveOptions(
        radius=6.0, order=4, h_max=1.0, adapt=False, max_dofs=10**6, study_radius=False,
        domain="disk"))
    return adaptive._level(st, 1.0, msh=m)


def test_refinement_where_the_difference_lives():
    """The local refinement of the Richardson estimate: on a mesh and its uniform refinement
    (every triangle split in four) the ratio of the element areas is 4 at every quadrature
    point, so rho = 4 to rounding; and d is relative_l2_difference."""
    m = fem.disk_mesh(6.0, h_max=1.5, grading=0.6, tail=0.0)
    coarse, fine = _level_on(m), _level_on(m.refined())
    d, rho = estimate.difference_and_refinement(fine, coarse)
    assert abs(d / fem.relative_l2_difference(fine, coarse) - 1) <= 1e-12
    assert abs(rho - 4.0) <= 1e-10


@pytest.mark.slow
@pytest.mark.parametrize("g,nu,tols", [(1.0, 1.0, (1e-4, 1e-6, 1e-8)), (2.0, 1.0, (1e-7,)),
                                       (1.0, 2.0, (1e-7,)), (10.0, 1.0, (1e-3, 1e-5))])
def test_error_estimate_against_a_fine_reference(g, nu, tols):
    """solve(tol) as users call it: estimate within 3x of the error against a much finer P4
    solve on a larger domain (its own accuracy checked against a second fine solve)."""
    ell = fem.strong_shear(g, nu)
    R = None if ell else fem.choose_radius(g, nu, 1e-12, moment_order=2)
    h1, h2 = (0.35, 0.5) if ell else (0.25, 0.35)  # on the ellipse: isotropic spacing in q
    ref = fem.solve(g=g, nu=nu, tol=1e-12, options=fem.SolveOptions(radius=R, h_max=h1, grading=0.1, adapt=False, estimate=False, max_dofs=10**6))
    ref2 = fem.solve(g=g, nu=nu, tol=1e-12, options=fem.SolveOptions(radius=R, h_max=h2, grading=0.14, adapt=False, estimate=False, max_dofs=10**6))
    ref_acc = _rel_l2(ref2, ref)
    for tol in tols:
        s = fem.solve(g=g, nu=nu, tol=tol)
        err = _rel_l2(s, ref)
        assert err > 10 * ref_acc  # the reference resolves this error
        assert err / 3 <= s.error_estimate <= 3 * err, (tol, s.error_estimate, err)
        assert err <= tol
        # the reported moments meet tol too (<q_y q_z> relative to <q^2>, as moment_error)
        m, mr = s.summary_moments(), ref.summary_moments()
        for k in ("mean_abs_q", "mean_q2", "mean_qy_qz"):
            scale = abs(mr["mean_q2" if k == "mean_qy_qz" else k])
            assert abs(m[k] - mr[k]) / scale <= tol, (tol, k, m[k], mr[k])


# ---------------------------------------------------------------------------------------------
# the pieces of the method against slow references
# ---------------------------------------------------------------------------------------------
def test_estimate_uses_the_local_refinement():
    """The Richardson factor r/(1 - r), r = ratio^-k, takes rho, the refinement where the
    difference lives: above the dof-count ratio N_f/N_c, which the mesh's fixed parts (h_min,
    the caps) pull toward 1; and the estimate is the difference times that factor."""
    s = fem.solve(g=1.0, nu=1.0, tol=1e-6, options=fem.SolveOptions(radius=9.0))
    counts = s.dofs / s.timings["coarse_dofs"]
    rho = s.timings["refinement"]
    assert rho > counts > 1.0
    assert s.convergence_rate > 0 and s.discretization_error > 0


@pytest.mark.parametrize("kind", ["graded", "uniform"])
def test_trifinder_matches_matplotlib(kind):
    """The k-d tree point location returns matplotlib's triangle, or, for a point on an edge
    shared by two triangles, another triangle that contains it too; -1 exactly where
    matplotlib says outside."""
    from matplotlib.tri import Triangulation

    m = fem.disk_mesh(8.0, h_max=0.8, h_min=2e-3, kind=kind)
    rng = np.random.default_rng(3)
    r = np.concatenate([8.02 * np.sqrt(rng.random(20000)), 0.01 * rng.random(2000)])
    th = 2 * np.pi * rng.random(r.size)
    x, y = r * np.cos(th), r * np.sin(th)
    x[:200], y[:200] = m.p[0, :200], m.p[1, :200]  # vertices: on edges of several triangles
    mine = locate.TriFinder(m.p, m.t)(x, y)
    ref = np.asarray(Triangulation(m.p[0], m.p[1], m.t.T).get_trifinder()(x, y))
    assert np.array_equal(mine < 0, ref < 0) and (ref < 0).sum() > 50
    for i in np.flatnonzero(mine != ref):
        p0, p1, p2 = (m.p[:, m.t[j, mine[i]]] for j in range(3))
        lam = np.linalg.solve(np.column_stack([p1 - p0, p2 - p0]), np.array([x[i], y[i]]) - p0)
        assert lam.min() >= -1e-10 and lam.sum() <= 1 + 1e-10


def test_reduce_and_scale_equals_sliced_copies():
    import scipy.sparse as sp

    K = (sp.random(60, 60, density=0.15, random_state=4) + 5 * sp.eye(60)).tocsr()
    for i0 in (0, 23, 59):
        As, d, col0 = linear.reduce_and_scale(K, i0)
        keep = np.delete(np.arange(60), i0)
        Kr = K.toarray()[np.ix_(keep, keep)]
        dd = 1 / np.sqrt(np.abs(np.diag(Kr)))
        assert np.allclose(As.toarray(), dd[:, None] * Kr * dd[None, :], rtol=0, atol=1e-15)
        assert np.array_equal(col0, K.toarray()[keep, i0]) and np.allclose(d, dd, rtol=1e-15)


@pytest.mark.parametrize("g,nu,n", [(0.0, 0.0, 2), (0.0, 0.0, 4), (1.0, 1.0, 2), (10.0, 1.0, 0)])
def test_radius_closed_form_equals_the_bisection(g, nu, n):
    """The incomplete-gamma radius and a bisection over quadratures agree to the latter's
    accuracy, and its tail share is tol (checked by quadrature)."""
    R = fem.choose_radius(g, nu, 1e-9, moment_order=n)
    s2 = float(np.linalg.eigvalsh(fem.ou_covariance(g, nu)).max()) if nu > 0 else None
    coulomb = g == 0 or nu == 0
    lo, hi = 1.0, 10.0  # the slow reference: bisection over quadratures of the tail share
    while domain.tail_fraction(hi, s2, coulomb, n) > 1e-9:
        hi *= 1.5
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if domain.tail_fraction(mid, s2, coulomb, n) > 1e-9 else (lo, mid)
    assert abs(R / max(hi, 6.0) - 1) <= 1e-7
    share = domain.tail_fraction(R, s2, coulomb=coulomb, power=n)
    assert abs(share / 1e-9 - 1) <= 1e-5


# ---------------------------------------------------------------------------------------------
# observables
# ---------------------------------------------------------------------------------------------
def test_marginal_and_moments_at_g0():
    s = fem.solve(g=0.0, tol=1e-8)
    x = np.array([0.0, 0.5, 2.0])
    exact = np.where(x > 0, x * k1(np.where(x > 0, x, 1.0)), 1.0) / math.pi
    assert np.allclose(s.marginal("y", x), exact, rtol=1e-6, atol=1e-9)
    assert np.allclose(s.marginal("z", x), exact, rtol=1e-6, atol=1e-9)
    rm = s.rotated_moments(np.array([0.0, 0.3]), orders=(2, 4))
    assert np.allclose(rm["y2"], 3.0, rtol=1e-6) and np.allclose(rm["z4"], 45.0, rtol=1e-5)
    qy, qz, f = s.grid(11)
    assert f.shape == (11, 11) and np.isclose(f[5, 5], 1 / (2 * math.pi), rtol=1e-8)


def test_nu0_positive_g_flags_truncation():
    s = fem.solve(g=0.3, options=fem.SolveOptions(radius=10.0, order=3, adapt=False))
    assert not s.steady and "no steady state" in s.steady_reason
    assert len(s.radius_study) == 2
    assert s.radius_study[1]["mean_q2"] > s.radius_study[0]["mean_q2"]


# ---------------------------------------------------------------------------------------------
# input validation and the command line
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(g=math.nan), dict(nu=-1.0), dict(tol=0.0), dict(tol=-1e-3),
                                dict(g=201.0), dict(nu=1e5), dict(a=2e4)])
def test_bad_input(kw):
    with pytest.raises(ParameterError) as e:
        fem.solve(**kw)
    name = next(iter(kw))
    assert f"parameter '{name}'" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("kw", [dict(order=9), dict(order=0), dict(radius=0.5),
                                dict(formulation="x"), dict(mesh="y"), dict(h_max=0.0),
                                dict(h_min=-1.0), dict(grading=0.0), dict(intorder=20),
                                dict(weight="z"), dict(max_dofs=99), dict(max_seconds=0.0),
                                dict(refine=5), dict(tail=3.0), dict(domain="square"),
                                dict(moment_order=13), dict(adapt=1), dict(progress="yes"),
                                dict(shear_source=math.inf)])
def test_solve_options_refuse_each_bad_field(kw):
    """Each SolveOptions field is checked where it is made: one line naming the field, the
    value and the valid range."""
    name, value = next(iter(kw.items()))
    with pytest.raises(ParameterError) as e:
        fem.SolveOptions(**kw)
    msg = str(e.value)
    assert f"parameter '{name}'" in msg and repr(value) in msg and "valid" in msg
    assert "\n" not in msg
    with pytest.raises(ParameterError, match="options"):
        fem.solve(1.0, 1.0, options=kw)


def test_solve_options_are_frozen():
    o = fem.SolveOptions(order=3)
    with pytest.raises(AttributeError):
        o.order = 4
    assert o.replace(order=5).order == 5 and o.order == 3


def test_too_coarse_mesh():
    with pytest.raises(ParameterError):
        fem.disk_mesh(2.0, h_max=1.5)
    with pytest.raises(ParameterError, match="too coarse"):
        fem.solve(g=0.5, nu=1.0, options=fem.SolveOptions(radius=10.0, h_max=6.0))


def test_unreachable_tolerance_says_what_to_change():
    with pytest.warns(RuntimeWarning, match="max_dofs"):
        s = fem.solve(g=1.0, nu=1.0, tol=1e-9, options=fem.SolveOptions(order=2, max_dofs=3000))
    assert not s.converged and "max_dofs" in s.message


def test_cli_solve_json(cli):
    r = cli("kramers", "solve", "--g", "0.5", "--nu", "1", "--tol", "1e-6", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for k in ("mass", "min_f", "dofs", "seconds", "error_estimate", "radius", "boundary_term",
              "steady", "steady_reason"):
        assert k in d
    assert set(d["moments"]) >= {"mean_abs_q", "mean_q2", "mean_qy_qz"}
    assert d["steady"] is True and abs(d["mass"] - 1) < 1e-10


def test_cli_bad_input(cli):
    r = cli("kramers", "solve", "--g", "nan", "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    r = cli("kramers", "solve", "--g", "0", "--nu", "-1", "--json")
    assert r.returncode == 2 and "nu" in r.stderr


# ---------------------------------------------------------------------------------------------
# the budgets, and the ends of the ranges
# ---------------------------------------------------------------------------------------------
def test_strong_shear_without_drag_returns_within_a_small_budget():
    """nu = 0, g = 20: no steady state, and a drift the meshes hardly resolve. With a budget of
    3 s the solve ends soon after it, with steady False, or refuses in one line naming the
    budget (where f only oscillates); it never runs on silently."""
    import time

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            s = fem.solve(20.0, 0.0, tol=0.1, options=fem.SolveOptions(max_seconds=3.0))
        except ParameterError as e:
            assert ("max_seconds" in str(e) or "max_dofs" in str(e)) and "\n" not in str(e)
        else:
            assert s.steady is False and not s.converged
    assert time.perf_counter() - t0 < 20.0


def test_the_budget_predicts_from_the_levels_seen():
    """t ~ N^k with k from the two largest levels (at least 1.5): a level whose time grew
    steeply predicts a steep next one."""
    st = setup.make_setup(1.0, 1.0, 0.0, 1e-6, fem.SolveOptions(max_seconds=10.0))
    b = adaptive._Budget(st, t_start=0.0)
    assert b.predict(1000) == 0.0
    b.record(1000, 1.0)
    assert abs(b.predict(4000) - 8.0) < 1e-12  # k = 1.5
    b.record(2000, 16.0)  # k = 4 between the two
    assert abs(b.predict(4000) - 16.0 * 2.0**4) < 1e-9


def test_strong_drag_at_the_top_of_its_range():
    """nu = 1e4 (the top of nu's range), g = 0: the Gaussian is 0.01 wide; the radius follows
    it (30 standard deviations) and the answer is the closed form's."""
    from scipy.integrate import quad

    nu = 1e4
    s = fem.solve(0.0, nu, tol=1e-6)
    z = quad(lambda r: r * math.exp(-r - nu * r * r / 2), 0, 1, epsabs=0, epsrel=1e-13)[0]
    q2 = quad(lambda r: r**3 * math.exp(-r - nu * r * r / 2), 0, 1, epsabs=0, epsrel=1e-13)[0] / z
    assert s.converged and s.radius < 1.0 and abs(s.mass - 1) < 1e-10
    assert abs(s.summary_moments()["mean_q2"] / q2 - 1) < 1e-6
    s = fem.solve(200.0, nu, tol=1e-6)
    assert s.converged and abs(s.summary_moments()["mean_q2"] / q2 - 1) < 1e-3


def test_cli_json_keeps_native_output_off_stdout(capfd):
    """Under --json whatever native code writes to file descriptor 1 goes to stderr."""
    import os

    from kramers import cli

    with cli._stdout_to_stderr(True):
        os.write(1, b"native text\n")
    out, err = capfd.readouterr()
    assert out == "" and "native text" in err


def test_cli_strong_drag_json_is_one_object(cli):
    r = cli("kramers", "solve", "--nu", "1e4", "--tol", "1e-6", "--json")
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.strip().splitlines()) == 1 and json.loads(r.stdout)["converged"] is True


@pytest.mark.slow
def test_cli_top_of_the_drag_range_at_the_default_tol(cli):
    """``kramers solve --nu 1e4 --json``: an answer (the moments meet 1e-7, not the default 1e-8:
    the cone at q = 0 is 5 h_min wide) and nothing but the JSON object on stdout."""
    r = cli("kramers", "solve", "--nu", "1e4", "--json", timeout=120)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert len(r.stdout.strip().splitlines()) == 1 and abs(d["mass"] - 1) < 1e-10
    assert d["error_estimate"] < 1e-8 and "'g'" not in r.stderr


def test_cli_strong_shear_without_drag_within_its_budget(cli):
    """``kramers solve --g 200 --tol 0.1`` with a 5 s budget: an answer with steady false (or a
    one-line refusal naming the budget) soon after the budget, never a silent run."""
    r = cli("kramers", "solve", "--g", "200", "--tol", "0.1", "--max-seconds", "5", "--json",
            timeout=60)
    if r.returncode == 0:
        d = json.loads(r.stdout)
        assert d["steady"] is False and d["seconds"] < 20
    else:
        assert r.returncode == 2 and ("max_seconds" in r.stderr or "max_dofs" in r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


# ---------------------------------------------------------------------------------------------
# large shear with drag, and the analytic module
# ---------------------------------------------------------------------------------------------
def test_large_g_with_drag_positive_and_identity():
    """g = 10, nu = 1: ellipse domain aligned with the sheared tail; no oscillations."""
    s = fem.solve(g=10.0, nu=1.0, options=fem.SolveOptions(h_max=1.0, grading=0.3, adapt=False, estimate=False))
    assert s.domain == "ellipse" and s.steady
    assert s.min_f >= -1e-10 * s.max_f
    assert abs(s.identity_residual) < 1e-8 and abs(s.mass - 1) < 1e-12
    assert s.truncation_error < 1e-8
    # the shear makes <q_y q_z> negative and <q_y^2> > <q_z^2>
    assert s.raw_moment(1, 1) < 0 and s.raw_moment(2, 0) > s.raw_moment(0, 2)


def test_ellipse_mesh_covers_the_ellipse_isotropically():
    """ellipse_mesh: vertices inside |L^-1 q| <= rx, boundary vertices on it, the polygon's
    area that of the ellipse up to the inscribed-polygon defect, counter-clockwise triangles,
    symmetric under q -> -q, and triangles that are not stretched along the sheared axis
    (the linear image of a disk mesh has aspect ratios ~ sqrt(lambda_max/lambda_min) = 10)."""
    Sig = fem.ou_covariance(10.0, 1.0)
    L = np.linalg.cholesky(Sig)
    rx = 6.0
    m = fem.ellipse_mesh(L, rx, h_max=1.0, h_min=2e-3, grading=0.3)
    x = np.linalg.solve(L, m.p)
    r = np.sqrt((x**2).sum(0))
    assert r.max() <= rx * (1 + 1e-12)
    b = m.boundary_nodes()
    assert np.allclose(r[b], rx, rtol=1e-12)
    area = mesh.triangle_areas(m)  # (skfem sorts the vertices of each triangle)
    assert area.min() > 1e-8
    exact = math.pi * rx**2 * math.sqrt(np.linalg.det(Sig))
    assert 0 < 1 - area.sum() / exact < 1e-2
    key = lambda p: {tuple(v) for v in np.round(p.T, 9)}  # noqa: E731
    assert key(m.p) == key(-m.p)
    e = [np.sqrt(((m.p[:, m.t[i]] - m.p[:, m.t[(i + 1) % 3]]) ** 2).sum(0)) for i in range(3)]
    longest = np.max(e, axis=0)
    aspect = longest**2 / (2 * area)  # longest edge over the height on it
    inner = r[m.t].max(0) < 0.9 * rx  # away from the boundary, where the rings are cut
    assert np.median(aspect[inner]) < 1.6 and np.quantile(aspect[inner], 0.99) < 4


def test_first_mesh_fits_max_dofs_unless_h_max_is_given():
    """An automatic first mesh is coarsened until its dofs (counted from the mesh before
    assembling) fit max_dofs; an explicit h_max is the mesh asked for, whatever max_dofs."""
    o = fem.SolveOptions(radius=10.0, adapt=False, estimate=False)
    big = fem.solve(1.0, 1.0, options=o.replace(h_max=0.7, max_dofs=10**6))
    assert fem.solve(1.0, 1.0, options=o.replace(h_max=0.7, max_dofs=2000)).dofs == big.dofs > 2000
    auto = fem.solve(1.0, 1.0, tol=1e-8, options=o.replace(max_dofs=6000))
    assert 3000 < auto.dofs <= 6000 < fem.solve(1.0, 1.0, tol=1e-8, options=o).dofs


def test_error_estimate_at_large_shear_on_the_isotropic_ellipse_mesh():
    """(g, nu) = (10, 1), tol 1e-3: the estimate from the 1.5x coarser solve is within 3x of
    the difference to a solve with > 6x the dofs (whose own error is > 100x smaller, e ~ N^-2.7)."""
    s = fem.solve(g=10.0, nu=1.0, tol=1e-3)
    fine = fem.solve(g=10.0, nu=1.0, options=fem.SolveOptions(radius=s.radius, h_max=0.5, grading=0.15, adapt=False, estimate=False))
    assert fine.dofs > 6 * s.dofs and s.domain == fine.domain == "ellipse"
    err = fem.relative_l2_difference(s, fine)
    assert s.converged and err <= 1e-3
    assert err / 3 <= s.discretization_error <= 3 * err, (s.discretization_error, err)


def test_against_perturbative_solution():
    """FEM - PerturbativeSolution(g, a) is O(g^2 + a^2): halving both quarters the difference."""
    diffs, mdiffs = [], []
    eps = [0.02, 0.01]
    th = np.linspace(0.1, math.pi - 0.1, 7)
    for e in eps:
        s = fem.solve(g=e, a=e, options=fem.SolveOptions(radius=16.0, order=4, adapt=False, study_radius=False))
        p = analytic.PerturbativeSolution(g=e, a=e)
        diffs.append(_rel_l2(s, p.evaluate))
        mdiffs.append(np.abs(s.moment(3, th, "y") - p.closed_form_moment(3, th, "y")).max())
    rate = math.log(diffs[0] / diffs[1]) / math.log(2)
    assert 1.7 < rate < 2.3
    mrate = math.log(mdiffs[0] / mdiffs[1]) / math.log(2)
    assert 1.6 < mrate < 2.4


def test_solve_scene_free_preset():
    from kramers.scene import TracerScene

    s = fem.solve_scene(TracerScene.preset("free"), tol=1e-8)
    assert s.model.startswith("closed-form") and _rel_l2(s, f00) < 1e-8


def test_bench_naive_peer_converges_to_the_closed_form():
    """The bench's naive peer (plain P2, uniform disk, bordered unit mass) solves the same
    problem: at g = 0 its error against exp(-|q|)/Z falls with h."""
    from kramers import bench

    ref = (lambda y, z: fem.exact_g0(y, z, 0.0, 8.0))
    e1, e2 = (bench._naive_error(bench.naive_p2(0.0, 0.0, 8.0, h), ref) for h in (1.0, 0.5))
    assert e2 < e1 / 2 and e2 < 0.02


@pytest.mark.slow
def test_bench_quick_writes_table_and_png(tmp_path):
    from kramers import bench

    r = bench.run(png=str(tmp_path / "b.png"), quick=True, baseline=None)
    assert (tmp_path / "b.png").stat().st_size > 1000
    assert bench.NAIVE in r["table"]
    # the factored solve beats the naive peer's best error at every case
    for key, s in r["record"]["summary"].items():
        assert s["best_error"] < s.get("naive_best", {"error": 1.0})["error"], key
    # the record round-trips and prints beside itself at speed 1
    path = bench.write_record(tmp_path / "rec.json", r["record"])
    text = bench.compare(r["record"], bench.load_record(path))
    assert " 1.00x" in text and "not in the record" not in text


# ---------------------------------------------------------------------------------------------
# the layout of the package: kramers.fem in the order of the method, no cycles, no hidden imports
# ---------------------------------------------------------------------------------------------
FEM_ORDER = ("mesh", "domain", "locate", "linear", "solution", "estimate", "options", "setup",
             "adaptive", "affine")


def _kramers_imports() -> dict:
    """module -> [(imported kramers module, is it function-local)] for every kramers module."""
    import ast
    from pathlib import Path

    root = Path(fem.__file__).resolve().parents[2]
    mods = {}
    for path in sorted((root / "kramers").rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    out = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text())
        top = {id(n) for n in tree.body}
        found = []
        for n in ast.walk(tree):
            if isinstance(n, ast.Import):
                targets = [a.name for a in n.names]
            elif isinstance(n, ast.ImportFrom) and n.module:
                targets = [f"{n.module}.{a.name}" if f"{n.module}.{a.name}" in mods else n.module
                           for a in n.names]
            else:
                continue
            found += [(t, id(n) not in top) for t in targets if t.split(".")[0] == "kramers"]
        out[name] = found
    return out


def test_no_function_local_imports_of_kramers_modules_but_the_declared_ones():
    from kramers import cli

    local = {(m, t) for m, found in _kramers_imports().items() for t, loc in found if loc}
    assert local == {("kramers.cli", t) for t in cli.DEFERRED_IMPORTS}, local


def test_kramers_has_no_import_cycles():
    graph = {m: {t for t, _ in found if t != m} for m, found in _kramers_imports().items()}
    graph = {m: {t for t in ts if t in graph and not m.startswith(t + ".") and t != "kramers"}
             for m, ts in graph.items()}  # a package's __init__ is not an edge of its submodule
    state = {}

    def visit(m, path):
        state[m] = 1
        for t in graph[m]:
            assert state.get(t) != 1, " -> ".join([*path, m, t])
            if t not in state:
                visit(t, [*path, m])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [])


def test_fem_modules_import_only_those_before_them():
    imports = _kramers_imports()
    assert set(FEM_ORDER) == {m.split(".")[-1] for m in imports if m.startswith("kramers.fem.")}
    for i, name in enumerate(FEM_ORDER):
        used = {t.split(".")[2] for t, _ in imports[f"kramers.fem.{name}"]
                if t.startswith("kramers.fem.")}
        assert used <= set(FEM_ORDER[:i]), (name, used - set(FEM_ORDER[:i]))
    # the package's __init__ only re-exports
    import ast
    tree = ast.parse(open(fem.__file__).read())
    assert all(isinstance(n, (ast.Expr, ast.ImportFrom, ast.Assign)) for n in tree.body)
    assert [n.targets[0].id for n in tree.body if isinstance(n, ast.Assign)] == ["__all__"]
