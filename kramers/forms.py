"""Weak forms of the steady dimensionless Kramers (Fokker-Planck) operator in q (scikit-fem).

The problem (docs/fem.md, docs/units.md; paper Eq. (exponential) in q-units)::

    div_q J = S,   J = grad f + b f,   b = q/|q| + nu q + g q_z e_y,
    J . n = 0 on the boundary,  integral of f = 1.

Multiplying by a test function v and integrating by parts (the boundary term vanishes by the
zero-flux condition) gives the weak form used everywhere here::

    integral J . grad v = - integral S v                                          (W)

Two formulations of (W) are offered.

*plain*: unknown f, ``J = grad f + b f`` with the discontinuous drift q/|q|.

*factored*: ``f = exp(-phi) u`` with ``phi = |q| + q.M q / 2``, M symmetric. Then
``J = exp(-phi) (grad u + (C q) u)`` with ``C = nu I + g N - M``, ``N = [[0, 1], [0, 0]]``,
because ``grad phi = q/|q| + M q`` absorbs the Coulomb drift and the symmetric linear drift.
With M = nu I this is ``exp(-phi)(grad u + g q_z e_y u)`` of the issue; at g = 0 the solution is
u = const exactly; to first order in g, u is the polynomial 1/(2 pi) - g q_y q_z / (4 pi).
For nu > 0 and large g the solver takes M = Sigma^-1, the inverse stationary covariance of the
linear (Ornstein-Uhlenbeck) part, so that u does not grow like a Gaussian in the sheared tail.

Every form takes its coefficients as keyword arguments of ``assemble``: ``wt`` the weight
(``exp(-phi)`` or 1) at the quadrature points, and the 2x2 drift matrix entries ``c00, c01, c10,
c11`` (for the plain form: ``C = nu I + g N``, and ``coul = 1`` switches the q/|q| part on).

Sources (paper App. A, Eqs. (f01_1) and (f10_2) in q-units, kappa = 1):

* order-eps:   ``S_a(q) = a (|q|^2 - 2|q|) sin(theta) exp(-|q|) / (2 pi)``
  (``a = eps A / kappa^4``), whose first-order solution is
  ``a f_1^(0,1)(|q|) sin(theta)`` with ``f_1^(0,1) = -q (3 + q + q^2) exp(-q) / (6 pi)``.
  The source is ``-q_z`` times the derivative of the base state in kappa (App. A: the gradient
  acts on f00 through kappa(n, T)). With drag the base state is
  ``f0_nu(q) = exp(-|q| - nu |q|^2 / 2) / Z(nu)``, and the same derivative at fixed drag gives
  ``S_a = a (|q| - m1(nu)) q_z f0_nu(q)`` with ``m1 = <|q|>`` of f0_nu (2 at nu = 0):
  :func:`source_eps` takes nu;
* order-shear: ``S_g(q) = (|q|/2) sin(2 theta) exp(-|q|) / (2 pi) = q_y q_z exp(-|q|)/(2 pi |q|)``,
  the term ``-div(q_z e_y f00)`` moved to the right; its solution is
  ``f_2^(1,0)(|q|) sin(2 theta)`` with ``f_2^(1,0) = -q^2 exp(-q) / (8 pi)``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.sparse as sp
from scipy.integrate import quad
from skfem import BilinearForm, Functional, LinearForm
from skfem.helpers import dot, grad

from kramers.analytic import f00, f1_01, f2_10

__all__ = [
    "drift_matrix",
    "weight",
    "grad_phi",
    "factored_operator",
    "aniso_operator",
    "assemble_factored",
    "plain_operator",
    "weighted_mass",
    "source_load",
    "source_eps",
    "source_eps_dnu",
    "source_ngrad",
    "source_ngrad_dnu",
    "base_state",
    "radial_moments",
    "source_shear",
    "f00",
    "f1_01",
    "f2_10",
    "integral",
]

_N = np.array([[0.0, 1.0], [0.0, 0.0]])


def drift_matrix(g: float, nu: float) -> np.ndarray:
    """The linear part of the drift, ``nu I + g N``: b = q/|q| + (nu I + g N) q.

    Parameters
    ----------
    g, nu : float
        Shear and drag.

    Returns
    -------
    numpy.ndarray, shape (2, 2)
    """
    return nu * np.eye(2) + g * _N


def grad_phi(x: np.ndarray, M, delta: float = 0.0) -> np.ndarray:
    """``grad phi = q/sqrt(|q|^2 + delta^2) + M q`` of the weight exp(-phi) (M = None: M = 0;
    delta as in :func:`weight`).

    Parameters
    ----------
    x : numpy.ndarray
        Points, shape (2, ...).
    M : numpy.ndarray or None
        The symmetric 2x2 matrix of the weight (None: 0).
    delta : float
        Smoothing of the friction at q = 0 (0: Coulomb's q/|q|).

    Returns
    -------
    numpy.ndarray
        Shaped like x.
    """
    r = np.sqrt(x[0] ** 2 + x[1] ** 2 + delta * delta)
    r = np.where(r > 0, r, 1.0)
    g = np.array([x[0] / r, x[1] / r])
    if M is not None:
        g = g + np.einsum("ij,j...->i...", M, x)
    return g


def weight(x: np.ndarray, M, delta: float = 0.0) -> np.ndarray:
    """``exp(-phi)`` with ``phi = sqrt(|q|^2 + delta^2) + q.M q/2`` at points ``x`` of shape (2, ...).

    With delta > 0 the weight of the factored form carries the friction
    ``q / sqrt(|q|^2 + delta^2)`` instead of Coulomb's q/|q|: linear below |q| ~ delta, Coulomb's
    above (the jump at zero momentum smoothed over delta; used by the affine solver's fits).

    Parameters
    ----------
    x : numpy.ndarray
        Points, shape (2, ...).
    M : numpy.ndarray or None
        The symmetric 2x2 matrix of the weight (None: 0).
    delta : float
        Smoothing of the friction at q = 0 (q-units, >= 0; 0: Coulomb).

    Returns
    -------
    numpy.ndarray
        Shape x.shape[1:].
    """
    r2 = x[0] ** 2 + x[1] ** 2
    phi = np.sqrt(r2 + delta * delta) if delta else np.sqrt(r2)
    if M is not None:
        phi = phi + 0.5 * (M[0, 0] * x[0] ** 2 + (M[0, 1] + M[1, 0]) * x[0] * x[1]
                           + M[1, 1] * x[1] ** 2)
    return np.exp(-phi)


@BilinearForm
def factored_operator(u, v, w):
    """``exp(-phi) (grad u + (C q) u) . grad v`` -- (W) for ``f = exp(-phi) u``."""
    x = w.x
    cq0 = w.c00 * x[0] + w.c01 * x[1]
    cq1 = w.c10 * x[0] + w.c11 * x[1]
    gv = grad(v)
    return w.wt * (dot(grad(u), gv) + u * (cq0 * gv[0] + cq1 * gv[1]))


@BilinearForm
def aniso_operator(u, v, w):
    """``exp(-phi) (B grad u - u B grad phi) . grad v``, B = [[b0, b1], [b1, -b0]]: what an
    anisotropic noise D (I + B) adds to (W) for ``f = exp(-phi) u`` (the flux D grad f =
    exp(-phi) (I + B)(grad u - u grad phi); the weight stays that of the isotropic friction, so
    the isotropic part is :data:`factored_operator`'s). ``gp0``, ``gp1``: grad phi at the
    quadrature points."""
    gu, gv = grad(u), grad(v)
    j0 = w.b0 * (gu[0] - u * w.gp0) + w.b1 * (gu[1] - u * w.gp1)
    j1 = w.b1 * (gu[0] - u * w.gp0) - w.b0 * (gu[1] - u * w.gp1)
    return w.wt * (j0 * gv[0] + j1 * gv[1])


def assemble_factored(basis, wt: np.ndarray, C: np.ndarray | None, beta: np.ndarray | None = None):
    """The matrix of :data:`factored_operator` (same entries, tested) in one vectorised pass.

    skfem evaluates a BilinearForm once per pair of local basis functions (225 for P4), each
    time over all quadrature points; here the local matrices are two einsums over the basis
    values as batched matrix products,
    ``K_ij = sum wt grad phi_j . grad phi_i + phi_j (wt C q) . grad phi_i``.

    In blocks of elements (``_BLOCK``), so that the (elements, basis, points) arrays stay small:
    for P8 (45 functions, 73 points) the whole arrays are ~50 MB each, and their first touch
    in a fresh process costs more than the products. Each element's matrix is the same
    product either way (the same matrix bit for bit).

    Parameters
    ----------
    basis : skfem.Basis
        The element basis on the mesh.
    wt : numpy.ndarray
        The weight at the quadrature points, (elements, points).
    C : numpy.ndarray or None
        The residual drift matrix C = nu I + g N - M.
    beta : numpy.ndarray or None
        The residual drift at the quadrature points, instead of C q.

    Returns
    -------
    scipy.sparse.csc_matrix
    """
    wdx, cq = _weight_and_drift(basis, wt, C, beta)
    ne, n = wdx.shape[0], len(basis.basis)
    loc = np.empty((ne, n, n))
    for lo in range(0, ne, _BLOCK):
        hi = min(lo + _BLOCK, ne)
        phi, gy, gz = _basis_values(basis, slice(lo, hi))
        w = wdx[lo:hi, None, :]
        wy, wz = gy * w, gz * w
        blk = wy @ gy.transpose(0, 2, 1)  # (e, n_test, n_trial)
        blk += wz @ gz.transpose(0, 2, 1)
        blk += (wy * cq[0][lo:hi, None, :] + wz * cq[1][lo:hi, None, :]) @ phi.transpose(0, 2, 1)
        loc[lo:hi] = blk
    # CSC: the format the unit-mass solve reduces and factors (one conversion, not two)
    return _global(basis, loc).tocsc()


# elements per block of assemble_factored: small enough to stay in cache for P8, and P4 is
# indifferent between 64 and 512
_BLOCK = 64


def _weight_and_drift(basis, wt, C, beta):
    """wt dx (e, q) and the residual drift cq (2, e, q): C q, or ``beta`` if given."""
    x = np.asarray(basis.mapping.F(basis.quadrature[0]))  # (2, elements, points)
    cq = np.einsum("ij,jeq->ieq", C, x) if beta is None else beta
    return wt * basis.dx, cq


def _basis_values(basis, elements: slice):
    """Basis values and gradients (phi, gy, gz) on the elements of the slice, each (e, n, q)."""
    return tuple(np.stack([np.asarray(f)[elements] for f in fields], axis=1) for fields in
                 ([b[0] for b in basis.basis], [b[0].grad[0] for b in basis.basis],
                  [b[0].grad[1] for b in basis.basis]))


def _global(basis, loc):
    """The global COO matrix of the local matrices ``loc`` (e, n_test, n_trial)."""
    dofs = basis.element_dofs.T  # (e, n)
    rows = np.broadcast_to(dofs[:, :, None], loc.shape).ravel()
    cols = np.broadcast_to(dofs[:, None, :], loc.shape).ravel()
    return sp.coo_matrix((loc.ravel(), (rows, cols)), shape=(basis.N, basis.N))


@BilinearForm
def plain_operator(u, v, w):
    """``(grad f + (q/|q| + C q) f) . grad v`` -- (W) for the unknown f itself."""
    x = w.x
    r = np.sqrt(x[0] ** 2 + x[1] ** 2)
    r = np.where(r > 0, r, 1.0)
    b0 = w.coul * x[0] / r + w.c00 * x[0] + w.c01 * x[1]
    b1 = w.coul * x[1] / r + w.c10 * x[0] + w.c11 * x[1]
    gv = grad(v)
    return dot(grad(u), gv) + u * (b0 * gv[0] + b1 * gv[1])


@LinearForm
def weighted_mass(v, w):
    """``integral wt v``: the mass of f = wt u is ``m . u``."""
    return w.wt * v


@LinearForm
def source_load(v, w):
    """Right-hand side of (W): ``-S v`` with S given at the quadrature points as ``s``."""
    return -w.s * v


@functools.lru_cache(maxsize=256)
def radial_moments(nu: float, delta: float = 0.0) -> tuple[float, ...]:
    """``I_k = integral_0^inf q^k exp(-phi(q) - nu q^2 / 2) dq`` for k = 0..5 (nu >= 0), with
    ``phi = sqrt(q^2 + delta^2)`` (|q| at delta = 0).

    The base state is ``exp(-phi - nu q^2/2) / (2 pi I_1)``; its ``<|q|^j>`` is ``I_{j+1} / I_1``.
    At nu = delta = 0, ``I_k = k!``.
    """
    nu, delta = float(nu), float(delta)
    if nu == 0.0 and delta == 0.0:
        return tuple(float(np.prod(np.arange(1, k + 1))) for k in range(6))
    # quad to 1e-13 relative: the integrands are smooth and decay at least like exp(-q)
    return tuple(quad(lambda q, k=k: q**k * np.exp(-math.sqrt(q * q + delta * delta) - 0.5 * nu * q * q),
                      0.0, np.inf, epsabs=0.0, epsrel=1e-13, limit=200)[0] for k in range(6))


@functools.lru_cache(maxsize=256)
def _phi_moments(nu: float, delta: float) -> tuple[float, float, float]:
    """``<phi>``, ``<q^2>`` and ``<phi q^2>`` of the base state (phi = sqrt(q^2 + delta^2))."""
    I = radial_moments(nu, delta)
    if delta == 0.0:
        return I[2] / I[1], I[3] / I[1], I[4] / I[1]

    def m(fn):
        return quad(lambda q: q * fn(q) * np.exp(-math.sqrt(q * q + delta * delta) - 0.5 * nu * q * q),
                    0.0, np.inf, epsabs=0.0, epsrel=1e-13, limit=200)[0] / I[1]
    return (m(lambda q: math.sqrt(q * q + delta * delta)), I[3] / I[1],
            m(lambda q: math.sqrt(q * q + delta * delta) * q * q))


def base_state(r: np.ndarray, nu: float = 0.0, delta: float = 0.0) -> np.ndarray:
    """The isotropic steady state ``exp(-phi(r) - nu r^2 / 2) / Z``, unit mass in 2D, with
    ``phi = sqrt(r^2 + delta^2)`` (``f00`` at nu = delta = 0)."""
    r = np.asarray(r, dtype=float)
    if nu == 0.0 and delta == 0.0:
        return f00(r)
    phi = np.sqrt(r * r + delta * delta)
    return np.exp(-phi - 0.5 * nu * r * r) / (2 * np.pi * radial_moments(nu, delta)[1])


def source_eps(x: np.ndarray, a: float, nu: float = 0.0, delta: float = 0.0) -> np.ndarray:
    """``S_a = a (phi - <phi>) q_z f0(|q|)``, phi = sqrt(|q|^2 + delta^2): the order-eps source on
    the base state of drag nu and friction smoothing delta (module docstring); at
    nu = delta = 0 the paper's ``a (q - 2) q_z f00(q)`` (Eq. (f01_1)).

    Parameters
    ----------
    x : numpy.ndarray
        Points, shape (2, ...).
    a : float
        The source's strength.
    nu : float
        The drag of the base state (>= 0).
    delta : float
        The smoothing of the friction at q = 0 (>= 0).

    Returns
    -------
    numpy.ndarray
    """
    r = np.sqrt(x[0] ** 2 + x[1] ** 2)
    m1 = _phi_moments(nu, delta)[0]
    phi = np.sqrt(r * r + delta * delta) if delta else r
    return a * (phi - m1) * x[1] * base_state(r, nu, delta)


def source_eps_dnu(x: np.ndarray, a: float, nu: float, delta: float = 0.0) -> np.ndarray:
    """``d S_a / d nu`` (:func:`source_eps`), for the exact derivatives of the affine solver."""
    r = np.sqrt(x[0] ** 2 + x[1] ** 2)
    m1, q2, phiq2 = _phi_moments(nu, delta)
    dm1 = -0.5 * (phiq2 - m1 * q2)  # d<h>/dnu = -(<h q^2> - <h><q^2>)/2
    dlogf = -0.5 * r * r + 0.5 * q2
    phi = np.sqrt(r * r + delta * delta) if delta else r
    return a * x[1] * base_state(r, nu, delta) * (-dm1 + (phi - m1) * dlogf)


def source_ngrad(x: np.ndarray, b: float, nu: float = 0.0, delta: float = 0.0) -> np.ndarray:
    """``S_b = b q_z f0(|q|)``: the source of the tracers' own density gradient (the streaming
    term -p_z d(n f0)/dz with n varying, beside App. A's kappa-gradient :func:`source_eps`), on
    the base state of drag nu and friction smoothing delta; the arguments as for
    :func:`source_eps`, ``b`` the strength. At nu = delta = 0 its first-order solution is
    ``-b q (3 + q) sin(theta) f00 / 2`` (tests/test_md_analysis_models.py)."""
    r = np.sqrt(x[0] ** 2 + x[1] ** 2)
    return b * x[1] * base_state(r, nu, delta)


def source_ngrad_dnu(x: np.ndarray, b: float, nu: float, delta: float = 0.0) -> np.ndarray:
    """``d S_b / d nu`` (:func:`source_ngrad`), for the exact derivatives of the affine solver."""
    r = np.sqrt(x[0] ** 2 + x[1] ** 2)
    q2 = _phi_moments(nu, delta)[1]
    return b * x[1] * base_state(r, nu, delta) * (-0.5 * r * r + 0.5 * q2)


def source_shear(x: np.ndarray, g: float) -> np.ndarray:
    """``S_g = g q_y q_z f00(q) / q``: ``-div(g q_z e_y f00)`` (paper Eq. (f10_2)).

    Parameters
    ----------
    x : numpy.ndarray
        Points, shape (2, ...).
    g : float
        The source's strength b.

    Returns
    -------
    numpy.ndarray
    """
    r = np.sqrt(x[0] ** 2 + x[1] ** 2)
    r = np.where(r > 0, r, 1.0)
    return g * x[0] * x[1] * f00(r) / r


@Functional
def integral(w):
    """``integral h`` of a field ``h`` given at the quadrature points."""
    return w.h
