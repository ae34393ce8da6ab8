"""The paper's perturbative solution of the steady Kramers equation, verified (Sec. III B, App. D-F).

Dimensionless form (docs/units.md): q = kappa p, g = gamma-dot / (D kappa^2) = gamma-dot* /
(D kappa^2 t0), a = eps A / kappa^4. The steady equation, to first order in g and a, is::

    L f = a q_z (q - 2) f00 + (g / 2) q sin(2 phi) f00,
    L f = div_q (q/|q| f) + Laplacian_q f        (paper Eqs. (0th), (f01_1), (f10_2))

(the shear term -g q_z d f00/d q_y = (g/2) q sin 2phi f00 moved to the right). Its solution,
with the node angle psi of the paper (theta -> theta - psi, Sec. III B), is::

    f(q, phi) = f00(q) + a f1_01(q) sin(phi - psi) + g f2_10(q) sin 2(phi - psi)
    f00   = exp(-q) / (2 pi)                                   (Eq. (f_00), C1 = 1/(2 pi))
    f1_01 = -q (3 + q + q^2) exp(-q) / (6 pi)    per unit a    (App. D, f_1^(0,1))
    f2_10 = -q^2 exp(-q) / (8 pi)                per unit g    (Eq. (f_2nd))

and in Cartesian form (Eq. (cartesian) = Eq. (f_pypz), verified correct)::

    f = exp(-q)/(2 pi) [1 + (a/3)(3 + q + q^2)(q_y sin psi - q_z cos psi)
                          + (g/4){(q_y^2 - q_z^2) sin 2psi - 2 q_y q_z cos 2psi}].

Every formula is checked in tests/test_analytic.py (sympy residuals, mpmath quadrature) and the
paper's misprints are listed in docs/errata.md; this module follows the verified results, e.g.
<p_y'^3> = -765 eps A kappa^-7 sin(theta - psi) (App. E), not kappa^-6 (main text).

The expansion is truncated: the density is negative in the tails where |a| q^3 or |g| q^2 is
of order one (:meth:`PerturbativeSolution.negative_region`). For g != 0 without viscous drag
the full model has no steady state (docs/fem.md); the expansion describes the quasi-steady bulk.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import kve

from kramers.observables import (
    DensityObservables,
    MarginalQuadrature,
    PolarQuadrature,
    moment_key,
    summary_moments,
)
from kramers.scene import A_MAX, G_MAX, TracerParams, TracerScene
from powdershear import ParameterError, check_choice, check_int, check_real

__all__ = [
    "f00",
    "f1_01",
    "f2_10",
    "radial_moment",
    "PerturbativeSolution",
    "NegativeRegion",
]

UNITS = "dimensionless: q = kappa p, densities per unit q_y q_z, moments <q^n> = kappa^n <p^n>"


def f00(q):
    """Zeroth order exp(-q) / (2 pi) (Eq. (f_00) with C1 = kappa^2/(2 pi), C2 = 0), q-units.

    Parameters
    ----------
    q : array_like
        |q|.

    Returns
    -------
    numpy.ndarray
    """
    q = np.asarray(q, dtype=float)
    return np.exp(-q) / (2 * np.pi)


def f1_01(q):
    """First order in the gradient, per unit a: -q (3 + q + q^2) exp(-q) / (6 pi) (App. D).

    Solves (d^2/dq^2 + (1 + 1/q) d/dq + 1/q - 1/q^2) h = (q^2 - 2 q) exp(-q) / (2 pi),
    Eq. (f01_1) in q-units. The paper's physical f_1^(0,1)(p) relates to it by
    eps f_1^(0,1)(p) = kappa^2 a f1_01(kappa p).

    Parameters
    ----------
    q : array_like
        |q|.

    Returns
    -------
    numpy.ndarray
    """
    q = np.asarray(q, dtype=float)
    return -q * (3 + q + q * q) * np.exp(-q) / (6 * np.pi)


def f2_10(q):
    """First order in the shear, per unit g: -q^2 exp(-q) / (8 pi) (Eq. (f_2nd) in q-units).

    Solves (d^2/dq^2 + (1 + 1/q) d/dq + 1/q - 4/q^2) h = q exp(-q) / (4 pi), Eq. (f10_2).

    Parameters
    ----------
    q : array_like
        |q|.

    Returns
    -------
    numpy.ndarray
    """
    q = np.asarray(q, dtype=float)
    return -q * q * np.exp(-q) / (8 * np.pi)


def radial_moment(order: str, k: int) -> float:
    """2 pi int_0^inf q^(k+1) F(q) dq for F = f00 ("00"), f1_01 ("01") or f2_10 ("10"), exact.

    Parameters
    ----------
    order : {"00", "01", "10"}
        Which radial factor.
    k : int
        Power of q, >= 0.

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        An unknown order or k < 0.
    """
    order = check_choice("order", order, ("00", "01", "10"))
    k = check_int("k", k, 0)
    fact = math.factorial
    if order == "00":
        return float(fact(k + 1))
    if order == "01":
        return -(3 * fact(k + 2) + fact(k + 3) + fact(k + 4)) / 3.0
    return -fact(k + 3) / 4.0


def _cos_power_mean(n: int) -> float:
    """(1/2pi) int_0^2pi cos^n x dx = binom(n, n/2) / 2^n for even n, 0 for odd n."""
    if n % 2:
        return 0.0
    return math.comb(n, n // 2) / 2.0**n


def _first_negative_interval(c1: float, c2: float, c3: float) -> tuple[float, float]:
    """(q_neg, q_pos) of the first interval where 1 + c1 q + c2 q^2 + c3 q^3 < 0 for q > 0."""
    coeffs = np.trim_zeros([float(c3), float(c2), float(c1), 1.0], "f")
    if len(coeffs) == 1:
        return math.inf, math.nan
    roots = np.roots(coeffs)
    real = np.sort(roots[(np.abs(roots.imag) <= 1e-12 * np.maximum(1, np.abs(roots)))
                         & (roots.real > 0)].real)
    poly = np.poly1d(coeffs)
    # sign changes only (skip double roots where the bracket touches zero)
    crossings = [r for r in real if poly(r * (1 - 1e-9)) * poly(r * (1 + 1e-9)) < 0]
    if not crossings:
        return math.inf, math.nan
    return float(crossings[0]), float(crossings[1]) if len(crossings) > 1 else math.inf


@dataclass(frozen=True)
class NegativeRegion:
    """Where the truncated first-order density is negative, along rays phi.

    ``q_neg[i]``: the radius at which f(q, phi[i]) first turns negative (inf if never);
    ``q_pos[i]``: where it turns positive again (inf if it stays negative; nan if never negative);
    a cubic bracket can have a second negative interval beyond q_pos, which
    :meth:`PerturbativeSolution.negative_mask` includes. ``q_neg_min``: below this radius the
    density is positive in every direction (minimised over all phi, not only the given rays).
    """

    phi: np.ndarray
    q_neg: np.ndarray
    q_pos: np.ndarray
    q_neg_min: float


@dataclass(frozen=True)
class PerturbativeSolution(DensityObservables):
    """f = f00 + a f1_01 sin(phi - psi) + g f2_10 sin 2(phi - psi), in q-units (module docstring).

    Parameters
    ----------
    g : float
        Shear g = gamma-dot / (D kappa^2), |g| <= 1e4.
    a : float
        Gradient a = eps A / kappa^4, |a| <= 1e4.
    psi : float
        Node angle in radians, |psi| <= 2 pi.
    kappa, mass : float
        For the conversions to physical units only (``density_p`` ...), in [1e-6, 1e6].
    polar_quadrature, marginal_quadrature
        The quadratures of the numerical moments and marginals.

    Raises
    ------
    ParameterError
        A parameter outside its range.

    Examples
    --------
    >>> from kramers.analytic import PerturbativeSolution
    >>> s = PerturbativeSolution(g=0.1, a=0.05)
    >>> {k: round(v, 6) for k, v in s.summary_moments().items()}
    {'mean_abs_q': 2.0, 'mean_q2': 6.0, 'mean_qy_qz': -0.75, 'mass': 1.0}
    >>> round(float(s.closed_form_moment(2, 0.0, "y")), 6)
    3.0
    >>> round(s.negative_region().q_neg_min, 3)
    3.212
    """

    g: float = 0.0
    a: float = 0.0
    psi: float = 0.0
    kappa: float = 1.0
    mass: float = 1.0
    polar_quadrature: PolarQuadrature = field(default_factory=PolarQuadrature)
    marginal_quadrature: MarginalQuadrature = field(default_factory=MarginalQuadrature)

    units = UNITS

    def __post_init__(self):
        object.__setattr__(self, "g", check_real("g", self.g, -G_MAX, G_MAX))
        object.__setattr__(self, "a", check_real("a", self.a, -A_MAX, A_MAX))
        object.__setattr__(self, "psi", check_real("psi", self.psi, -2 * math.pi, 2 * math.pi))
        object.__setattr__(self, "kappa", check_real("kappa", self.kappa, 1e-6, 1e6))
        object.__setattr__(self, "mass", check_real("mass", self.mass, 1e-6, 1e6))

    # ---- construction ---------------------------------------------------------------------
    @classmethod
    def from_params(cls, params: TracerParams, mass: float = 1.0, **kw) -> PerturbativeSolution:
        """From the dimensionless parameters.

        Parameters
        ----------
        params : TracerParams
            g, a, psi and the momentum unit 1/kappa; nu must be 0.
        mass : float
            The tracer's mass (physical conversions only).
        **kw
            Further fields (the quadratures).

        Returns
        -------
        PerturbativeSolution

        Raises
        ------
        ParameterError
            nu != 0: the paper's expansion has no viscous drag.
        """
        if params.nu != 0:
            raise ParameterError("nu", params.nu, "0 for the perturbative solution",
                                 "the paper's expansion has no viscous drag; use the FEM solver")
        return cls(g=params.g, a=params.a, psi=params.psi, kappa=1.0 / params.momentum_unit,
                   mass=mass, **kw)

    @classmethod
    def from_scene(cls, scene: TracerScene, **kw) -> PerturbativeSolution:
        """From physical inputs: g = gamma-dot/(D kappa^2), a = eps A / kappa^4 (docs/units.md).

        Parameters
        ----------
        scene : TracerScene
            Physical inputs; ``viscous_drag`` must be 0.
        **kw
            Further fields (the quadratures).

        Returns
        -------
        PerturbativeSolution

        Raises
        ------
        ParameterError
            A viscous drag: the paper's expansion has none.
        """
        if scene.viscous_drag != 0:
            raise ParameterError("viscous_drag", scene.viscous_drag, "0 for the perturbative solution",
                                 "the paper's expansion has no viscous drag; use the FEM solver")
        return cls.from_params(scene.dimensionless(), mass=scene.mass, **kw)

    @property
    def model(self) -> str:
        if self.g == 0 and self.a == 0:
            return "closed-form exp(-|q|)/(2 pi) (exact)"
        return "first-order perturbative (paper Eq. (f_per) with psi), truncated"

    # ---- the density ----------------------------------------------------------------------
    def evaluate_polar(self, q, phi):
        """f(q, phi) from the polar form, Eq. (f_per) with phi -> phi - psi.

        Parameters
        ----------
        q, phi : array_like
            Radius and angle of q, broadcasting.

        Returns
        -------
        numpy.ndarray
            The density per unit q_y q_z.
        """
        q, phi = np.asarray(q, float), np.asarray(phi, float)
        d = phi - self.psi
        return f00(q) + self.a * f1_01(q) * np.sin(d) + self.g * f2_10(q) * np.sin(2 * d)

    def evaluate(self, qy, qz):
        """f(q_y, q_z) from the Cartesian form, Eq. (cartesian) (= Eq. (f_pypz)).

        Parameters
        ----------
        qy, qz : array_like
            Components of q, broadcasting.

        Returns
        -------
        numpy.ndarray
            The density per unit q_y q_z.
        """
        qy, qz = np.asarray(qy, float), np.asarray(qz, float)
        q = np.hypot(qy, qz)
        s, c = math.sin(self.psi), math.cos(self.psi)
        s2, c2 = math.sin(2 * self.psi), math.cos(2 * self.psi)
        bracket = (1.0 + self.a / 3.0 * (3.0 + q + q * q) * (qy * s - qz * c)
                   + self.g / 4.0 * ((qy * qy - qz * qz) * s2 - 2.0 * qy * qz * c2))
        return np.exp(-q) / (2 * np.pi) * bracket

    __call__ = evaluate

    # ---- closed forms ---------------------------------------------------------------------
    def closed_form_moment(self, n: int, theta, axis: str = "y"):
        """<q_y'^n> or <q_z'^n> exactly, any order n >= 0 (App. E generalised).

        With delta = theta - psi and c_k = (1/2pi) int cos^k::

            <q_y'^n> = (n+1)! c_n + a R1 c_(n+1) sin(delta) + g R2 (2 c_(n+2) - c_n) sin(2 delta)
            <q_z'^n> = (n+1)! c_n + a R1 c_(n+1) cos(delta) + g R2 (c_n - 2 c_(n+2)) sin(2 delta)

        R1 = -(3 (n+2)! + (n+3)! + (n+4)!)/3, R2 = -(n+3)!/4 (:func:`radial_moment`). For n = 2,
        3, 4 this is 3 (1 -+ (5/2) g sin 2delta), -765 a sin(delta) / -765 a cos(delta),
        45 (1 -+ 7 g sin 2delta).

        Parameters
        ----------
        n : int
            Order, 0..64.
        theta : float or array_like
            Rotation angle(s) of the frame in radians.
        axis : {"y", "z"}
            Which rotated component.

        Returns
        -------
        float or numpy.ndarray
            The moment, shaped like ``theta``.

        Raises
        ------
        ParameterError
            n out of range, an unknown axis or a non-finite angle.
        """
        n = check_int("n", n, 0, 64)
        axis = check_choice("axis", axis, ("y", "z"))
        th = np.asarray(theta, dtype=float)
        if not np.all(np.isfinite(th)):
            raise ParameterError("theta", theta, "finite angles in radians")
        d = th - self.psi
        c_n, c_n1, c_n2 = _cos_power_mean(n), _cos_power_mean(n + 1), _cos_power_mean(n + 2)
        r0, r1, r2 = radial_moment("00", n), radial_moment("01", n), radial_moment("10", n)
        if axis == "y":
            return r0 * c_n + self.a * r1 * c_n1 * np.sin(d) + self.g * r2 * (2 * c_n2 - c_n) * np.sin(2 * d)
        return r0 * c_n + self.a * r1 * c_n1 * np.cos(d) + self.g * r2 * (c_n - 2 * c_n2) * np.sin(2 * d)

    def closed_form_rotated_moments(self, theta, orders: Sequence[int] = (2, 3, 4)) -> dict:
        """The closed-form rotated moments of each order at the angles theta.

        Parameters
        ----------
        theta : float or array_like
            Rotation angle(s) in radians.
        orders : sequence of int
            The moments' orders.

        Returns
        -------
        dict
            {"y2": <q_y'^2>, "z2": <q_z'^2>, ...}.
        """
        return {moment_key(ax, n): self.closed_form_moment(n, theta, ax)
                for n in orders for ax in ("y", "z")}

    def closed_form_summary(self) -> dict[str, float]:
        """<|q|> = 2, <q^2> = 6, <q_y q_z> = -(15/2) g cos 2psi, mass 1 (first order, exact)."""
        return {"mean_abs_q": 2.0, "mean_q2": 6.0, "mean_qy_qz": -7.5 * self.g * math.cos(2 * self.psi),
                "mass": 1.0}

    def closed_form_marginal(self, axis: str, x):
        """P(q_y = x) or P(q_z = x) exactly, with modified Bessel functions (App. F in closed form).

        With J_k(x) = int exp(-r) r^k dt, r = sqrt(x^2 + t^2), t = |x| sinh s gives
        J_0 = 2|x| K_1, J_1 = x^2 (K_0 + K_2), J_2 = (|x|^3/2)(3 K_1 + K_3) (argument |x|;
        J_k(0) = 2 k!); the terms odd in t drop out::

            P_y = [J_0 + (a/3) x sin(psi) (3J_0 + J_1 + J_2) + (g/4) sin(2psi) (2x^2 J_0 - J_2)] / (2 pi)
            P_z = [J_0 - (a/3) x cos(psi) (3J_0 + J_1 + J_2) + (g/4) sin(2psi) (J_2 - 2x^2 J_0)] / (2 pi)

        Parameters
        ----------
        axis : {"y", "z"}
            The marginal's component.
        x : array_like
            Its values (finite).

        Returns
        -------
        numpy.ndarray
            The marginal density per unit q.

        Raises
        ------
        ParameterError
            An unknown axis or a non-finite x.
        """
        axis = check_choice("axis", axis, ("y", "z"))
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            raise ParameterError("x", "non-finite", "finite numbers")
        ax = np.abs(x)
        zero = ax == 0
        z = np.where(zero, 1.0, ax)
        e = np.exp(-z)
        k0, k1, k2, k3 = (kve(nu, z) for nu in (0, 1, 2, 3))
        j0 = np.where(zero, 2.0, 2 * z * k1 * e)
        j1 = np.where(zero, 2.0, z * z * (k0 + k2) * e)
        j2 = np.where(zero, 4.0, 0.5 * z**3 * (3 * k1 + k3) * e)
        s, c, s2 = math.sin(self.psi), math.cos(self.psi), math.sin(2 * self.psi)
        odd = (self.a / 3.0) * x * (3 * j0 + j1 + j2)
        even = (self.g / 4.0) * s2 * (2 * x * x * j0 - j2)
        if axis == "y":
            return (j0 + odd * s + even) / (2 * np.pi)
        return (j0 - odd * c - even) / (2 * np.pi)

    # ---- negative region ------------------------------------------------------------------
    def _bracket_coefficients(self, phi):
        """f = f00 (1 + c1 q + c2 q^2 + c3 q^3) along the ray phi."""
        d = np.asarray(phi, float) - self.psi
        s1, s2 = np.sin(d), np.sin(2 * d)
        # rounding leaves sin ~ 1e-16 on the nodal lines: a spurious root at q ~ 1e16
        s1 = np.where(np.abs(s1) < 1e-13, 0.0, s1)
        s2 = np.where(np.abs(s2) < 1e-13, 0.0, s2)
        c1 = -self.a * s1
        c2 = -self.a * s1 / 3.0 - self.g * s2 / 4.0
        c3 = -self.a * s1 / 3.0
        return c1, c2, c3

    def negative_region(self, phi=None, nphi: int = 360) -> NegativeRegion:
        """Radii where the truncated density turns negative along the rays phi (default: nphi rays).

        f < 0 exactly where the cubic 1 + c1 q + c2 q^2 + c3 q^3 (see ``_bracket_coefficients``)
        is negative; its positive real roots are found per ray.

        Parameters
        ----------
        phi : array_like or None
            The rays' angles; default ``nphi`` rays spaced evenly.
        nphi : int
            Number of rays when ``phi`` is None, >= 1.

        Returns
        -------
        NegativeRegion
            Per ray the first radius where f < 0 (inf: never) and where it turns positive
            again, and the minimum over all angles.
        """
        if phi is None:
            nphi = check_int("nphi", nphi, 1)
            phi = 2 * np.pi * np.arange(nphi) / nphi
        phi = np.atleast_1d(np.asarray(phi, dtype=float))
        c1, c2, c3 = (np.broadcast_to(c, phi.shape) for c in self._bracket_coefficients(phi))
        q_neg = np.full(phi.shape, np.inf)
        q_pos = np.full(phi.shape, np.nan)
        for i in np.ndindex(phi.shape):
            q_neg[i], q_pos[i] = _first_negative_interval(c1[i], c2[i], c3[i])
        return NegativeRegion(phi=phi, q_neg=q_neg, q_pos=q_pos, q_neg_min=self._q_neg_min())

    def _q_neg_min(self) -> float:
        """min over phi of q_neg(phi): a 720-ray scan refined by a bounded scalar minimisation."""
        if self.a == 0 and self.g == 0:
            return math.inf
        def qn(ph):
            return _first_negative_interval(*self._bracket_coefficients(ph))[0]

        grid = 2 * np.pi * np.arange(720) / 720
        vals = np.array([qn(p) for p in grid])
        if not np.isfinite(vals).any():
            return math.inf
        k = int(np.argmin(vals))
        h = 2 * np.pi / 720
        res = minimize_scalar(lambda p: min(qn(p), 1e300), bounds=(grid[k] - h, grid[k] + h),
                              method="bounded", options={"xatol": 1e-12})
        return float(min(res.fun, vals[k]))

    def negative_mask(self, qy, qz):
        """Boolean mask: True where the first-order density is negative (broadcasting).

        Parameters
        ----------
        qy, qz : array_like
            Components of q.

        Returns
        -------
        numpy.ndarray of bool
        """
        return self.evaluate(qy, qz) < 0

    def negative_mass(self) -> float:
        """-int min(f, 0): the weight of the negative tails (polar quadrature)."""
        return -summary_moments(lambda q, p: np.minimum(self.evaluate_polar(q, p), 0.0),
                                self.polar_quadrature)["mass"]

    # ---- physical units (docs/units.md) ---------------------------------------------------
    def density_p(self, py, pz):
        """Density per unit p_y p_z: kappa^2 f(kappa p_y, kappa p_z).

        Parameters
        ----------
        py, pz : array_like
            Components of the momentum.

        Returns
        -------
        numpy.ndarray
        """
        k = self.kappa
        return k * k * self.evaluate(k * np.asarray(py, float), k * np.asarray(pz, float))

    def moment_p(self, n: int, theta, axis: str = "y", closed_form: bool = True):
        """<p_y'^n> or <p_z'^n> = kappa^-n times the q-moment.

        Parameters
        ----------
        n : int
            Order.
        theta : float or array_like
            Rotation angle(s) in radians.
        axis : {"y", "z"}
            Which rotated component.
        closed_form : bool
            The closed form (else the polar quadrature).

        Returns
        -------
        float or numpy.ndarray
        """
        m = self.closed_form_moment(n, theta, axis) if closed_form else self.moment(n, theta, axis)
        return m / self.kappa**n

    def marginal_momentum(self, axis: str, p):
        """P(p_y = p) (per unit momentum) = kappa P_q(kappa p).

        Parameters
        ----------
        axis : {"y", "z"}
            The component.
        p : array_like
            Its values.

        Returns
        -------
        numpy.ndarray
        """
        return self.kappa * self.marginal(axis, self.kappa * np.asarray(p, float))

    def marginal_velocity(self, axis: str, u):
        """P(u_y = u) (per unit velocity, u = p/m) = m kappa P_q(m kappa u).

        The paper's Eqs. (VDF_y), (VDF_z) miss one factor m (docs/errata.md).

        Parameters
        ----------
        axis : {"y", "z"}
            The component.
        u : array_like
            Its values.

        Returns
        -------
        numpy.ndarray
        """
        mk = self.mass * self.kappa
        return mk * self.marginal(axis, mk * np.asarray(u, float))
