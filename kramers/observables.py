"""Observables of any velocity distribution in the dimensionless momentum q = kappa p.

Generic helpers that work for every density -- the perturbative solution (kramers.analytic),
the finite-element solution, a histogram interpolant -- given as a callable. They implement the
quantities the paper compares with MD (Sec. III B, App. E and App. F):

* rotated-frame moments (App. E)::

      <q_y'^n>(theta) = int q dq dphi (q cos(phi - theta))^n f(q, phi)
      <q_z'^n>(theta) = int q dq dphi (q sin(phi - theta))^n f(q, phi)

  (the frame (y', z') is (y, z) rotated counterclockwise by theta), by a polar product rule:
  composite Gauss-Legendre in q and the periodic trapezoid rule in phi (exact for trigonometric
  polynomials of degree < nphi);
* marginals P(q_y = x) = int dq_z f(x, q_z) and P(q_z = x) = int dq_y f(q_y, x) (App. F), by a
  Gauss-Legendre rule after the substitution t = |x| sinh(s) of the integration variable, which
  maps sqrt(x^2 + t^2) to |x| cosh(s): the cusp of exp(-|q|) at q = 0 (a kink in t at x = 0, a
  pair of branch points t = +-i|x| near the real axis for small x) becomes an entire function
  of s and the rule converges exponentially (relative error < 1e-12 at the default size,
  tests/test_observables.py);
* summary moments <|q|>, <q^2>, <q_y q_z> and the mass.

Conversion to physical units (docs/units.md): a p-moment of order n is the q-moment times
kappa^-n, a density in p is kappa^2 times the density in q, a marginal in p_y is kappa times the
marginal in q_y, and a marginal in the velocity u_y = p_y/m is m kappa times the marginal in q_y.

:class:`DensityObservables` is a mixin: a class that defines ``evaluate(qy, qz)`` (and
optionally ``evaluate_polar(q, phi)``) gets ``moment``, ``rotated_moments``, ``marginal`` and
``summary_moments`` with the signatures shared by every solution object of the toolkit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from powdershear import ParameterError, check_choice, check_int, check_real

__all__ = [
    "PolarQuadrature",
    "MarginalQuadrature",
    "gauss_legendre_panels",
    "polar_moment",
    "rotated_moments",
    "summary_moments",
    "marginal",
    "rotated_density",
    "moment_key",
    "DensityObservables",
]

DensityPolar = Callable[[np.ndarray, np.ndarray], np.ndarray]
DensityCart = Callable[[np.ndarray, np.ndarray], np.ndarray]


def gauss_legendre_panels(a: float, b: float, panels: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of the composite Gauss-Legendre rule on [a, b] (equal panels).

    Parameters
    ----------
    a, b : float
        The interval.
    panels, order : int
        Number of equal panels and Gauss points per panel.

    Returns
    -------
    tuple of numpy.ndarray
        Nodes and weights.
    """
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(a, b, panels + 1)
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    nodes = (mid[:, None] + half[:, None] * x[None, :]).ravel()
    weights = (half[:, None] * w[None, :]).ravel()
    return nodes, weights


