"""The perturbative solution (kramers.analytic) verified term by term, and the paper's errata.

Each test named in docs/errata.md proves one entry there. Paper equations are quoted by label.
"""

import json
import math

import mpmath as mp
import numpy as np
import pytest
import sympy as sp
from scipy import integrate, special

from kramers.analytic import PerturbativeSolution, f00, f1_01, f2_10, radial_moment
from kramers.observables import PolarQuadrature, gauss_legendre_panels, polar_moment, summary_moments
from kramers.scene import TracerScene, kappa_from_temperature
from powdershear import ParameterError

Q = sp.symbols("q", positive=True)
PHI = sp.symbols("phi", real=True)
E = sp.exp(-Q)


def radial_operator(h, n):
    """The n-th Fourier mode of L = div(q/|q| .) + Laplacian in polar coordinates (q-units)."""
    return h / Q + sp.diff(h, Q) + sp.diff(h, Q, 2) + sp.diff(h, Q) / Q - n**2 * h / Q**2


# the interface preset of the paper (Sec. III B): kappa = 1.3 (see the mu erratum), D = 5.2, ...
SCENE = TracerScene.preset("interface-tracer")


# ---------------------------------------------------------------------------------------------
# units: the reduction of docs/units.md
# ---------------------------------------------------------------------------------------------
def test_dimensionless_reduction_of_the_kramers_operator():
    """Physical L_p f = gd p_z df/dp_y + mu F0 div(p/|p| f) + D Lap f with f = kappa^2 F(kappa p)
    equals D kappa^4 [g q_z dF/dq_y + div(q/|q| F) + Lap F] at q = kappa p, g = gd / (D kappa^2)."""
    py, pz = sp.symbols("p_y p_z", real=True)
    kap, D, gd = sp.symbols("kappa D gammadot", positive=True)
    c = sp.symbols("c1:6", real=True)
    qy, qz = sp.symbols("q_y q_z", real=True)
    F = sp.exp(-c[0] * qy**2 - c[1] * qz**2 + c[2] * qy * qz + c[3] * qy) * (1 + c[4] * qy**3 * qz)
    muF0 = kap * D
    f = kap**2 * F.subs({qy: kap * py, qz: kap * pz}, simultaneous=True)
    p = sp.sqrt(py**2 + pz**2)
    Lp = (gd * pz * sp.diff(f, py) + muF0 * (sp.diff(py / p * f, py) + sp.diff(pz / p * f, pz))
          + D * (sp.diff(f, py, 2) + sp.diff(f, pz, 2)))
    q = sp.sqrt(qy**2 + qz**2)
    g = gd / (D * kap**2)
    Lq = g * qz * sp.diff(F, qy) + sp.diff(qy / q * F, qy) + sp.diff(qz / q * F, qz) + sp.diff(F, qy, 2) + sp.diff(F, qz, 2)
    rhs = D * kap**4 * Lq.subs({qy: kap * py, qz: kap * pz}, simultaneous=True)
    pts = [dict(zip((py, pz, kap, D, gd, *c), map(sp.Rational, map(str, vals)), strict=True)) for vals in
           [(0.3, -0.7, 1.3, 5.2, 0.63, 0.4, 0.6, 0.1, -0.2, 0.3),
            (1.1, 0.2, 0.7, 2.0, -1.5, 0.2, 0.3, -0.3, 0.5, -0.7)]]
    for pt in pts:
        lhs_v, rhs_v = sp.N(Lp.subs(pt), 30), sp.N(rhs.subs(pt), 30)
        assert abs(lhs_v - rhs_v) < 1e-25 * (1 + abs(lhs_v))
        assert abs(lhs_v) > 1e-3  # not a trivial 0 = 0


def test_gradient_source_from_eq_1st01_uses_2_over_kappa():
    """Eq. (1st01) with f00 = kappa(n,T)^2 exp(-kappa p)/(2 pi) and A of Eq. (def_A) gives the
    source A (p^2 - 2 p / kappa) f00 sin(theta): Eq. (f01_1) is right, Eq. (f01)'s 2/lambda is not."""
    n, T, p, th = sp.symbols("n T p theta", positive=True)
    m, D, sig, n0, T0, lam = sp.symbols("m D sigma n_0 T_0 lambda", positive=True)
    kap = sp.Function("kappa")(n, T)
    f00p = kap**2 / (2 * sp.pi) * sp.exp(-kap * p)
    pz = p * sp.sin(th)
    lhs = -pz / (m * D) * (n0 / sig * sp.diff(f00p, n) - T0 / sig * sp.diff(f00p, T))
    A = n0 / (m * sig * D) * sp.diff(kap, n) - T0 / (m * sig * D) * sp.diff(kap, T)
    right = A * (p**2 - 2 * p / kap) * f00p * sp.sin(th)
    printed = A * (p**2 - 2 * p / lam) * f00p * sp.sin(th)
    assert sp.simplify(lhs - right) == 0
    assert sp.simplify(lhs - printed) != 0
    # in q-units (q = kappa p, F = f / kappa^2, a = eps A / kappa^4) the source is a q_z (q - 2) F00
    k, eps, Aval, q = sp.symbols("k eps A q", positive=True)
    src_p = eps * D * Aval * (p**2 - 2 * p / k) * k**2 / (2 * sp.pi) * sp.exp(-k * p) * sp.sin(th)
    src_q = (src_p / (D * k**4)).subs(p, q / k)  # L_p [k^2 F(k p)] = D k^4 (L_q F)(k p)
    assert sp.simplify(src_q - eps * Aval / k**4 * q * sp.sin(th) * (q - 2) * sp.exp(-q) / (2 * sp.pi)) == 0


