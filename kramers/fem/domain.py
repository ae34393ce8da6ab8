"""The domain and its truncation: the Ornstein-Uhlenbeck covariance of the linear drift, the
tail shares that set the radius, the closed form at g = 0, and the choice between the disk
and the ellipse."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad
from scipy.special import gammainccinv

from powdershear import ParameterError, check_choice, check_int, check_real

__all__ = ["ou_covariance", "choose_radius", "ellipse_radius", "exact_g0", "strong_shear",
           "choose_domain", "domain_radius", "tail_fraction", "TRUNCATION_SHARE"]

TRUNCATION_SHARE = 0.1  # the radius leaves this share of tol to the truncation


def ou_covariance(g: float, nu: float) -> np.ndarray:
    """Stationary covariance Sigma of dq = -(nu I + g N) q dtau + sqrt(2) dW (nu > 0):
    ``Sigma = [[1/nu + g^2/(2 nu^3), -g/(2 nu^2)], [-g/(2 nu^2), 1/nu]]`` (solves
    A Sigma + Sigma A^T = 2 I; checked in tests/test_fem.py against scipy's Lyapunov solver).

    Parameters
    ----------
    g : float
        Shear.
    nu : float
        Drag, > 0.

    Returns
    -------
    numpy.ndarray, shape (2, 2)

    Raises
    ------
    ParameterError
        nu <= 0 (no stationary covariance).
    """
    if nu <= 0:
        raise ParameterError("nu", nu, "> 0 for an Ornstein-Uhlenbeck covariance")
    return np.array([[1 / nu + g**2 / (2 * nu**3), -g / (2 * nu**2)], [-g / (2 * nu**2), 1 / nu]])


def tail_fraction(R: float, s2: float | None, coulomb: bool = True, power: int = 0) -> float:
    """Weight outside radius R of the radial density ``r^(1 + power) exp(-c r - r^2/(2 s2))``,
    c = 1 with the Coulomb factor, c = 0 without (s2=None: nu = 0). ``power`` = n gives the
    share of the moment <|q|^n> carried by |q| > R."""
    c = 1.0 if coulomb else 0.0

    def dens(r):
        return r ** (1 + power) * math.exp(-c * r - (r * r / (2 * s2) if s2 else 0.0))

    tot = quad(dens, 0, np.inf, limit=200)[0]
    out = quad(dens, R, np.inf, limit=200)[0]
    return out / tot


def choose_radius(g: float, nu: float, tol: float, a: float = 0.0, moment_order: int = 0) -> float:
    """R such that the mass outside |q| = R, and the share of <|q|^n> outside it for every
    n <= ``moment_order``, is below ``tol`` (a priori, conservative).

    g = 0: the exact radial density r exp(-r - nu r^2/2). nu > 0, g != 0: the isotropic
    Gaussian with the largest variance s2 of the Ornstein-Uhlenbeck covariance, without the
    Coulomb factor (measured: at g = 10, nu = 1 the Coulomb factor exp(-r) does not hold along
    the sheared axis, and a radius that assumed it cut 1% of <q^2>). At nu = 0 and g != 0 there
    is no tail to bound (no steady state): the g = 0 radius is returned and the solver flags
    the result as truncation dependent. The tail share grows with n, so n = ``moment_order``
    decides.

    Parameters
    ----------
    g, nu : float
        Shear and drag.
    tol : float
        The largest truncated share.
    a : float
        Gradient source (does not change the tail).
    moment_order : int
        Highest n whose share of <|q|^n> counts, 0..12.

    Returns
    -------
    float
        The radius, at least 6, or 30 standard deviations of the Gaussian if that is less
        (a strong drag: beyond it the weight is below exp(-450) and the mesh would hold
        nothing but zeros).

    Raises
    ------
    ParameterError
        moment_order out of range.
    """
    n = check_int("moment_order", moment_order, 0, 12)
    s2 = float(np.linalg.eigvalsh(ou_covariance(g, nu)).max()) if nu > 0 else None
    coulomb = g == 0 or nu == 0
    floor = 6.0 if s2 is None else min(6.0, 30.0 * math.sqrt(s2))
    if s2 is None or not coulomb:
        # closed forms: r^(1+n) e^-r (nu = 0) has the tail share Q(2 + n, R), the Gaussian
        # r^(1+n) exp(-r^2/(2 s2)) has Q(1 + n/2, R^2/(2 s2)) (Q the regularized upper
        # incomplete gamma function; the bisection below agrees to its tolerance, tested)
        if s2 is None:
            return max(float(gammainccinv(2.0 + n, tol)), floor)
        return max(math.sqrt(2.0 * s2 * float(gammainccinv(1.0 + n / 2.0, tol))), floor)
    lo, hi = 1.0, 10.0
    if not tail_fraction(lo, s2, coulomb, n) > tol:  # a strong drag: the tail ends below 1
        lo, hi = 0.0, 1.0
    while tail_fraction(hi, s2, coulomb, n) > tol:
        hi *= 1.5
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if tail_fraction(mid, s2, coulomb, n) > tol:
            lo = mid
        else:
            hi = mid
    return max(hi, floor)


def ellipse_radius(tol: float, moment_order: int = 0) -> float:
    """R_x with the Gaussian weight of x = L^-1 q outside |x| = R_x below ``tol``, for the mass
    and for <|q|^n>, n = ``moment_order``: |q|^n = |x|^n |L e|^n, the angular factor cancels,
    and the share is the regularized upper incomplete gamma function Q(1 + n/2, R_x^2/2)."""
    return math.sqrt(2.0 * float(gammainccinv(1.0 + moment_order / 2.0, tol)))


def exact_g0(qy, qz, nu: float = 0.0, radius: float = math.inf):
    """Closed form at g = a = 0: ``exp(-|q| - nu q^2/2) / Z`` (zero flux on any domain; Z for
    the disk of the given radius, by quadrature of the radial integral).

    Parameters
    ----------
    qy, qz : array_like
        Components of q, broadcasting.
    nu : float
        Drag.
    radius : float
        Radius of the disk (inf: the whole plane).

    Returns
    -------
    numpy.ndarray
        The density, 0 outside the disk.
    """
    r = np.sqrt(np.asarray(qy, float) ** 2 + np.asarray(qz, float) ** 2)
    z = 2 * math.pi * quad(lambda s: s * math.exp(-s - nu * s * s / 2), 0, radius, limit=200,
                           epsabs=0, epsrel=1e-13)[0]
    return np.where(r <= radius, np.exp(-r - nu * r * r / 2) / z, 0.0)


def strong_shear(g: float, nu: float) -> bool:
    """Where the ellipse is the default domain: |g| > 2 nu, where the disk's mesh stops
    coarsening its tail (docs/fem.md, "Where the ellipse starts").

    Parameters
    ----------
    g, nu : float
        Shear and drag.

    Returns
    -------
    bool
    """
    return abs(g) > 2 * nu


def choose_domain(domain: str, g: float, nu: float, formulation: str) -> str:
    domain = check_choice("domain", domain, ("auto", "disk", "ellipse"))
    if domain == "auto":
        domain = "ellipse" if (nu > 0 and formulation == "factored" and strong_shear(g, nu)) \
            else "disk"
    if domain == "ellipse" and nu == 0:
        raise ParameterError("domain", domain, "disk when nu = 0 (no Gaussian tail)")
    return domain


def domain_radius(domain, radius, g, nu, tol, moment_order):
    """(R, R_x, L): the radius (semi-major axis on the ellipse), and on the ellipse R_x and the
    Cholesky factor L of Sigma (q = L x maps |x| <= R_x onto the domain)."""
    share = TRUNCATION_SHARE * tol
    if domain == "disk":
        if radius is None:
            return _radius_in_range(choose_radius(g, nu, share, moment_order=moment_order), g, nu,
                                    None), math.nan, None
        return check_real("radius", radius, 1.0, 2000.0), math.nan, None
    Sig = ou_covariance(g, nu)
    lam_max = float(np.linalg.eigvalsh(Sig).max())
    if radius is None:  # standard 2D normal in x = L^-1 q
        Rx = ellipse_radius(share, moment_order)
        R = _radius_in_range(Rx * math.sqrt(lam_max), g, nu, lam_max)
    else:
        R = check_real("radius", radius, 1.0, 2000.0)
        Rx = R / math.sqrt(lam_max)
    return R, Rx, np.linalg.cholesky(Sig)


def _radius_in_range(R: float, g: float, nu: float, variance: float | None) -> float:
    """The automatic radius, refused beyond the range of an explicit one (no mesh resolves
    q = 0 and a tail that long together): the drag is what makes the tail that long."""
    if R > 2000.0:
        raise ParameterError("nu", nu, f"a drag whose Gaussian tail fits a radius <= 2000 at "
                             f"g = {g:g} (raise nu or lower |g|)",
                             f"the tail needs R = {R:.3g}; Ornstein-Uhlenbeck variance "
                             f"{variance if variance is not None else R * R:.3g}")
    return R