@dataclass(frozen=True)
class PolarQuadrature:
    """Product rule on the disk q < qmax: composite Gauss-Legendre in q, trapezoid in phi.

    The defaults integrate exp(-q) times polynomials up to q^12 to ~1e-13 relative accuracy
    (the tail beyond q = 60 is below 1e-14 of the moment for orders n <= 4) and every angular
    harmonic below 64 exactly. A finite-element density uses qmax = its disk radius.

    Parameters
    ----------
    qmax : float
        Outer radius (> 0).
    panels, order : int
        Gauss-Legendre panels in q (>= 1) and points per panel (2..200).
    nphi : int
        Points in phi (>= 4).

    Raises
    ------
    ParameterError
        A field out of range.
    """

    qmax: float = 60.0
    panels: int = 30
    order: int = 16
    nphi: int = 64

    def __post_init__(self):
        check_real("qmax", self.qmax, 0.0, lo_open=True)
        check_int("panels", self.panels, 1)
        check_int("order", self.order, 2, 200)
        check_int("nphi", self.nphi, 4)

    def nodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q, wq, phi, wphi); wq already contains the Jacobian q of the polar element."""
        q, wq = gauss_legendre_panels(0.0, self.qmax, self.panels, self.order)
        phi = 2 * np.pi * np.arange(self.nphi) / self.nphi
        wphi = np.full(self.nphi, 2 * np.pi / self.nphi)
        return q, wq * q, phi, wphi


@dataclass(frozen=True)
class MarginalQuadrature:
    """Rule for P(q_y = x) = int dt f(x, t) after t = c sinh(s), c = |x| (c = 1 at x = 0).

    ``tail``: the integration stops where sqrt(x^2 + t^2) - |x| = tail (the density decays like
    exp(-|q|); 45 leaves < 1e-15 relative). ``qmax``: for a density with compact support (a
    finite-element disk), stop at |q| = qmax instead.

    Parameters
    ----------
    panels, order : int
        Gauss-Legendre panels in s and points per panel.
    tail : float
        Where the integration stops, as sqrt(x^2 + t^2) - |x|.
    qmax : float or None
        The support's radius of a compactly supported density.

    Raises
    ------
    ParameterError
        A field out of range.
    """

    panels: int = 48
    order: int = 20
    tail: float = 45.0
    qmax: float | None = None

    def __post_init__(self):
        check_int("panels", self.panels, 1)
        check_int("order", self.order, 2, 200)
        check_real("tail", self.tail, 0.0, lo_open=True)
        if self.qmax is not None:
            check_real("qmax", self.qmax, 0.0, lo_open=True)


def _axis(axis: str) -> str:
    return check_choice("axis", axis, ("y", "z"))


def _order(n) -> int:
    return check_int("n", n, 0, 32)


def _theta(theta) -> np.ndarray:
    t = np.asarray(theta, dtype=float)
    if not np.all(np.isfinite(t)):
        raise ParameterError("theta", theta, "finite angles in radians")
    return t


def moment_key(axis: str, n: int) -> str:
    """The key of ``rotated_moments``: "y2", "z3", ...

    Parameters
    ----------
    axis : {"y", "z"}
        The rotated component.
    n : int
        The order.

    Returns
    -------
    str
    """
    return f"{axis}{n}"


def _polar_values(density: DensityPolar, quad: PolarQuadrature):
    q, wq, phi, wphi = quad.nodes()
    f = np.asarray(density(q[:, None], phi[None, :]), dtype=float)
    f = np.broadcast_to(f, (q.size, phi.size))
    return q, phi, f * wq[:, None] * wphi[None, :]


def _moments_from_weights(q, phi, W, n: int, theta: np.ndarray, axis: str) -> np.ndarray:
    radial = (q[:, None] ** n * W).sum(axis=0)  # int q^(n+1) f dq, per phi node
    d = phi[None, :] - theta.reshape(-1)[:, None]
    ang = np.cos(d) if axis == "y" else np.sin(d)
    out = (ang**n * radial[None, :]).sum(axis=1)
    return out.reshape(theta.shape)


def polar_moment(density: DensityPolar, n: int, theta, axis: str = "y",
                 quad: PolarQuadrature | None = None) -> np.ndarray:
    """<q_y'^n> (axis "y") or <q_z'^n> (axis "z") in the frame rotated by theta (App. E).

    ``density(q, phi)`` must broadcast; theta may be an array (the result has its shape).

    Parameters
    ----------
    density : callable
        f(q, phi) in polar form (DensityPolar).
    n : int
        Order, 0..64.
    theta : float or array_like
        Rotation angle(s) in radians.
    axis : {"y", "z"}
        Which rotated component.
    quad : PolarQuadrature or None
        The quadrature (default: PolarQuadrature()).

    Returns
    -------
    float or numpy.ndarray
        Shaped like ``theta``.

    Raises
    ------
    ParameterError
        n out of range, an unknown axis or a non-finite angle.
    """
    n, axis, theta = _order(n), _axis(axis), _theta(theta)
    q, phi, W = _polar_values(density, quad or PolarQuadrature())
    return _moments_from_weights(q, phi, W, n, theta, axis)


def rotated_moments(density: DensityPolar, theta, orders: Sequence[int] = (2, 3, 4),
                    quad: PolarQuadrature | None = None) -> dict[str, np.ndarray]:
    """{"y2": <q_y'^2>(theta), "z2": ..., "y3": ...} with one evaluation of the density.

    Parameters
    ----------
    density : callable
        f(q, phi) in polar form (DensityPolar).
    theta : float or array_like
        Rotation angle(s) in radians.
    orders : sequence of int
        The orders.
    quad : PolarQuadrature or None
        The quadrature.

    Returns
    -------
    dict
    """
    theta = _theta(theta)
    orders = [_order(n) for n in orders]
    q, phi, W = _polar_values(density, quad or PolarQuadrature())
    out = {}
    for n in orders:
        for axis in ("y", "z"):
            out[moment_key(axis, n)] = _moments_from_weights(q, phi, W, n, theta, axis)
    return out


def summary_moments(density: DensityPolar, quad: PolarQuadrature | None = None) -> dict[str, float]:
    """{"mean_abs_q": <|q|>, "mean_q2": <q^2>, "mean_qy_qz": <q_y q_z>, "mass": int f}.

    Parameters
    ----------
    density : callable
        f(q, phi) in polar form (DensityPolar).
    quad : PolarQuadrature or None
        The quadrature.

    Returns
    -------
    dict of float
    """
    q, phi, W = _polar_values(density, quad or PolarQuadrature())
    qq = q[:, None]
    return {
        "mean_abs_q": float((qq * W).sum()),
        "mean_q2": float((qq**2 * W).sum()),
        "mean_qy_qz": float((qq**2 * (np.cos(phi) * np.sin(phi))[None, :] * W).sum()),
        "mass": float(W.sum()),
    }


def rotated_density(density: DensityCart, psi: float) -> DensityCart:
    """``density`` rotated counterclockwise by ``psi``: f_psi(q) = f(R(-psi) q) (the paper's node
    angle, Sec. III B, applied to a density that has none of its own).

    Parameters
    ----------
    density : callable
        f(qy, qz).
    psi : float
        Angle in radians.

    Returns
    -------
    callable
        f_psi(qy, qz).
    """
    c, s = math.cos(psi), math.sin(psi)

    def f(qy, qz):
        qy, qz = np.asarray(qy, float), np.asarray(qz, float)
        return density(c * qy + s * qz, -s * qy + c * qz)

    return f


def marginal(density: DensityCart, axis: str, x, quad: MarginalQuadrature | None = None) -> np.ndarray:
    """P(q_y = x) (axis "y") or P(q_z = x) (axis "z") of ``density(qy, qz)``, vectorised over x.

    int_{-inf}^{inf} f dt = int_0^inf [f(t) + f(-t)] dt with t = c sinh(s), c = |x| (or 1 at
    x = 0), on [0, asinh(t_max / c)] by ``quad.panels`` Gauss-Legendre panels (App. F).

    Parameters
    ----------
    density : callable
        f(qy, qz), vectorised.
    axis : {"y", "z"}
        The marginal's component.
    x : array_like
        Its values.
    quad : MarginalQuadrature or None
        The quadrature along the other component.

    Returns
    -------
    numpy.ndarray

    Raises
    ------
    ParameterError
        An unknown axis or a non-finite x.
    """
    axis = _axis(axis)
    quad = quad or MarginalQuadrature()
    xs = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(xs)):
        raise ParameterError("x", x, "finite numbers")
    flat = xs.reshape(-1)
    ax = np.abs(flat)
    c = np.where(ax > 0, ax, 1.0)
    if quad.qmax is None:
        r_end = ax + quad.tail
    else:
        r_end = np.full_like(ax, quad.qmax)
    tmax = np.sqrt(np.maximum(r_end**2 - ax**2, 0.0))
    smax = np.arcsinh(tmax / c)
    u, wu = gauss_legendre_panels(0.0, 1.0, quad.panels, quad.order)
    s = smax[:, None] * u[None, :]
    t = c[:, None] * np.sinh(s)
    jac = smax[:, None] * wu[None, :] * c[:, None] * np.cosh(s)
    xx = flat[:, None]
    if axis == "y":
        vals = np.asarray(density(xx, t), float) + np.asarray(density(xx, -t), float)
    else:
        vals = np.asarray(density(t, xx), float) + np.asarray(density(-t, xx), float)
    out = (vals * jac).sum(axis=1)
    return out.reshape(xs.shape)


class DensityObservables:
    """Mixin: the shared observables contract for any object with ``evaluate(qy, qz)``.

    Optional attributes: ``evaluate_polar(q, phi)`` (default: through ``evaluate``),
    ``polar_quadrature`` (a :class:`PolarQuadrature`), ``marginal_quadrature``.
    All quantities are in q-units (q = kappa p).
    """

    polar_quadrature: PolarQuadrature = PolarQuadrature()
    marginal_quadrature: MarginalQuadrature = MarginalQuadrature()

    def evaluate(self, qy, qz):  # pragma: no cover - provided by the subclass
        raise NotImplementedError

    def evaluate_polar(self, q, phi):
        q, phi = np.asarray(q, float), np.asarray(phi, float)
        return self.evaluate(q * np.cos(phi), q * np.sin(phi))

    def moment(self, n: int, theta, axis: str = "y"):
        """<q_y'^n> or <q_z'^n> in the frame rotated counterclockwise by theta (quadrature)."""
        return polar_moment(self.evaluate_polar, n, theta, axis, self.polar_quadrature)

    def rotated_moments(self, theta, orders: Sequence[int] = (2, 3, 4)) -> dict[str, np.ndarray]:
        return rotated_moments(self.evaluate_polar, theta, orders, self.polar_quadrature)

    def marginal(self, axis: str, x):
        """P(q_y = x) or P(q_z = x), a density per unit q."""
        return marginal(self.evaluate, axis, x, self.marginal_quadrature)

    def summary_moments(self) -> dict[str, float]:
        return summary_moments(self.evaluate_polar, self.polar_quadrature)