def test_shear_source_needs_1_over_t0_in_eq_1st10():
    """-(gd/D) p_z df00/dp_y with gd = gd* / t0 is gd* kappa p f00 sin 2theta / (2 D t0), Eq. (f10);
    the printed Eq. (1st10), -(p_z/D) df00/dp_y per unit gd*, is t0 times larger."""
    py, pz, kap, D, t0 = sp.symbols("p_y p_z kappa D t_0", positive=True)
    p = sp.sqrt(py**2 + pz**2)
    f00p = kap**2 / (2 * sp.pi) * sp.exp(-kap * p)
    correct = -(1 / (D * t0)) * pz * sp.diff(f00p, py)
    eq_f10 = kap / (2 * D * t0) * p * f00p * (2 * py * pz / p**2)  # sin 2theta = 2 p_y p_z / p^2
    printed = -(pz / D) * sp.diff(f00p, py)
    assert sp.simplify(correct - eq_f10) == 0
    assert sp.simplify(printed / eq_f10) == t0


# ---------------------------------------------------------------------------------------------
# each order solves its equation
# ---------------------------------------------------------------------------------------------
def test_each_order_solves_its_polar_equation():
    """Eqs. (0th), (f01_1), (f10_2) in q-units: L0 f00 = 0, L1 f1 = (q^2 - 2q) f00, L2 f2 = q f00 / 2."""
    F00 = E / (2 * sp.pi)
    F1 = -Q * (3 + Q + Q**2) * E / (6 * sp.pi)
    F2 = -Q**2 * E / (8 * sp.pi)
    assert sp.simplify(radial_operator(F00, 0)) == 0
    assert sp.simplify(radial_operator(F1, 1) - (Q**2 - 2 * Q) * F00) == 0
    assert sp.simplify(radial_operator(F2, 2) - Q * F00 / 2) == 0
    # the module's functions are these expressions
    qs = np.array([0.0, 0.3, 2.0, 7.5])
    for expr, fn in ((F00, f00), (F1, f1_01), (F2, f2_10)):
        np.testing.assert_allclose(fn(qs), [float(expr.subs(Q, v)) for v in qs], rtol=1e-14, atol=1e-300)


def test_cartesian_form_solves_the_2d_equation_to_first_order():
    """Independent of the polar reduction: the 2D operator g q_z d/dq_y + div(q/|q| .) + Lap
    applied to the Cartesian Eq. (cartesian) (psi = 0) minus the source a q_z (q - 2) f00 is
    O(g^2, a g): its value and first derivatives in a and g vanish at a = g = 0 (30 digits)."""
    qy, qz = sp.symbols("q_y q_z", real=True)
    a, g = sp.symbols("a g", real=True)
    q = sp.sqrt(qy**2 + qz**2)
    f0 = sp.exp(-q) / (2 * sp.pi)
    f = f0 * (1 + a / 3 * (3 + q + q**2) * (-qz) + g / 4 * (-2 * qy * qz))
    R = (g * qz * sp.diff(f, qy) + sp.diff(qy / q * f, qy) + sp.diff(qz / q * f, qz)
         + sp.diff(f, qy, 2) + sp.diff(f, qz, 2) - a * qz * (q - 2) * f0)
    parts = {"zeroth": R.subs({a: 0, g: 0}), "d/da": sp.diff(R, a).subs({a: 0, g: 0}),
             "d/dg": sp.diff(R, g).subs({a: 0, g: 0})}
    second = sp.diff(R, g, 2)  # the truncation: nonzero at second order
    for y, z in [(0.37, -1.2), (2.5, 0.8), (-0.05, 3.3), (-4.0, -2.2)]:
        y, z = sp.Rational(str(y)), sp.Rational(str(z))
        for name, expr in parts.items():
            v = sp.N(expr.subs({qy: y, qz: z}), 30)
            assert abs(v) < 1e-25, name
        assert abs(sp.N(second.subs({qy: y, qz: z}), 20)) > 1e-4


def test_cartesian_and_polar_forms_agree_and_psi_rotates():
    """Eq. (cartesian) = Eq. (f_per) with theta -> theta - psi (Eq. (f_pypz), verified correct)."""
    rng = np.random.default_rng(3)
    qy, qz = rng.normal(size=(2, 200)) * 3
    for g, a, psi in [(0.2, 0.03, 0.0), (-0.1, 0.05, 2 * np.pi / 9), (0.3, -0.02, -2.0)]:
        s = PerturbativeSolution(g=g, a=a, psi=psi)
        np.testing.assert_allclose(s.evaluate(qy, qz), s.evaluate_polar(np.hypot(qy, qz), np.arctan2(qz, qy)),
                                   rtol=1e-13, atol=1e-16)
        s0 = PerturbativeSolution(g=g, a=a, psi=0.0)
        c, sn = math.cos(psi), math.sin(psi)
        np.testing.assert_allclose(s.evaluate(qy, qz), s0.evaluate(c * qy + sn * qz, -sn * qy + c * qz),
                                   rtol=1e-13, atol=1e-16)


