"""Interface position and width from a density profile n(z) (paper Sec. III B, App. D).

The profile of a plate of half-thickness h centred at z = 0 (the cluster frame of
:class:`md.analysis.Profiles`) is fitted, with the profile's standard errors, by::

    n(z) = n_g + (n_l - n_g)/2 [tanh((z + h)/w) - tanh((z - h)/w)]

The paper characterises the interface by dn/dz ~ -n0/lambda with n0 = (n_l + n_g)/2 (App. D,
second assumption), i.e. lambda is the density at the midpoint over the slope there::

    lambda = n0 / |n'(z0)| = w (n_l + n_g) / (n_l - n_g)       ("slope", the default)

``definition="tanh"`` takes lambda = w instead, ``definition="10-90"`` the distance over which
the density goes from 10 % to 90 % of the way between n_g and n_l, lambda = 2 atanh(0.8) w =
2.197 w. eps = sigma / lambda (sigma = 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import curve_fit

from md.analysis._common import tanh_plate
from powdershear import ParameterError, check_choice

__all__ = ["InterfaceFit", "fit_interface", "quick_half_thickness", "DEFINITIONS"]

DEFINITIONS = ("slope", "tanh", "10-90")


@dataclass(frozen=True)
class InterfaceFit:
    """Fitted plate profile, as :func:`fit_interface` returns it: liquid and gas densities, the
    half-thickness h and tanh width w, the interface width ``lam`` and ``eps`` = sigma / lambda
    (by ``definition``), the interface ``positions`` (-h, +h) and the fit's chi^2 per degree of
    freedom; ``*_err`` are one-sigma standard errors from the fit covariance."""

    n_liquid: float
    n_gas: float
    half_thickness: float
    width: float  # tanh width w
    n_liquid_err: float
    n_gas_err: float
    half_thickness_err: float
    width_err: float
    lam: float  # interface width lambda
    lam_err: float
    eps: float  # sigma / lambda
    eps_err: float
    definition: str
    positions: tuple[float, float]  # interface positions in the frame of the fit (-h, +h)
    chi2_dof: float
    dof: int

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


def quick_half_thickness(z_centers: np.ndarray, n: np.ndarray) -> float:
    """Half-thickness of the dense plate from the bins above the midpoint density."""
    lo, hi = np.percentile(n, 10), np.percentile(n, 90)
    dz = z_centers[1] - z_centers[0]
    return 0.5 * dz * float(np.count_nonzero(n > 0.5 * (lo + hi)))


def fit_interface(z_centers, density, stderr=None, definition: str = "slope") -> InterfaceFit:
    """Least-squares tanh fit of a plate profile in the cluster frame (module docstring).

    Parameters
    ----------
    z_centers : array_like
        Bin centres (at least 6), in the frame of the plate's centre.
    density : array_like
        n(z) at the bin centres.
    stderr : array_like, optional
        Standard errors of ``density`` (weights of the fit; non-positive ones are floored).
    definition : {"slope", "tanh", "10-90"}
        How the interface width lambda is read off the fitted tanh.

    Returns
    -------
    InterfaceFit
        Liquid and gas densities, half-thickness, width, lambda and eps = sigma / lambda with
        their standard errors.

    Raises
    ------
    powdershear.ParameterError
        On mismatched or too short arrays, or when there is no plate to fit.

    Examples
    --------
    >>> import numpy as np
    >>> z = np.arange(-7.5, 8.0, 1.0)
    >>> fit = fit_interface(z, 0.425 + 0.375 * np.tanh((4.0 - np.abs(z)) / 1.0))
    >>> round(fit.half_thickness, 2), round(fit.n_liquid, 2), round(fit.n_gas, 2)
    (4.0, 0.8, 0.05)
    """
    definition = check_choice("definition", definition, DEFINITIONS)
    z = np.asarray(z_centers, float)
    n = np.asarray(density, float)
    if z.shape != n.shape or z.ndim != 1 or len(z) < 6:
        raise ParameterError("density", n.shape, "a profile of >= 6 bins matching z_centers")
    if stderr is None:
        sig = None
    else:
        sig = np.asarray(stderr, float).copy()
        good = np.isfinite(sig) & (sig > 0)
        floor = np.min(sig[good]) if good.any() else 1.0
        sig[~good] = floor
    L = (z[-1] - z[0]) + (z[1] - z[0])
    h0 = max(quick_half_thickness(z, n), 0.5)
    p0 = [np.percentile(n, 95), np.percentile(n, 5), min(h0, 0.45 * L), 1.0]
    bounds = ([0.0, 0.0, 0.1, 0.05], [np.inf, np.inf, 0.5 * L, 0.25 * L])
    try:
        p, cov = curve_fit(tanh_plate, z, n, p0=p0, sigma=sig, absolute_sigma=sig is not None,
                           bounds=bounds, maxfev=20000)
    except (RuntimeError, ValueError) as e:
        raise ParameterError("density", "profile", "a plate-like profile (dense centre, dilute "
                             "edges)", f"tanh fit failed: {e}") from None
    n_l, n_g, h, w = p
    if n_l < n_g:
        raise ParameterError("density", "profile", "a plate-like profile",
                             "fitted liquid density below the gas density")
    perr = np.sqrt(np.maximum(np.diag(cov), 0.0))
    res = (n - tanh_plate(z, *p)) / (sig if sig is not None else 1.0)
    dof = max(len(z) - 4, 1)
    chi2 = float(np.sum(res**2)) / dof
    if definition == "slope":
        fac = (n_l + n_g) / (n_l - n_g)
        lam = w * fac
        # gradient of lambda in (n_l, n_g, w)
        dl = np.array([w * (-2 * n_g) / (n_l - n_g) ** 2, w * (2 * n_l) / (n_l - n_g) ** 2, 0.0, fac])
    else:
        c = 1.0 if definition == "tanh" else 2.0 * math.atanh(0.8)
        lam = c * w
        dl = np.array([0.0, 0.0, 0.0, c])
    lam_err = float(math.sqrt(max(dl @ cov @ dl, 0.0)))
    eps = 1.0 / lam
    return InterfaceFit(float(n_l), float(n_g), float(h), float(w), *map(float, perr), float(lam),
                        lam_err, float(eps), float(lam_err / lam**2), definition, (-float(h), float(h)),
                        chi2, dof)