def test_other_fourier_terms_have_no_source():
    """The first-order sources have one harmonic each (sin phi for a, sin 2phi for g): every other
    mode, cos(n phi) included, solves the homogeneous equation (see test_homogeneous_solutions_*)."""
    src_a = Q * sp.sin(PHI) * (Q - 2) * E / (2 * sp.pi)
    src_g = Q * sp.sin(2 * PHI) * E / (4 * sp.pi)  # = -q_z d f00/d q_y
    assert sp.simplify(src_g - (-(Q * sp.sin(PHI)) * (-sp.cos(PHI)) * E / (2 * sp.pi))) == 0
    for src, keep in ((src_a, ("sin", 1)), (src_g, ("sin", 2))):
        for n in range(0, 5):
            for kind, basis in (("cos", sp.cos(n * PHI)), ("sin", sp.sin(n * PHI))):
                coeff = sp.integrate(src * basis, (PHI, 0, 2 * sp.pi))
                if (kind, n) == keep:
                    assert sp.simplify(coeff) != 0
                else:
                    assert sp.simplify(coeff) == 0


# ---------------------------------------------------------------------------------------------
# App. D: the printed general solutions and constants
# ---------------------------------------------------------------------------------------------
def test_app_d_general_solution_of_f1():
    """f_1^(0,1) = C11/p + C12 (1 + kp)/(k^2 p) - (A/6pi)(6 + 6kp + 3k^2p^2 + k^3p^3 + k^4p^4)/(k^3 p) e^{-kp}:
    1/p and the particular part are right; (1 + kp)/(k^2 p) is NOT a homogeneous solution, its
    exp(-kp) is missing; with it and C12 = A/(pi k) the final f_1^(0,1) follows."""
    assert sp.simplify(radial_operator(1 / Q, 1)) == 0
    assert sp.simplify(radial_operator((1 + Q) / Q, 1)) != 0  # printed
    assert sp.simplify(radial_operator((1 + Q) * E / Q, 1)) == 0  # corrected
    # physical units: source (A k^2 / 2pi)(p^2 - 2p/k) e^{-kp}, Eq. (f01_1)
    p, k, A = sp.symbols("p kappa A", positive=True)

    def Lp(h, n):
        return k * (h / p + sp.diff(h, p)) + sp.diff(h, p, 2) + sp.diff(h, p) / p - n**2 * h / p**2

    part = -A / (6 * sp.pi) * (6 + 6 * k * p + 3 * k**2 * p**2 + k**3 * p**3 + k**4 * p**4) / (k**3 * p) * sp.exp(-k * p)
    src = A * k**2 / (2 * sp.pi) * (p**2 - 2 * p / k) * sp.exp(-k * p)
    assert sp.simplify(Lp(part, 1) - src) == 0
    # "finite at p = 0 and approach zero for large p" does not fix C11: C11/p -> 0, yet q * (1/q) -> 1,
    # so C11/p has infinite mass in 2D; normalisability (not decay) sets C11 = 0
    assert sp.limit(Q * (1 / Q), Q, sp.oo) == 1
    C12 = A / (sp.pi * k)
    final = -A / (6 * sp.pi * k) * p * (3 + k * p + k**2 * p**2) * sp.exp(-k * p)
    assert sp.simplify(C12 * (1 + k * p) / (k**2 * p) * sp.exp(-k * p) + part - final) == 0
    assert sp.simplify(C12 * (1 + k * p) / (k**2 * p) + part - final) != 0  # as printed: no


def test_app_d_general_solution_of_f2():
    """f_2^(1,0) = C23 (3 - kp)/p^2 + C24 (6 + 4kp + k^2p^2)/(k^4 p^2) e^{-kp}
    + (1/8pi D t0)(72 + 48kp + 12k^2p^2 - k^4p^4)/(k^2 p^2) e^{-kp}: all right, and C24 = -3k^2/(2pi D t0)
    gives the final f_2^(1,0) = -k^2 p^2 e^{-kp}/(8 pi D t0)."""
    p, k, D, t0 = sp.symbols("p kappa D t_0", positive=True)

    def Lp(h, n):
        return k * (h / p + sp.diff(h, p)) + sp.diff(h, p, 2) + sp.diff(h, p) / p - n**2 * h / p**2

    h1 = (3 - k * p) / p**2
    h2 = (6 + 4 * k * p + k**2 * p**2) / (k**4 * p**2) * sp.exp(-k * p)
    part = (72 + 48 * k * p + 12 * k**2 * p**2 - k**4 * p**4) / (8 * sp.pi * D * t0 * k**2 * p**2) * sp.exp(-k * p)
    assert sp.simplify(Lp(h1, 2)) == 0 and sp.simplify(Lp(h2, 2)) == 0
    assert sp.simplify(Lp(part, 2) - k**3 / (4 * sp.pi * D * t0) * p * sp.exp(-k * p)) == 0
    assert sp.limit(Q * (3 - Q) / Q**2, Q, sp.oo) == -1  # C23 term decays like -1/q: infinite mass
    C24 = -3 * k**2 / (2 * sp.pi * D * t0)
    assert sp.simplify(C24 * h2 + part + k**2 * p**2 * sp.exp(-k * p) / (8 * sp.pi * D * t0)) == 0


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_homogeneous_solutions_kummer_not_laguerre(n):
    """For n != 1 (n != 2) the paper writes C (kp)^n e^{-kp} U(n, 2n+1, kp) + C' (kp)^n e^{-kp} L_{-n}^{2n}(kp).
    The U solution is right; L_{-n}^{2n} = binom(n, -n) 1F1(n; 2n+1; x) vanishes identically, so the
    second solution is q^n e^{-q} M(n, 2n+1, q). Checked with 30-digit mpmath residuals."""
    mp.mp.dps = 30
    try:
        for name, w in (("U", lambda x: mp.hyperu(n, 2 * n + 1, x)), ("M", lambda x: mp.hyp1f1(n, 2 * n + 1, x))):
            h = lambda x, w=w: x**n * mp.exp(-x) * w(x)
            for x in (mp.mpf("0.4"), mp.mpf("1.7"), mp.mpf(6)):
                r = h(x) / x + mp.diff(h, x) + mp.diff(h, x, 2) + mp.diff(h, x) / x - n**2 * h(x) / x**2
                assert abs(r) < mp.mpf(10) ** -20 * (abs(h(x)) + 1), name
        for x in (0.3, 1.0, 5.0):
            assert mp.laguerre(-n, 2 * n, x) == 0
        # boundary conditions: M is regular at 0 (~ q^n) yet decays only like Gamma(2n+1)/Gamma(n) / q,
        # so "approach zero for large p" does not exclude it -- integrability does; U ~ q^-n at 0.
        big = mp.mpf(400)
        qM = big * big**n * mp.exp(-big) * mp.hyp1f1(n, 2 * n + 1, big)
        assert abs(qM / (mp.gamma(2 * n + 1) / mp.gamma(n)) - 1) < 0.05
        small = mp.mpf("1e-8")
        qU = small**n * small**n * mp.exp(-small) * mp.hyperu(n, 2 * n + 1, small)
        assert abs(qU / (mp.gamma(2 * n) / mp.gamma(n)) - 1) < 1e-6
    finally:
        mp.mp.dps = 15


def test_zeroth_order_general_solution():
    """Eq. (f_00): C1 e^{-kp} + C2 e^{-kp} Ei(kp) solves Eq. (0th); Ei(x) = -int_{-x}^inf e^{-t}/t dt."""
    assert sp.simplify(radial_operator(E * sp.Ei(Q), 0)) == 0
    assert sp.simplify(radial_operator(E, 0)) == 0
    x = 1.3
    # principal value: with s = -t, Ei(x) = int_{-inf}^{-x} e^s/s ds + int_0^x 2 sinh(s)/s ds
    pv = mp.quad(lambda t: mp.exp(t) / t, [-mp.inf, -x]) + mp.quad(lambda t: 2 * mp.sinh(t) / t, [0, x])
    assert float(mp.ei(x)) == pytest.approx(float(pv), rel=1e-10)


# ---------------------------------------------------------------------------------------------
# normalisation, moments, the kappa-D-T relation
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("g,a,psi", [(0.0, 0.0, 0.0), (0.1, 0.02, 0.7), (-0.3, 0.05, -1.1)])
def test_normalisation_and_summary(g, a, psi):
    s = PerturbativeSolution(g=g, a=a, psi=psi)
    quad = s.summary_moments()
    closed = s.closed_form_summary()
    for k in closed:
        assert quad[k] == pytest.approx(closed[k], rel=1e-12, abs=1e-13), k
    assert float(s.closed_form_moment(0, 0.3)) == pytest.approx(1.0, abs=1e-15)


def test_zeroth_order_moments():
    """<q_y^2> = 3, <q_y^4> = 45, <|q|> = 2, <q^2> = 6 of exp(-q)/(2 pi), against mpmath."""
    s = PerturbativeSolution()
    mp.mp.dps = 20
    for n in (2, 4, 6):
        exact = mp.quad(lambda r, n=n: r ** (n + 1) * mp.exp(-r), [0, mp.inf]) * mp.quad(
            lambda t, n=n: mp.cos(t) ** n, [0, 2 * mp.pi]) / (2 * mp.pi)
        assert float(s.closed_form_moment(n, 0.4)) == pytest.approx(float(exact), rel=1e-14)
        assert float(s.moment(n, 0.4, "z")) == pytest.approx(float(exact), rel=1e-12)
    mp.mp.dps = 15
    assert float(s.closed_form_moment(2, 0.0)) == 3.0 and float(s.closed_form_moment(4, 1.0, "z")) == 45.0


def test_kappa_temperature_diffusion_relation():
    """FDR D = mu F0 sqrt(m T/(d + 1)) <=> kappa = sqrt((d+1)/(m T)): in d dimensions exp(-kappa p)
    has <p_x^2>/m = (d + 1)/(m kappa^2) = T; in 2D kappa = sqrt(3/(m T)) as in kramers/scene.py."""
    m, T = 1.7, 0.9
    for d in (1, 2, 3):
        kap = math.sqrt((d + 1) / (m * T))
        num = integrate.quad(lambda r, d=d, kap=kap: r ** (d + 1) * math.exp(-kap * r), 0, np.inf)[0]
        den = integrate.quad(lambda r, d=d, kap=kap: r ** (d - 1) * math.exp(-kap * r), 0, np.inf)[0]
        assert num / den / d / m == pytest.approx(T, rel=1e-10)  # <p^2>/d per component
    assert kappa_from_temperature(T, m) == pytest.approx(math.sqrt(3 / (m * T)), rel=1e-15)
    sc = TracerScene.from_dict({"temperature": T, "mass": m, "diffusion": 2.0})
    s = PerturbativeSolution.from_scene(sc)
    py2 = polar_moment(lambda q, ph: s.density_p(q * np.cos(ph), q * np.sin(ph)), 2, 0.0, "y",
                       PolarQuadrature(qmax=60 / s.kappa))
    assert float(py2) / m == pytest.approx(T, rel=1e-12)
    assert sc.friction_force / sc.diffusion == pytest.approx(math.sqrt(3 / (m * T)), rel=1e-14)


@pytest.mark.parametrize("n", range(0, 9))
def test_closed_form_moment_any_order_against_quadrature(n):
    s = PerturbativeSolution(g=0.17, a=0.013, psi=0.9)
    th = np.linspace(0, 2 * np.pi, 13)
    for axis in "yz":
        ref = s.moment(n, th, axis)
        np.testing.assert_allclose(s.closed_form_moment(n, th, axis), ref, rtol=1e-11,
                                   atol=1e-12 * math.factorial(n + 1))


def test_radial_moments_exact():
    for k in range(6):
        for order, fn in (("00", f00), ("01", f1_01), ("10", f2_10)):
            ref = 2 * np.pi * integrate.quad(lambda r, k=k, fn=fn: r ** (k + 1) * fn(r), 0, np.inf, epsabs=0, epsrel=1e-13)[0]
            assert radial_moment(order, k) == pytest.approx(ref, rel=1e-11)


def _half_line_rule(L):
    """Gauss-Legendre on [-L, L], graded towards x = 0 where a marginal has its x^2 log|x| cusp."""
    edges = np.concatenate([[0.0], np.geomspace(1e-9, 1.0, 25), np.linspace(1.0, L, int(L) + 1)[1:]])
    xs, ws = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        x, w = gauss_legendre_panels(lo, hi, 1, 20)
        xs.append(x)
        ws.append(w)
    x, w = np.concatenate(xs), np.concatenate(ws)
    return np.concatenate([-x, x]), np.concatenate([w, w])


def _paper_density_p(sc):
    """Eq. (cartesian) in physical units, written independently of kramers.analytic."""
    k, D, gd, eps, A, psi = sc.kappa, sc.diffusion, sc.shear_rate, sc.eps, sc.gradient, sc.psi

    def f(py, pz):
        p = np.hypot(py, pz)
        return k**2 / (2 * np.pi) * np.exp(-k * p) * (
            1 + eps * A / (3 * k**3) * (3 + k * p + k**2 * p**2) * (py * np.sin(psi) - pz * np.cos(psi))
            + gd / (4 * D) * ((py**2 - pz**2) * np.sin(2 * psi) - 2 * py * pz * np.cos(2 * psi)))
    return f


def test_printed_moments_against_quadrature_in_physical_units():
    """Eqs. (2nd_y), (4th_z) and App. E's third moments against quadrature of Eq. (cartesian) in p,
    with the paper's fitted parameters (kappa = 1.3): the main text's kappa^-6 in Eqs. (3rd_y),
    (3rd_z) is wrong, App. E's kappa^-7 is right."""
    sc = SCENE.replace(gradient=0.5)  # a larger A makes the third moments well resolved
    k, D, gd, eps, A, psi = sc.kappa, sc.diffusion, sc.shear_rate, sc.eps, sc.gradient, sc.psi
    fp = _paper_density_p(sc)
    dens = lambda q, ph: fp(q * np.cos(ph), q * np.sin(ph))
    quad = PolarQuadrature(qmax=60 / k)
    th = np.linspace(0, np.pi, 10)
    d = th - psi
    mom = {f"{ax}{n}": polar_moment(dens, n, th, ax, quad) for n in (2, 3, 4) for ax in "yz"}
    tol = dict(rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(mom["y2"], 3 / k**2 * (1 - 5 * gd / (2 * D * k**2) * np.sin(2 * d)), **tol)
    np.testing.assert_allclose(mom["z2"], 3 / k**2 * (1 + 5 * gd / (2 * D * k**2) * np.sin(2 * d)), **tol)
    np.testing.assert_allclose(mom["y4"], 45 / k**4 * (1 - 7 * gd / (D * k**2) * np.sin(2 * d)), **tol)
    np.testing.assert_allclose(mom["z4"], 45 / k**4 * (1 + 7 * gd / (D * k**2) * np.sin(2 * d)), **tol)
    np.testing.assert_allclose(mom["y3"], -765 * eps * A / k**7 * np.sin(d), **tol)  # App. E
    np.testing.assert_allclose(mom["z3"], -765 * eps * A / k**7 * np.cos(d), **tol)
    main_text = -765 * eps * A / k**6 * np.sin(d)
    assert np.max(np.abs(mom["y3"] - main_text)) > 0.2 * np.max(np.abs(main_text))
    # the library (q-units, converted) and its physical density agree with the paper's formula
    s = PerturbativeSolution.from_scene(sc)
    for key, val in mom.items():
        np.testing.assert_allclose(s.moment_p(int(key[1]), th, key[0]), val, rtol=1e-10, atol=1e-12)
    rng = np.random.default_rng(0)
    py, pz = rng.normal(size=(2, 50)) * 2
    np.testing.assert_allclose(s.density_p(py, pz), fp(py, pz), rtol=1e-13)


def test_printed_radial_functions_in_physical_units():
    """eps f_1^(0,1)(p) = kappa^2 a f1_01(kappa p), gd* f_2^(1,0)(p) = kappa^2 g f2_10(kappa p) (Eq. (f_2nd))."""
    sc = SCENE
    k, D, gd, eps, A = sc.kappa, sc.diffusion, sc.shear_rate, sc.eps, sc.gradient
    t0 = 1.0
    p = np.linspace(0, 20, 41)
    s = PerturbativeSolution.from_scene(sc)
    f1p = -A / (6 * np.pi * k) * p * (3 + k * p + k**2 * p**2) * np.exp(-k * p)
    f2p = -(k**2) / (8 * np.pi * D * t0) * p**2 * np.exp(-k * p)
    np.testing.assert_allclose(eps * f1p, k**2 * s.a * f1_01(k * p), rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(gd * t0 * f2p, k**2 * s.g * f2_10(k * p), rtol=1e-13, atol=1e-300)
    assert s.g == pytest.approx(gd / (D * k**2)) and s.a == pytest.approx(eps * A / k**4)


# ---------------------------------------------------------------------------------------------
# marginals
# ---------------------------------------------------------------------------------------------
def test_marginals_against_mpmath():
    """P(q_y = x), P(q_z = x) against 30-digit mpmath quadrature of f along the line, rel. 1e-10."""
    s = PerturbativeSolution(g=0.2, a=0.03, psi=0.7)
    mp.mp.dps = 30
    try:
        sp_, cp = mp.sin(s.psi), mp.cos(s.psi)
        s2, c2 = mp.sin(2 * mp.mpf(s.psi)), mp.cos(2 * mp.mpf(s.psi))

        def f(qy, qz):
            q = mp.sqrt(qy * qy + qz * qz)
            return mp.exp(-q) / (2 * mp.pi) * (1 + mp.mpf(s.a) / 3 * (3 + q + q * q) * (qy * sp_ - qz * cp)
                                               + mp.mpf(s.g) / 4 * ((qy * qy - qz * qz) * s2 - 2 * qy * qz * c2))

        xs = [0.0, 1e-6, 0.3, -1.2, 2.0, 5.0]
        for axis in "yz":
            got = s.marginal(axis, np.array(xs))
            exact = s.closed_form_marginal(axis, np.array(xs))
            for x, v, w in zip(xs, got, exact, strict=True):
                X = mp.mpf(x)
                line = (lambda t, X=X: f(X, t)) if axis == "y" else (lambda t, X=X: f(t, X))
                ref = mp.quad(line, [-mp.inf, -1, 0, 1, mp.inf])
                assert abs(v - ref) <= 1e-10 * abs(ref), (axis, x)
                assert abs(w - ref) <= 1e-12 * abs(ref), (axis, x)
    finally:
        mp.mp.dps = 15


def test_closed_form_marginal_matches_quadrature_on_a_grid():
    """Bessel-K closed form vs the sinh-substituted quadrature, x in [-40, 40] and near 0."""
    s = PerturbativeSolution(g=0.15, a=0.02, psi=-0.8)
    x = np.concatenate([np.linspace(-40, 40, 161), [0.0, 1e-12, -1e-9, 1e-5]])
    for axis in "yz":
        q, c = s.marginal(axis, x), s.closed_form_marginal(axis, x)
        big = np.abs(c) > 1e-3 * np.exp(-np.abs(x))  # away from the sign changes of the tails
        np.testing.assert_allclose(q[big], c[big], rtol=1e-11)
        np.testing.assert_allclose(q, c, rtol=0, atol=1e-14)


def test_marginals_integrate_to_mass_and_mean():
    """2D consistency: int P dx = 1 and int x P dx = <q_y> (closed form, n = 1)."""
    s = PerturbativeSolution(g=0.1, a=0.02, psi=0.4)
    x, w = _half_line_rule(50.0)
    for axis in "yz":
        P = s.marginal(axis, x)
        assert (w * P).sum() == pytest.approx(1.0, abs=1e-10)
        assert (w * x * P).sum() == pytest.approx(float(s.closed_form_moment(1, 0.0, axis)), abs=1e-10)


def test_velocity_marginal_jacobian():
    """Eqs. (VDF_y), (VDF_z) as printed, (m kappa^2/2pi) int du_z e^{-m kappa u}[...], integrate to 1/m:
    they are densities per unit p_y at p_y = m u_y. P(u_y) = m x printed integrates to 1."""
    sc = SCENE.replace(mass=2.0)
    s = PerturbativeSolution.from_scene(sc)
    m, k, D, gd, eps, A, psi = sc.mass, sc.kappa, sc.diffusion, sc.shear_rate, sc.eps, sc.gradient, sc.psi

    def printed_y(uy):
        def integrand(uz):
            u = math.hypot(uy, uz)
            return math.exp(-m * k * u) * (1 + m * eps * A / (3 * k**3) * (3 + m * k * u + m**2 * k**2 * u**2) * uy * math.sin(psi)
                                           + m**2 * gd / (4 * D) * (uy**2 - uz**2) * math.sin(2 * psi))
        val = 2 * integrate.quad(integrand, 0, np.inf, epsabs=0, epsrel=1e-12, limit=200)[0]
        return m * k**2 / (2 * np.pi) * val

    u = np.array([-0.9, 0.05, 0.4, 1.5])
    corr = s.marginal_velocity("y", u)
    np.testing.assert_allclose(corr, m * np.array([printed_y(x) for x in u]), rtol=1e-9)
    x, w = _half_line_rule(60.0)
    x, w = x / (m * k), w / (m * k)
    assert (w * s.marginal_velocity("y", x)).sum() == pytest.approx(1.0, abs=1e-10)
    assert (w * s.marginal_velocity("z", x)).sum() == pytest.approx(1.0, abs=1e-10)
    printed_total = integrate.quad(printed_y, -np.inf, 0, epsrel=1e-10)[0] + integrate.quad(
        printed_y, 0, np.inf, epsrel=1e-10)[0]
    assert printed_total == pytest.approx(1 / m, rel=1e-7)  # as printed: normalised to 1/m


# ---------------------------------------------------------------------------------------------
# balance equations of the main text and App. C
# ---------------------------------------------------------------------------------------------
def test_balance_equation_diffusion_term_is_4D():
    """Eq. (balance): int p^2 [div(gd p_z e_y f + mu F0 p/|p| f + D grad f)] = -2 gd <p_y p_z> - 2 mu F0 <p> + c D
    holds for an arbitrary (here: shifted anisotropic Gaussian) density with c = 2 d = 4, not the printed 2."""
    py, pz = sp.symbols("p_y p_z", real=True)
    gd, muF0, D = 0.6, 1.3 * 5.2, 5.2
    f = sp.exp(-0.8 * (py - 0.3) ** 2 - 0.5 * pz**2 + 0.3 * py * pz) / 3.0
    p = sp.sqrt(py**2 + pz**2)
    Lf = (sp.diff(gd * pz * f, py) + muF0 * (sp.diff(py / p * f, py) + sp.diff(pz / p * f, pz))
          + D * (sp.diff(f, py, 2) + sp.diff(f, pz, 2)))
    Lnum = sp.lambdify((py, pz), Lf, "numpy")
    fnum = sp.lambdify((py, pz), f, "numpy")
    quad = PolarQuadrature(qmax=14.0, panels=28, order=20, nphi=128)
    cart = lambda fun: (lambda q, ph: fun(q * np.cos(ph), q * np.sin(ph)))
    lhs = summary_moments(cart(Lnum), quad)["mean_q2"]  # int p^2 L f
    mom = summary_moments(cart(fnum), quad)
    c = (lhs + 2 * gd * mom["mean_qy_qz"] + 2 * muF0 * mom["mean_abs_q"]) / (D * mom["mass"])
    assert c == pytest.approx(4.0, abs=1e-8)
    # zeroth order: the balance with 4D gives <p> = 2 D/(mu F0) = 2/kappa, which exp(-kappa p) has
    s = PerturbativeSolution()
    assert s.summary_moments()["mean_abs_q"] == pytest.approx(2.0, rel=1e-13)


def test_viscous_heating_average_app_c():
    """Eq. (average_pypz): int int p_y p_z exp[-beta(p^2/2m + c p_y p_z/m)] = -pi int p^3 e^{-beta p^2/2m}
    I_1(beta c p^2/2m) dp = -2 pi (m/beta)^2 c (1 - c^2)^(-3/2): the Bessel argument is right, the
    printed prefactor -pi/2 is half the true one."""
    beta, m, c = 1.3, 1.1, 0.4  # c = tau0 gd_l V_l; the integral exists only for |c| < 1
    gauss = -2 * np.pi * (m / beta) ** 2 * c * (1 - c * c) ** -1.5
    dens = lambda q, ph: np.exp(-beta * (q * q / (2 * m) + c * q * q * np.cos(ph) * np.sin(ph) / m))
    quad2d = summary_moments(dens, PolarQuadrature(qmax=20.0, panels=20, order=20, nphi=64))["mean_qy_qz"]
    bessel = integrate.quad(lambda p: p**3 * np.exp(-beta * p * p * (1 - c) / (2 * m)) * special.ive(1, beta * c * p * p / (2 * m)),
                            0, np.inf, epsabs=0, epsrel=1e-13)[0]
    assert quad2d == pytest.approx(gauss, rel=1e-11)
    assert -np.pi * bessel == pytest.approx(gauss, rel=1e-10)
    assert abs(-np.pi / 2 * bessel - gauss) > 0.4 * abs(gauss)  # printed


def test_fitted_mu_has_the_units_of_kappa():
    """Sec. III B: 'mu ~ 1.3/sqrt(m eps)', 'D = 5.2 sqrt(m eps^3)/sigma', 'A ~ 0.088/(m^2 eps^2)'.
    In LJ units [p] = sqrt(m eps), [t] = sqrt(m sigma^2/eps): 1/sqrt(m eps) = [kappa] = [mu F0 / D]
    (a friction coefficient mu is dimensionless); [A] of Eq. (def_A) = [kappa^4], so g and a are pure numbers."""
    M, En, L = sp.symbols("m varepsilon sigma", positive=True)
    mom, time = sp.sqrt(M * En), sp.sqrt(M * L**2 / En)
    D_unit = mom**2 / time
    assert sp.simplify(sp.sqrt(M * En**3) / L / D_unit) == 1
    force = En / L
    kappa_unit = force / D_unit  # mu dimensionless, F0 a force
    assert sp.simplify(kappa_unit * sp.sqrt(M * En)) == 1  # = the unit printed for "mu"
    A_unit = kappa_unit / (M * L * D_unit)  # n d(kappa)/dn / (m sigma D)
    assert sp.simplify(A_unit / kappa_unit**4) == 1
    assert sp.simplify(A_unit * M**2 * En**2) == 1
    g_unit = (1 / time) / (D_unit * kappa_unit**2)
    assert sp.simplify(g_unit) == 1


# ---------------------------------------------------------------------------------------------
# negative region, construction, CLI
# ---------------------------------------------------------------------------------------------
def test_negative_region_is_where_density_changes_sign():
    s = PerturbativeSolution(g=0.07, a=0.006, psi=2 * np.pi / 9)
    reg = s.negative_region(nphi=90)
    finite = np.isfinite(reg.q_neg)
    assert finite.any() and (~finite).any()
    for ph, r in zip(reg.phi[finite], reg.q_neg[finite], strict=True):
        assert s.evaluate_polar(r * (1 - 1e-6), ph) > 0 > s.evaluate_polar(r * (1 + 1e-6), ph)
        assert abs(s.evaluate_polar(r, ph)) < 1e-12 * f00(r)
    q = np.linspace(0, 30, 301)
    for ph in reg.phi[~finite]:
        assert np.all(s.evaluate_polar(q, ph) >= 0)
    dense = s.negative_region(nphi=4000)
    assert reg.q_neg_min <= dense.q_neg.min() <= reg.q_neg_min * (1 + 1e-6)
    qy, qz = np.meshgrid(np.linspace(-20, 20, 81), np.linspace(-20, 20, 81))
    mask = s.negative_mask(qy, qz)
    assert mask.any() and not mask[np.hypot(qy, qz) < reg.q_neg_min * 0.99].any()
    assert 0 < s.negative_mass() < 0.01
    free = PerturbativeSolution()
    assert np.all(np.isinf(free.negative_region(nphi=8).q_neg)) and free.negative_mass() == 0


def test_negative_region_second_interval():
    """A cubic bracket with a dip: negative between q_neg and q_pos along the ray."""
    s = PerturbativeSolution(g=2.0, a=0.01, psi=0.0)
    ph = 1.25 * np.pi  # sin(phi) < 0 < sin(2 phi): bracket 1 + c1 q + c2 q^2 + c3 q^3 with c1, c3 > 0 > c2
    reg = s.negative_region(np.array([ph]))
    r0, r1 = reg.q_neg[0], reg.q_pos[0]
    assert np.isfinite(r0) and np.isfinite(r1) and r1 > r0
    assert s.evaluate_polar(0.5 * (r0 + r1), ph) < 0 and s.evaluate_polar(r1 * 1.01, ph) > 0


def test_from_scene_and_validation():
    s = PerturbativeSolution.from_scene(SCENE)
    assert s.kappa == SCENE.kappa and s.psi == SCENE.psi
    with pytest.raises(ParameterError):
        PerturbativeSolution.from_scene(SCENE.replace(viscous_drag=0.1))
    for bad in (dict(g=float("nan")), dict(psi=10.0), dict(kappa=0.0), dict(a="x")):
        with pytest.raises(ParameterError):
            PerturbativeSolution(**bad)
    with pytest.raises(ParameterError):
        s.closed_form_moment(-1, 0.0)
    with pytest.raises(ParameterError):
        s.closed_form_moment(2, 0.0, axis="x")


def test_cli_analytic_json(cli):
    r = cli("kramers", "analytic", "--g", "0.1", "--a", "0.01", "--psi", "0.5", "--json",
            "--theta-points", "9", "--marginal-points", "21")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["parameters"]["inputs"] == "dimensionless" and "q = kappa p" in out["units"]
    cf, qd = out["moments"]["closed_form"], out["moments"]["quadrature"]
    assert set(cf) == {"y2", "z2", "y3", "z3", "y4", "z4"} and len(cf["y2"]) == 9
    s = PerturbativeSolution(g=0.1, a=0.01, psi=0.5)
    np.testing.assert_allclose(cf["y3"], s.closed_form_moment(3, np.array(out["theta"])), rtol=1e-12)
    np.testing.assert_allclose(qd["z4"], cf["z4"], rtol=1e-10)
    assert len(out["marginals"]["y"]) == 21
    np.testing.assert_allclose(out["marginals"]["z"], s.closed_form_marginal("z", np.array(out["marginals"]["x"])),
                               rtol=1e-10)
    assert out["summary_moments"]["quadrature"]["mass"] == pytest.approx(1.0, abs=1e-12)
    assert out["negative_region"]["q_neg_min"] > 0


def test_cli_analytic_physical_scene(cli):
    r = cli("kramers", "analytic", "--scene", "interface-tracer", "--set", "kappa=2.0", "--json",
            "--theta-points", "5", "--marginal-points", "11")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    ph = out["physical"]
    assert ph["kappa"] == 2.0 and ph["temperature"] == pytest.approx(3 / 4)
    assert ph["moments_p"]["y2"][0] == pytest.approx(out["moments"]["closed_form"]["y2"][0] / 4)
    assert out["meta"]["scene"]["kappa"] == 2.0
    sc = SCENE.replace(kappa=2.0)
    assert out["parameters"]["g"] == pytest.approx(sc.shear_rate / (sc.diffusion * 4))
    r = cli("kramers", "analytic", "--scene", "interface-tracer", "--set", "temperature=0.5", "--g", "0.05",
            "--json", "--theta-points", "3", "--marginal-points", "5")
    out = json.loads(r.stdout)
    assert out["physical"]["kappa"] == pytest.approx(math.sqrt(3 / 0.5))  # FDR input
    assert out["parameters"]["g"] == 0.05  # --g overrides the reduced shear of the scene
    assert out["parameters"]["a"] == pytest.approx(SCENE.eps * SCENE.gradient / 36.0)
    bad = cli("kramers", "analytic", "--theta-points", "1")
    assert bad.returncode == 2 and "theta-points" in bad.stderr and "Traceback" not in bad.stderr
