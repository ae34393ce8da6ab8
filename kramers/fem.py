"""Finite-element solver (scikit-fem) of the steady 2D Kramers equation in q for any shear.

Solves (dimensionless, docs/units.md; paper Eq. (exponential) at steady state
with kappa = 1, plus the optional viscous drag nu and the first-order sources of App. A)::

    div_q( grad f + (q/|q|) f + nu q f + g q_z e_y f ) = S   on |q| <= R,
    zero normal flux on |q| = R,   integral of f = 1,

with the weak forms of :mod:`kramers.forms`. Methods (docs/fem.md has the measurements):

* ``formulation="factored"`` (default): ``f = exp(-phi) u``, ``phi = |q| + q.M q/2``; the
  Coulomb cusp and the Gaussian decay live in the weight, u is smooth (a constant at g = 0, a
  quadratic polynomial to first order in g), so P3/P4 elements converge fast.
* ``formulation="plain"``: f itself, with the discontinuous drift q/|q| (the naive baseline).
* meshes: ``mesh="graded"`` rings of vertices around a vertex at q = 0, spacing growing
  geometrically from ``h_min`` to ``h_max``; ``mesh="uniform"``: scikit-fem's refined disk. On
  the ellipse domain (large shear with drag) "graded" is isotropic in q (:func:`ellipse_mesh`);
  ``mesh="image"`` is the linear image of the graded disk mesh.
* error estimate: a second solve with all spacings 1.5 times larger; the difference, scaled by
  the expected error ratio (N_coarse/N_fine)^k, estimates the error of the finer solution
  (Richardson; calibrated against exact and fine reference solutions in tests/test_fem.py,
  docs/fem.md). The adaptive loop refines to the scale the estimate predicts.
* unit mass: the columns of K sum to zero (conservation), so one equation is redundant; the
  row and column of the dof at q = 0 are dropped, the homogeneous problem is solved with
  u(0) = 1 (and a source problem with u(0) = 0 from the same LU factors) and the result is
  scaled to m . u = 1 (``m`` the weighted mass vector). The residual of the dropped equation
  is reported as ``multiplier``. (A bordered system [[K, m], [m^T, 0]] is the textbook
  alternative; its dense row and column cost 3-30x more fill in SuperLU, docs/fem.md.)

The second-moment identity (multiply the equation by q^2/2, integrate, use the zero flux)::

    <|q|> + nu <q^2> + g <q_y q_z> = 2 - B - integral (q^2/2) S,   B = oint f (q . n) ds

(B = R oint_{|q|=R} f ds on the disk) is evaluated for every solution; ``boundary_term`` is B.

At nu = 0 and g != 0 the untruncated model has no steady state (docs/fem.md "Shear without
drag"); the solver then solves on the requested disk, repeats at a larger radius and
reports ``steady = False`` with the change of the moments and the density and flux at the
boundary (:func:`radius_study`).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import Delaunay
from skfem import (
    Basis,
    ElementTriP1,
    ElementTriP2,
    ElementTriP3,
    ElementTriP4,
    FacetBasis,
    MeshTri,
)

from kramers import forms
from kramers.elements import MAX_ORDER, lagrange_triangle
from powdershear import ParameterError, check_choice, check_finite_result, check_int, check_real

__all__ = [
    "FEMSolution",
    "solve",
    "solve_scene",
    "disk_mesh",
    "ellipse_mesh",
    "ou_covariance",
    "choose_radius",
    "radius_study",
    "exact_g0",
    "relative_l2_difference",
    "AffineSolver",
]

# scikit-fem's own up to P4, then kramers.elements' Lagrange triangles (P5 ... P8)
_ELEMENTS = {1: ElementTriP1, 2: ElementTriP2, 3: ElementTriP3, 4: ElementTriP4,
             **{p: lagrange_triangle(p) for p in range(5, MAX_ORDER + 1)}}
_MAX_INTORDER = 19  # the highest triangle quadrature of scikit-fem

# --------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------
def disk_mesh(radius: float, h_max: float = 1.0, h_min: float = 1e-3, grading: float = 0.35,
              kind: str = "graded", refine: int = 0, tail: float = 0.0, s2: float | None = None,
              r0: float = 2.0) -> MeshTri:
    """A triangulation of the disk |q| <= radius with a vertex at q = 0.

    ``kind="graded"``: rings at radii r_0 = 0, r_1 = h_min, r_{k+1} = r_k + h(r_k) (the last
    one moved to ``radius``), each with a multiple of 4 vertices about 2 pi r / h apart (so the
    mesh is mirror symmetric), joined by a Delaunay triangulation. The spacing is
    ``h(r) = min(max(h_min, grading r), h_max) exp(tail max(0, psi(r) - psi(r0)))`` with
    ``psi(r) = r + r^2/(2 s2)``, the slowest radial decay exponent of f: where f is
    exponentially small its absolute error may be exponentially larger, so with ``tail`` =
    1/(order + 1) the elements grow as fast as the accuracy needed there allows.
    ``kind="uniform"``: scikit-fem's ``init_circle`` refined until the edge length is below
    ``h_max`` (``refine`` more times if asked).
    """
    R = check_real("radius", radius, 0.0, lo_open=True)
    h_max = check_real("h_max", h_max, 0.0, lo_open=True)
    if kind == "uniform":
        m = MeshTri.init_circle(0)
        m = MeshTri(m.p * R, m.t)
        while _max_edge(m) > h_max:
            m = _refine_circle(m, R)
        for _ in range(refine):
            m = _refine_circle(m, R)
        return m
    h_min = check_real("h_min", h_min, 0.0, lo_open=True)
    grading = check_real("grading", grading, 0.0, lo_open=True)
    if h_max > R / 2:
        raise ParameterError("h_max", h_max, f"<= radius/2 = {R / 2:g}", "mesh too coarse")

    def psi(r):
        return r + (r * r / (2 * s2) if s2 else 0.0)

    def spacing(r):
        h = min(max(h_min, grading * r), h_max)
        if tail > 0:
            h *= math.exp(min(50.0, tail * max(0.0, psi(r) - psi(r0))))
        return min(h, R / 3)

    radii = _ring_radii(R, min(h_min, R / 4), spacing)
    pts = [np.zeros((2, 1))]
    for k, r in enumerate(radii[1:], start=1):
        h = spacing(r)
        n = 4 * max(2, int(math.ceil(2 * math.pi * r / h / 4)))  # mirror symmetric rings
        ang = 2 * math.pi * (np.arange(n) + 0.5 * (k % 2)) / n
        pts.append(np.vstack([r * np.cos(ang), r * np.sin(ang)]))
    p = np.hstack(pts)
    tri = Delaunay(p.T)
    t = tri.simplices.T.copy()
    # drop slivers of zero area that Delaunay may produce on co-circular points
    a = _areas(p, t)
    t = np.ascontiguousarray(t[:, np.abs(a) > 1e-14 * R**2])
    m = MeshTri(np.ascontiguousarray(p), t)
    for _ in range(refine):
        m = _refine_circle(m, R)
    return m


def ellipse_mesh(L: np.ndarray, rx: float, h_max: float = 1.0, h_min: float = 1e-3,
                 grading: float = 0.3, tail: float = 0.0) -> MeshTri:
    """A triangulation of the ellipse |L^-1 q| <= rx that is isotropic in q, graded toward q = 0.

    Vertices: q = 0, circles |q| = r_k with the spacing ``h(r) = min(max(h_min, grading r),
    h_max)`` of :func:`disk_mesh` (each a multiple of 4 vertices, so the mesh is symmetric
    under q -> -q), kept where they are more than 0.6 h inside the ellipse, and the ellipse
    itself sampled at the local spacing; Delaunay triangulation. ``tail`` > 0 thins the
    vertices where the Gaussian weight is small, by ``exp(tail max(0, |x|^2/2 - 2))``,
    x = L^-1 q.

    Measured at (g, nu) = (10, 1), P4 (docs/fem.md): 11.5k dofs give a relative L2 error of
    4.7e-5 where the linear image of the disk mesh (elements ~10 times longer along the
    sheared axis than across) gave 3.5e-3 with 15k dofs: the Gaussian is in the weight, and
    what is left in u varies on the scale of the friction, |q| ~ 1, in every direction.
    """
    L = np.asarray(L, float)
    Li = np.linalg.inv(L)
    rx = check_real("rx", rx, 0.0, lo_open=True)
    h_max = check_real("h_max", h_max, 0.0, lo_open=True)
    h_min = check_real("h_min", h_min, 0.0, lo_open=True)

    def h_iso(r):
        return np.minimum(np.maximum(h_min, grading * r), h_max)

    def h_at(q):
        h = h_iso(np.sqrt((q**2).sum(0)))
        if tail > 0:
            x2 = ((Li @ q) ** 2).sum(0)
            h = h * np.exp(np.minimum(50.0, tail * np.maximum(0.0, x2 / 2 - 2.0)))
        return h

    # the boundary, at the local spacing (arc length in q over h, integrated in the x angle)
    phi = np.linspace(0.0, 2 * math.pi, 20001)
    qb = L @ (rx * np.vstack([np.cos(phi), np.sin(phi)]))
    s = np.concatenate([[0.0], np.cumsum(np.sqrt((np.diff(qb, axis=1) ** 2).sum(0)) / h_at(qb[:, :-1]))])
    nb = 4 * max(4, int(math.ceil(s[-1] / 4)))
    tb = np.interp(np.arange(nb) * s[-1] / nb, s, phi)
    pts = [np.zeros((2, 1)), L @ (rx * np.vstack([np.cos(tb), np.sin(tb)]))]
    r_end = math.sqrt(float(np.linalg.eigvalsh(L @ L.T).max())) * rx
    r, k = min(h_min, rx / 4), 1
    while r < r_end:
        hr = float(h_iso(r))
        n = 4 * max(2, int(math.ceil(2 * math.pi * r / hr / 4)))
        ang = 2 * math.pi * (np.arange(n) + 0.5 * (k % 2)) / n
        q = r * np.vstack([np.cos(ang), np.sin(ang)])
        xq = Li @ q
        x = np.sqrt((xq**2).sum(0))
        # distance to the boundary ~ (rx - |x|) / |grad_q |x||
        grad = np.sqrt(((Li.T @ xq) ** 2).sum(0)) / np.maximum(x, 1e-300)
        hq = h_at(q)
        keep = (rx - x) / grad > 0.6 * hq
        if tail > 0 and keep.any():  # every (hq/hr)-th vertex of the ring, in angle order
            sel = np.flatnonzero(keep)
            acc = np.floor(np.cumsum(hr / hq[sel]) + 1e-9)
            keep = np.zeros(n, bool)
            keep[sel[np.diff(np.concatenate([[-1.0], acc])) > 0]] = True
        pts.append(q[:, keep])
        r += hr
        k += 1
    p = np.hstack(pts)
    t = Delaunay(p.T).simplices.T.copy()
    a = _areas(p, t)
    t = t[:, np.abs(a) > 1e-14 * rx**2]
    return MeshTri(np.ascontiguousarray(p), np.ascontiguousarray(t))


def _ring_radii(R: float, r1: float, spacing) -> list[float]:
    """0, r1, r1 + h(r1), ... with the last ring moved to R (dropped if closer than 0.3 h)."""
    radii = [0.0, r1]
    while True:
        r = radii[-1]
        step = spacing(r)
        if r + step >= R - 0.3 * step:
            break
        radii.append(r + step)
    radii.append(R)
    return radii


def _areas(p, t):
    x0, x1, x2 = p[:, t[0]], p[:, t[1]], p[:, t[2]]
    return 0.5 * ((x1[0] - x0[0]) * (x2[1] - x0[1]) - (x2[0] - x0[0]) * (x1[1] - x0[1]))


def _max_edge(m: MeshTri) -> float:
    e = m.p[:, m.facets[0]] - m.p[:, m.facets[1]]
    return float(np.sqrt((e**2).sum(0)).max())


def _refine_circle(m: MeshTri, R: float) -> MeshTri:
    """Uniform refinement with the new boundary vertices projected onto the circle."""
    m2 = m.refined()
    b = m2.boundary_nodes()
    p = m2.p.copy()
    r = np.sqrt((p[:, b] ** 2).sum(0))
    p[:, b] *= R / r
    return MeshTri(np.ascontiguousarray(p), np.ascontiguousarray(m2.t))


# --------------------------------------------------------------------------------------------
# reduced models, tails
# --------------------------------------------------------------------------------------------
def ou_covariance(g: float, nu: float) -> np.ndarray:
    """Stationary covariance Sigma of dq = -(nu I + g N) q dtau + sqrt(2) dW (nu > 0):
    ``Sigma = [[1/nu + g^2/(2 nu^3), -g/(2 nu^2)], [-g/(2 nu^2), 1/nu]]`` (solves
    A Sigma + Sigma A^T = 2 I; checked in tests/test_fem.py against scipy's Lyapunov solver)."""
    if nu <= 0:
        raise ParameterError("nu", nu, "> 0 for an Ornstein-Uhlenbeck covariance")
    return np.array([[1 / nu + g**2 / (2 * nu**3), -g / (2 * nu**2)], [-g / (2 * nu**2), 1 / nu]])


def _tail_fraction(R: float, s2: float | None, coulomb: bool = True, power: int = 0) -> float:
    """Weight outside radius R of the radial density ``r^(1 + power) exp(-c r - r^2/(2 s2))``,
    c = 1 with the Coulomb factor, c = 0 without (s2=None: nu = 0). ``power`` = n gives the
    share of the moment <|q|^n> carried by |q| > R."""
    from scipy.integrate import quad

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
    """
    n = check_int("moment_order", moment_order, 0, 12)
    s2 = float(np.linalg.eigvalsh(ou_covariance(g, nu)).max()) if nu > 0 else None
    coulomb = g == 0 or nu == 0
    if s2 is None or not coulomb:
        # closed forms: r^(1+n) e^-r (nu = 0) has the tail share Q(2 + n, R), the Gaussian
        # r^(1+n) exp(-r^2/(2 s2)) has Q(1 + n/2, R^2/(2 s2)) (Q the regularized upper
        # incomplete gamma function; the bisection below agrees to its tolerance, tested)
        from scipy.special import gammainccinv

        if s2 is None:
            return max(float(gammainccinv(2.0 + n, tol)), 6.0)
        return max(math.sqrt(2.0 * s2 * float(gammainccinv(1.0 + n / 2.0, tol))), 6.0)
    lo, hi = 1.0, 10.0
    while _tail_fraction(hi, s2, coulomb, n) > tol:
        hi *= 1.5
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _tail_fraction(mid, s2, coulomb, n) > tol:
            lo = mid
        else:
            hi = mid
    return max(hi, 6.0)


def _ellipse_radius(tol: float, moment_order: int = 0) -> float:
    """R_x with the Gaussian weight of x = L^-1 q outside |x| = R_x below ``tol``, for the mass
    and for <|q|^n>, n = ``moment_order``: |q|^n = |x|^n |L e|^n, the angular factor cancels,
    and the share is the regularized upper incomplete gamma function Q(1 + n/2, R_x^2/2)."""
    from scipy.special import gammainccinv

    return math.sqrt(2.0 * float(gammainccinv(1.0 + moment_order / 2.0, tol)))


def exact_g0(qy, qz, nu: float = 0.0, radius: float = math.inf):
    """Closed form at g = a = 0: ``exp(-|q| - nu q^2/2) / Z`` (zero flux on any domain; Z for
    the disk of the given radius, by quadrature of the radial integral)."""
    from scipy.integrate import quad

    r = np.sqrt(np.asarray(qy, float) ** 2 + np.asarray(qz, float) ** 2)
    z = 2 * math.pi * quad(lambda s: s * math.exp(-s - nu * s * s / 2), 0, radius, limit=200,
                           epsabs=0, epsrel=1e-13)[0]
    return np.where(r <= radius, np.exp(-r - nu * r * r / 2) / z, 0.0)


# --------------------------------------------------------------------------------------------
# the solution object
# --------------------------------------------------------------------------------------------
@dataclass
class FEMSolution:
    """A finite-element solution in q-units, with the shared observables contract.

    ``evaluate``, ``moment``, ``rotated_moments``, ``marginal``, ``summary_moments`` and
    ``grid`` have the same names and meanings as on the analytic solution.
    """

    g: float
    nu: float
    a: float
    radius: float
    order: int
    formulation: str
    mesh: MeshTri = field(repr=False)
    basis: Basis = field(repr=False)
    coeffs: np.ndarray = field(repr=False)
    M: np.ndarray | None = field(repr=False)
    dofs: int = 0
    seconds: float = 0.0
    error_estimate: float = math.nan
    discretization_error: float = math.nan
    truncation_error: float = math.nan
    boundary_term: float = math.nan
    identity_residual: float = math.nan
    multiplier: float = math.nan  # residual of the equation dropped for the mass constraint
    shear_source: float = 0.0
    steady: bool = True
    steady_reason: str = ""
    model: str = ""
    converged: bool = True
    message: str = ""
    radius_study: list = field(default_factory=list)
    boundary: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    domain: str = "disk"
    to_unit: np.ndarray | None = field(default=None, repr=False)  # q -> x with the domain |x| <= rx
    radius_unit: float = math.nan
    moment_order: int = 2  # the truncation radius holds <|q|^n> for n <= moment_order
    moment_error: dict = field(default_factory=dict)  # estimated relative errors of the moments
    convergence_rate: float = math.nan  # k in e ~ dofs^-k used by the estimate
    moment_truncation_error: float = math.nan  # share of <|q|^moment_order> outside the domain
    _qp: Any = field(default=None, repr=False)
    _fq: Any = field(default=None, repr=False)
    _bd: dict = field(default_factory=dict, repr=False)  # boundary integrals by quadrature order
    _finder: Any = field(default=None, repr=False)
    _exact: dict = field(default_factory=dict, repr=False)  # g = 0: errors measured exactly

    # ---- quadrature data ---------------------------------------------------------------
    def _f_at_qp(self):
        """(x, f) at the quadrature points of the solution's basis, shapes (2, e, p) and (e, p);
        computed once (the moments, the extrema and the error estimate all need them)."""
        if self._fq is None:
            b = self.basis
            x = np.asarray(b.mapping.F(b.quadrature[0]))
            f = np.asarray(b.interpolate(self.coeffs))
            if self.formulation == "factored":
                f = f * forms.weight(x, self.M)
            self._fq = (x, f)
        return self._fq

    def _quad(self):
        """Quadrature points (2, N) and weights f dx (N) of the solution on its mesh."""
        if self._qp is None:
            x, f = self._f_at_qp()
            self._qp = (x.reshape(2, -1), (f * self.basis.dx).ravel())
        return self._qp

    @property
    def moment_error_max(self) -> float:
        """Largest estimated relative error of the summary moments (0 without an estimate)."""
        return max(self.moment_error.values(), default=0.0)

    @property
    def mass(self) -> float:
        return float(self._quad()[1].sum())

    def _nodal_and_qp_values(self):
        """f at the vertices and at the quadrature points (no point location needed)."""
        b = self.basis
        f = self._f_at_qp()[1]
        pv = self.mesh.p
        uv = self.coeffs[b.nodal_dofs[0]]
        if self.formulation == "factored":
            uv = uv * forms.weight(pv, self.M)
        return np.concatenate([uv.ravel(), f.ravel()])

    @property
    def min_f(self) -> float:
        """Minimum of f over the vertices and quadrature points."""
        return float(self._nodal_and_qp_values().min())

    @property
    def max_f(self) -> float:
        return float(self._nodal_and_qp_values().max())

    # ---- point values ------------------------------------------------------------------
    def evaluate(self, qy, qz):
        """The density f(q_y, q_z) in q-units (0 outside the domain); arrays broadcast."""
        qy, qz = np.broadcast_arrays(np.asarray(qy, float), np.asarray(qz, float))
        shape = qy.shape
        pts = np.vstack([qy.ravel(), qz.ravel()])
        if pts.shape[1] == 0:
            return np.zeros(shape)
        return self._values_at(pts)[0].reshape(shape)

    def _values_at(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f, element) at the points pts (2, n): 0 and -1 outside the domain."""
        elems = self._locate(pts)
        out = np.zeros(pts.shape[1])
        ok = elems >= 0
        if ok.any():
            out[ok] = self._eval_in(pts[:, ok], elems[ok])
        return out, elems

    def _locate(self, pts: np.ndarray) -> np.ndarray:
        """The element of the mesh holding each point of pts (2, n); -1 outside the domain."""
        if self._finder is None:
            self._finder = _TriFinder(self.mesh.p, self.mesh.t)
        elems = np.full(pts.shape[1], -1, dtype=np.int64)
        xu = pts if self.to_unit is None else self.to_unit @ pts
        rx = self.radius if self.to_unit is None else self.radius_unit
        inside = np.sqrt((xu**2).sum(0)) <= rx * (1 + 1e-12)
        if inside.any():
            pin = pts[:, inside]
            elems[inside] = np.asarray(self._finder(pin[0], pin[1]))  # -1 outside the polygon
        return elems

    def _eval_in(self, pts, elems):
        m = self.mesh
        t = m.t[:, elems]
        p0, p1, p2 = m.p[:, t[0]], m.p[:, t[1]], m.p[:, t[2]]
        a00, a10 = p1[0] - p0[0], p1[1] - p0[1]
        a01, a11 = p2[0] - p0[0], p2[1] - p0[1]
        det = a00 * a11 - a01 * a10
        dx, dy = pts[0] - p0[0], pts[1] - p0[1]
        X = np.vstack([(a11 * dx - a01 * dy) / det, (-a10 * dx + a00 * dy) / det])
        elem = self.basis.elem
        dofs = self.basis.element_dofs[:, elems]
        if hasattr(elem, "lbasis_values"):  # kramers.elements: all functions in one product
            u = np.einsum("ij,ij->j", self.coeffs[dofs], elem.lbasis_values(X))
        else:
            u = np.zeros(pts.shape[1])
            for i in range(dofs.shape[0]):
                phi = elem.lbasis(X, i)[0]
                u += self.coeffs[dofs[i]] * phi
        if self.formulation == "factored":
            u *= forms.weight(pts, self.M)
        return u

    # ---- moments -----------------------------------------------------------------------
    def raw_moment(self, k: int, l: int) -> float:
        """<q_y^k q_z^l> over the domain."""
        x, fw = self._quad()
        return _dot(fw, x[0] ** k * x[1] ** l)

    def moment(self, n: int, theta=0.0, axis: str = "y"):
        """<q_y'^n> (axis "y") or <q_z'^n> (axis "z") in the frame rotated by theta,
        q_y' = q cos(phi - theta), q_z' = q sin(phi - theta); theta may be an array."""
        n = check_int("n", n, 0, 12)
        check_choice("axis", axis, ("y", "z"))
        th = np.asarray(theta, float)
        c, s = np.cos(th), np.sin(th)
        if axis == "y":  # q_y' = c q_y + s q_z
            cy, cz = c, s
        else:  # q_z' = -s q_y + c q_z
            cy, cz = -s, c
        out = np.zeros_like(th)
        for k in range(n + 1):
            out = out + math.comb(n, k) * cy**k * cz ** (n - k) * self.raw_moment(k, n - k)
        return out if out.ndim else float(out)

    def rotated_moments(self, theta, orders=(2, 3, 4)) -> dict:
        return {f"{ax}{n}": self.moment(n, theta, ax) for n in orders for ax in ("y", "z")}

    def summary_moments(self) -> dict:
        x, fw = self._quad()
        r = np.sqrt((x**2).sum(0))
        return {"mean_abs_q": _dot(fw, r), "mean_q2": _dot(fw, r * r),
                "mean_qy_qz": _dot(fw, x[0] * x[1]), "mass": float(fw.sum())}

    def marginal(self, axis: str, x, panels: int = 96, points: int = 8):
        """P(q_y = x) (axis "y") or P(q_z = x) (axis "z"): f integrated along the chord
        (composite Gauss-Legendre, split at the other coordinate = 0 where the cusp is)."""
        check_choice("axis", axis, ("y", "z"))
        xs = np.atleast_1d(np.asarray(x, float))
        gx, gw = np.polynomial.legendre.leggauss(points)
        out = np.zeros(xs.shape)
        for i, xv in enumerate(xs):
            if abs(xv) >= self.radius:
                continue
            half = math.sqrt(self.radius**2 - xv**2) * (1 - 1e-12)
            edges = np.concatenate([-_graded_edges(half, panels // 2)[::-1],
                                    _graded_edges(half, panels // 2)[1:]])
            lo, hi = edges[:-1], edges[1:]
            zz = (0.5 * (hi - lo)[:, None] * gx[None, :] + 0.5 * (hi + lo)[:, None]).ravel()
            ww = (0.5 * (hi - lo)[:, None] * gw[None, :]).ravel()
            vals = self.evaluate(np.full_like(zz, xv), zz) if axis == "y" else \
                self.evaluate(zz, np.full_like(zz, xv))
            out[i] = _dot(ww, vals)
        return out if np.ndim(x) else float(out[0])

    def grid(self, n: int = 101, extent: float | None = None):
        """(qy, qz, f) on an n x n grid over [-extent, extent]^2 (default: the domain)."""
        n = check_int("n", n, 2, 4000)
        e = self.radius if extent is None else check_real("extent", extent, 0.0, lo_open=True)
        ax = np.linspace(-e, e, n)
        qy, qz = np.meshgrid(ax, ax, indexing="xy")
        return qy, qz, self.evaluate(qy, qz)

    def to_dict(self) -> dict:
        return {
            "units": "q = kappa p; density per unit q^2",
            "g": self.g, "nu": self.nu, "a": self.a, "model": self.model,
            "formulation": self.formulation, "order": self.order,
            "mass": self.mass, "min_f": self.min_f, "max_f": self.max_f, "dofs": self.dofs,
            "seconds": self.seconds, "error_estimate": self.error_estimate,
            "discretization_error": self.discretization_error,
            "moment_error": self.moment_error, "moment_order": self.moment_order,
            "convergence_rate": self.convergence_rate,
            "moment_truncation_error": self.moment_truncation_error,
            "truncation_error": self.truncation_error, "radius": self.radius,
            "domain": self.domain,
            "boundary_term": self.boundary_term, "identity_residual": self.identity_residual,
            "multiplier": self.multiplier, "steady": self.steady,
            "steady_reason": self.steady_reason, "converged": self.converged,
            "message": self.message, "moments": self.summary_moments(),
            "boundary": self.boundary, "radius_study": self.radius_study,
            "timings": self.timings,
        }


def _dot(a, b) -> float:
    """a . b of two vectors by einsum: a 1D BLAS dot product (np.dot) took 8 ms for 3e4 entries
    when OpenBLAS's threads competed with other processes for the cores, einsum 0.01 ms."""
    return float(np.einsum("i,i->", np.ravel(a), np.ravel(b)))


class _TriFinder:
    """The triangle of a triangulation (p, t) that contains each point, -1 outside: candidates
    are the triangles with the nearest centroids (a k-d tree), tested by barycentric
    coordinates; the few points that none of them contains are tested against every triangle
    whose bounding box holds them. Same answers as matplotlib's trifinder (tested), without
    importing matplotlib (0.3 s, more than the solve it served)."""

    def __init__(self, p: np.ndarray, t: np.ndarray):
        from scipy.spatial import cKDTree

        self.p, self.t = p, t
        x0, x1, x2 = p[:, t[0]], p[:, t[1]], p[:, t[2]]
        a00, a10, a01, a11 = x1[0] - x0[0], x1[1] - x0[1], x2[0] - x0[0], x2[1] - x0[1]
        det = a00 * a11 - a01 * a10
        # per triangle: x0 and the inverse of [x1 - x0, x2 - x0] (x -> reference coordinates)
        self.aff = np.ascontiguousarray(np.array([x0[0], x0[1], a11 / det, -a01 / det,
                                                  -a10 / det, a00 / det]).T)  # (e, 6)
        self.lo = np.minimum(np.minimum(x0, x1), x2)
        self.hi = np.maximum(np.maximum(x0, x1), x2)
        self.tree = cKDTree(((x0 + x1 + x2) / 3).T)
        self.eps = 1e-12

    def _inside(self, pts, cand):
        """Which candidate triangles cand (n, k) contain the points pts (2, n)."""
        a = self.aff[cand]  # (n, k, 6): one gather
        dx = pts[0][:, None] - a[..., 0]
        dy = pts[1][:, None] - a[..., 1]
        X = a[..., 2] * dx + a[..., 3] * dy
        Y = a[..., 4] * dx + a[..., 5] * dy
        e = self.eps
        return (X >= -e) & (Y >= -e) & (X + Y <= 1 + e)

    def __call__(self, x, y) -> np.ndarray:
        pts = np.vstack([np.ravel(x), np.ravel(y)]).astype(float)
        n, ne = pts.shape[1], self.t.shape[1]
        out = np.full(n, -1, dtype=np.int64)
        todo = np.arange(n)
        for k in (4, 40):
            if todo.size == 0:
                break
            k = min(k, ne)
            cand = self.tree.query(pts[:, todo].T, k)[1].reshape(todo.size, k)
            ins = self._inside(pts[:, todo], cand)
            hit = ins.any(1)
            out[todo[hit]] = cand[hit, ins[hit].argmax(1)]
            todo = todo[~hit]
        chunk = max(1, 2**19 // ne)  # the rest (near strong grading, or outside the polygon)
        for c in range(0, todo.size, chunk):
            idx = todo[c:c + chunk]
            px, py = pts[0, idx][:, None], pts[1, idx][:, None]
            ip, ie = np.nonzero((self.lo[0] <= px) & (px <= self.hi[0]) & (self.lo[1] <= py)
                                & (py <= self.hi[1]))
            ins = self._inside(pts[:, idx[ip]], ie[:, None])[:, 0]
            ip, ie = ip[ins], ie[ins]
            first = np.unique(ip, return_index=True)[1]  # np.nonzero is row-major: lowest e
            out[idx[ip[first]]] = ie[first]
        return out.reshape(np.shape(x))


def _graded_edges(half: float, n: int) -> np.ndarray:
    """0 = e_0 < ... < e_n = half, fine near 0 (where the cusp of f is)."""
    s = np.linspace(0.0, 1.0, n + 1)
    return half * s**2


# --------------------------------------------------------------------------------------------
# assembly and solve
# --------------------------------------------------------------------------------------------
def _assemble_and_solve(mesh, order, g, nu, a, formulation, M, intorder, s_shear=0.0):
    """Assemble (W) and solve it with unit mass. Returns (basis, u, multiplier, timings)."""
    t0 = time.perf_counter()
    basis, K, m, rhs = _assemble(mesh, order, g, nu, a, formulation, M, intorder, s_shear)
    t1 = time.perf_counter()
    why = ""
    try:
        u, lam = _solve_unit_mass(basis, K, m, rhs)
        if lam > _UNRESOLVED_MULTIPLIER:
            why = f"the dropped conservation equation is left with a residual of {lam:.1e}"
    except RuntimeError as e:  # singular: the shear is what the mesh does not resolve
        why = str(e)
    if why:
        raise _Unresolved("g", g, f"a shear that the finite-element mesh resolves at nu = {nu:g} "
                          "(raise nu or max_dofs, lower h_max, or lower |g|)",
                          f"singular system with {basis.N} dofs: {why}") from None
    return basis, u, lam, {"assemble": t1 - t0, "solve": time.perf_counter() - t1}


def _assemble(mesh, order, g, nu, a, formulation, M, intorder, s_shear=0.0):
    """The operator K of (W), the weighted mass vector m (mass of f = m . u) and the load."""
    basis = Basis(mesh, _ELEMENTS[order](), intorder=intorder)
    x = np.asarray(basis.global_coordinates())
    D = forms.drift_matrix(g, nu)
    if formulation == "factored":
        C = D - (M if M is not None else 0.0)
        wt = forms.weight(x, M)
        K = forms.assemble_factored(basis, wt, C)
    else:
        wt = np.ones(x.shape[1:])
        K = forms.plain_operator.assemble(basis, coul=1.0, c00=D[0, 0], c01=D[0, 1],
                                          c10=D[1, 0], c11=D[1, 1])
    m = forms.weighted_mass.assemble(basis, wt=wt)
    s = np.zeros(x.shape[1:])
    if a != 0.0:
        s = s + forms.source_eps(x, a)
    if s_shear != 0.0:
        s = s + forms.source_shear(x, s_shear)
    rhs = forms.source_load.assemble(basis, s=s) if np.any(s) else np.zeros(basis.N)
    return basis, K, m, rhs


def _solve_unit_mass(basis, K, m, rhs):
    """Solve K u = rhs with m . u = 1 without densifying (returns u and the multiplier).

    The columns of K sum to zero (conservation), so one equation is redundant. Drop the row and
    column of the dof at q = 0, solve the homogeneous problem with u_0 = 1 and the source
    problem with u_0 = 0 from one factorisation, then fix the multiple of the homogeneous
    solution by the mass. The residual of the dropped equation is the multiplier."""
    N = basis.N
    i0 = int(np.argmin((basis.doflocs**2).sum(0)))
    keep = np.concatenate([np.arange(i0), np.arange(i0 + 1, N)])
    As, d, col0 = _reduce_and_scale(K, i0)
    rhs_h = -col0 * d
    B = np.column_stack([rhs_h, rhs[keep] * d]) if np.any(rhs) else rhs_h[:, None]
    sols = _sparse_solve(As, B)  # RuntimeError when exactly singular (the caller names g)
    uh = np.empty(N)
    uh[keep] = sols[:, 0] * d
    uh[i0] = 1.0
    u = uh / _dot(m, uh)
    if sols.shape[1] > 1:
        us = np.zeros(N)
        us[keep] = sols[:, 1] * d
        u = u + us - _dot(m, us) * u
    # the dropped equation holds when the others do (conservation): report its residual
    r = K @ u - rhs
    return u, float(abs(r[i0]) / max(np.abs(K).max(), 1e-300))


def _reduce_and_scale(K, i0: int):
    """(D K_r D in CSC, d, column i0 of K without row i0): K_r is K without row and column i0,
    D = diag(d) with d = |diag K_r|^-1/2 (the factored weight spans many decades between q = 0
    and R). One pass over the CSC arrays instead of sliced and multiplied sparse copies."""
    Kc = K.tocsc()
    Kc.sum_duplicates()  # canonical: sorted, unique indices
    N = Kc.shape[0]
    ip, ix, dat = Kc.indptr, Kc.indices, Kc.data
    col0 = np.zeros(N)
    sl = slice(ip[i0], ip[i0 + 1])
    col0[ix[sl]] = dat[sl]
    col0 = np.delete(col0, i0)
    d = np.abs(np.delete(Kc.diagonal(), i0))
    d = 1.0 / np.sqrt(np.where(d > 0, d, d[d > 0].min() if np.any(d > 0) else 1.0))
    col = np.repeat(np.arange(N), np.diff(ip))
    keep = (col != i0) & (ix != i0)
    rows, cols, vals = ix[keep], col[keep], dat[keep]
    rows = rows - (rows > i0)
    cols = cols - (cols > i0)
    indptr = np.zeros(N, dtype=ip.dtype)
    np.cumsum(np.bincount(cols, minlength=N - 1), out=indptr[1:])
    As = sp.csc_matrix((vals * d[rows] * d[cols], rows.astype(ix.dtype), indptr), shape=(N - 1, N - 1))
    return As, d, col0


def _sparse_solve(A, B):
    """SuperLU with a minimum-degree ordering of A + A^T and diagonal-preferring pivoting
    (measured: 3-30x less time than the default COLAMD on these meshes, docs/fem.md), one step
    of iterative refinement (two when the residual is in [1e-10, 1e-8): if the second gains less
    than 2x the residual is rounding); falls back to COLAMD with partial pivoting if the
    residual is not small. Out of memory in SuperLU (a singular system) is a RuntimeError."""
    try:
        lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1,
                       options={"SymmetricMode": True})
    except MemoryError:  # SuperLU's fill exploded: a singular system (pivots refused)
        raise RuntimeError("SuperLU ran out of memory (a singular system)") from None
    X = lu.solve(B)
    X += lu.solve(B - A @ X)  # one step of iterative refinement
    bmax = max(np.abs(B).max(), 1e-300)
    res = np.abs(A @ X - B).max() / bmax
    if 1e-10 <= res < 1e-8:  # a second step: if it gains nothing, the residual is rounding
        X2 = X + lu.solve(B - A @ X)  # (P5 ... P8 stall at 3e-10 ... 6e-10, docs/fem.md)
        res2 = np.abs(A @ X2 - B).max() / bmax
        X, res = X2, (0.0 if res2 > 0.5 * res else res2)
    if not res < 1e-10:
        lu = spla.splu(A, permc_spec="COLAMD")
        X = lu.solve(B)
        X += lu.solve(B - A @ X)
    return X


#: the residual of the equation dropped for the unit mass (conservation; ``multiplier``) above
#: which a level counts as unresolved: ~1e-15 when the system is solved (every case measured),
#: 7.5e-6 for P8 at (20, 1) on a mesh 2.1 wide, whose f then dips to -2e-5 of its maximum
_UNRESOLVED_MULTIPLIER = 1e-8


class _Unresolved(ParameterError):
    """The system of one mesh is not solved: LU fails, or the dropped conservation equation
    keeps a residual above _UNRESOLVED_MULTIPLIER. At strong shear: elements too coarse for the
    drift (the adaptive loop then starts finer, :func:`_adaptive_solve`)."""


def relative_l2_difference(s1: FEMSolution, s2: FEMSolution | Any) -> float:
    """||f1 - f2|| / ||f2|| in L2 over the quadrature points of s1's mesh.

    ``s2`` may be a FEMSolution, anything with ``evaluate(qy, qz)``, or a callable."""
    x, f1 = s1._f_at_qp()  # s1 at its own quadrature points
    dx = s1.basis.dx
    ev = s2.evaluate if hasattr(s2, "evaluate") else s2
    f2 = ev(x[0], x[1])
    return float(np.sqrt(np.sum((f1 - f2) ** 2 * dx) / np.sum(f2**2 * dx)))


def _triangle_areas(m: MeshTri) -> np.ndarray:
    a, b = m.p[:, m.t[1]] - m.p[:, m.t[0]], m.p[:, m.t[2]] - m.p[:, m.t[0]]
    return 0.5 * np.abs(a[0] * b[1] - a[1] * b[0])


def _difference_and_refinement(fine: FEMSolution, coarse: FEMSolution) -> tuple[float, float]:
    """(d, rho): d = ||f_fine - f_coarse|| / ||f_coarse|| in L2 over the quadrature points of
    the fine mesh (as :func:`relative_l2_difference`), and rho the local refinement between the
    two meshes where that difference lives: the ratio A_coarse / A_fine of the areas of the two
    elements holding each quadrature point (a local ratio of dof densities), averaged
    geometrically with the weights of the squared difference. Where the spacings of both meshes
    are bounded alike (h_min at q = 0, the caps on h and on the grading) the dofs do not scale
    with the mesh, and the ratio of the dof counts understates the refinement where the error is
    (at (1, 1), tol 1e-4: 1.66 against 1.91 here; docs/fem.md)."""
    x, f1 = fine._f_at_qp()
    dx = fine.basis.dx
    f2, el = coarse._values_at(np.vstack([x[0].ravel(), x[1].ravel()]))
    f2 = f2.reshape(f1.shape)
    d2 = (f1 - f2) ** 2 * dx
    d = float(np.sqrt(np.einsum("ij->", d2) / np.einsum("ij,ij->", f2 * f2, dx)))
    af = np.broadcast_to(_triangle_areas(fine.mesh)[:, None], f1.shape).ravel()
    ac = np.where(el >= 0, _triangle_areas(coarse.mesh)[np.maximum(el, 0)], af)  # outside: no change
    w = d2.ravel()
    tot = float(np.einsum("i->", w))
    rho = math.exp(float(np.einsum("i,i->", w, np.log(ac / af))) / tot) if tot > 0 else math.nan
    return d, rho


def _boundary_data(sol: FEMSolution, intorder: int) -> dict:
    """Integrals over the boundary: B = oint f q.n, oint f, max f, and the outward flux
    (computed once per solution and quadrature order)."""
    if intorder not in sol._bd:
        sol._bd[intorder] = _boundary_integrals(sol, intorder)
    return sol._bd[intorder]


def _boundary_integrals(sol: FEMSolution, intorder: int) -> dict:
    fb = FacetBasis(sol.mesh, sol.basis.elem, intorder=intorder)
    x = np.asarray(fb.global_coordinates())
    n = np.asarray(fb.normals)
    uf = fb.interpolate(sol.coeffs)
    u, ug = np.asarray(uf), np.asarray(uf.grad)
    if sol.formulation == "factored":
        wt = forms.weight(x, sol.M)
        f = wt * u
        # grad f = wt (grad u - (q/|q| + M q) u)
        gf = wt * (ug - forms.grad_phi(x, sol.M) * u)
    else:
        f = u
        gf = ug
    r = np.sqrt((x**2).sum(0))
    D = forms.drift_matrix(sol.g, sol.nu)
    b = x / r + np.einsum("ij,j...->i...", D, x)
    J = gf + b * f
    ds = fb.dx
    qn = (x * n).sum(0)
    return {
        "B": float(np.sum(f * qn * ds)),
        "circle_integral_f": float(np.sum(f * ds)),
        "max_f": float(np.abs(f).max()),
        "normal_flux_l1": float(np.sum(np.abs((J * n).sum(0)) * ds)),
        "length": float(ds.sum()),
    }


def _second_moment_identity(sol: FEMSolution, B: float) -> tuple[float, float]:
    """Residual of <|q|> + nu <q^2> + g <q_y q_z> = 2 mass - B - int (q^2/2) S."""
    x, fw = sol._quad()
    r = np.sqrt((x**2).sum(0))
    lhs = _dot(fw, r + sol.nu * r * r + sol.g * x[0] * x[1])
    sq = 0.0
    if sol.a != 0.0 or sol.shear_source != 0.0:
        b = sol.basis
        xx = b.mapping.F(b.quadrature[0])
        src = forms.source_eps(xx, sol.a) + forms.source_shear(xx, sol.shear_source)
        sq = float(np.sum(0.5 * (xx**2).sum(0) * src * b.dx))
    rhs = 2 * fw.sum() - B - sq
    return float(lhs - rhs), float(lhs)


# --------------------------------------------------------------------------------------------
# public entry
# --------------------------------------------------------------------------------------------
# Convergence exponent k of the relative L2 error in the number of dofs, e ~ N^-k, when all
# spacings of the graded mesh are scaled together (factored form). Asymptotically (p + 1)/2; P4
# measured 2.6 ... 4 at (g, nu) = (0.5, 1), (1, 1), (2, 1) between 3e3 and 3e4 dofs (docs/fem.md).
_RATE = {1: 1.0, 2: 1.5, 3: 2.0, 4: 3.0,
         # P6 and P8 measured at (10, 1) and (1, 1) (docs/fem.md); P5, P7 between them
         5: 3.0, 6: 3.25, 7: 3.5, 8: 3.75}
# moments are linear functionals of f: their error falls like h^(2p) = N^-p (superconvergence;
# measured faster still at (1, 1), P4: <q^2> 7e-8 -> 8e-10 for twice the dofs)
_MOMENT_RATE = {1: 1.0, 2: 2.0, 3: 3.0, 4: 4.0,
                # above P4 no faster rate than f's is assumed: not measured (the moments' errors
                # there, ~1e-11 ... 1e-13 at (10, 1), sit at the reference's accuracy)
                **{p: _RATE[p] for p in range(5, MAX_ORDER + 1)}}
# relative L2 error at scale 1 measured at (g, nu) = (1, 1): only sets the first mesh for a tol
_ERR_AT_SCALE1 = {1: 1e-3, 2: 1e-6, 3: 1e-7, 4: 7e-9, 5: 1e-9, 6: 6e-11, 7: 2e-11, 8: 1e-11}
# the same on the isotropic ellipse mesh, measured at (10, 1), P4 (6.6e-6 with 24k dofs); the
# other orders are scaled alike (not measured; the adaptive loop corrects a wrong first guess)
_ERR_AT_SCALE1_ELLIPSE = {k: v * 6.6e-6 / 7e-9 for k, v in _ERR_AT_SCALE1.items() if k <= 4}
_ERR_AT_SCALE1_ELLIPSE.update({5: 1.5e-7, 6: 3.4e-8, 7: 5e-9, 8: 6e-10})  # P6, P8 measured
_STEP = 1.5  # the coarse solution of the error estimate has all spacings 1.5 times larger
_TRUNCATION_SHARE = 0.1  # the radius leaves this share of tol to the truncation


@dataclass
class _Setup:
    """The validated parameters of one :func:`solve` call and the model choices made from them."""

    g: float
    nu: float
    a: float
    shear_source: float
    tol: float
    order: int
    formulation: str
    mesh_kind: str
    intorder: int
    M: np.ndarray | None
    model: str
    domain: str
    radius: float
    auto_radius: bool
    radius_unit: float  # R_x of the ellipse q.Sigma^-1 q <= R_x^2 (nan on the disk)
    L: np.ndarray | None  # q = L x on the ellipse
    h_max: float
    h_min: float
    grading: float
    tail: float
    refine: int
    scale0: float
    s2: float | None
    estimate: bool
    adapt: bool
    max_dofs: int
    study_radius: bool
    moment_order: int
    auto_h: bool = True  # h_max chosen by the solver (not given)


def solve(g: float = 0.0, nu: float = 0.0, a: float = 0.0, tol: float = 1e-8,
          radius: float | None = None, order: int | None = None, formulation: str = "factored",
          mesh: str = "graded", h_max: float | None = None, h_min: float = 2e-3,
          grading: float = 0.3, intorder: int | None = None, weight: str = "auto",
          estimate: bool = True, adapt: bool = True, max_dofs: int = 150_000,
          study_radius: bool = True, refine: int = 0, shear_source: float = 0.0,
          tail: float | None = None, domain: str = "auto",
          moment_order: int = 2) -> FEMSolution:
    """Solve the steady Kramers equation in q-units; see the module docstring.

    Parameters: shear ``g`` (any sign; negative g is the mirror image q_y -> -q_y), drag
    ``nu >= 0``, gradient source strength ``a`` (paper's first-order eps source, App. A),
    target relative error ``tol`` of f (L2) and of the reported moments, disk ``radius``
    (default: from the tail, so that the truncated share of the mass and of <|q|^n>,
    n <= ``moment_order``, is below tol/10), element ``order`` 1..8 (P1 ... P4 scikit-fem's, P5 ...
    P8 :mod:`kramers.elements`; default: 4, and 8 on the ellipse mesh at tol <= 1e-7, where
    it is 2x faster and reaches 1e-8 at (10, 1)), ``formulation`` "factored"
    or "plain", ``mesh`` "graded", "uniform" or "image" with spacing ``h_max`` (near q = 0: ``h_min``,
    growing by ``grading``; default: chosen from tol), quadrature ``intorder`` (default
    max(2 order, 6), + 4 with a source or on the ellipse, at most 19), ``weight`` "auto" or "ou"
    (M = Sigma^-1 of the Ornstein-Uhlenbeck part when nu > 0; measured 10-50x smaller errors
    than M = nu I at g = nu = 1, docs/fem.md), "iso" (M = nu I) or "none" (M = 0).
    ``domain``: "disk" (|q| <= R), "ellipse" (q.Sigma^-1 q <= R_x^2, the level set of the
    Ornstein-Uhlenbeck density, with a mesh isotropic in q and graded toward q = 0
    (:func:`ellipse_mesh`; ``mesh="image"``: the linear image of the graded disk mesh, elements
    stretched along the sheared tail, 70x larger errors at (10, 1)); ``radius`` is then its
    semi-major axis, ``h_max`` the spacing in q) or "auto"
    (ellipse when nu > 0 and |g| > 2 nu, where the disk's tail would not coarsen). At nu > 0 the
    truncated mass is below tol either way, so the domain does not change the answer.
    ``tail``: growth rate of the elements where f is small (default 0.5/(order+1) for the
    factored form when g = 0 or |g| <= 2 nu, else 0; see :func:`disk_mesh`; 1/(order+1)
    produced negative values ~1e-7 max f at (1, 1)).
    ``shear_source``: strength b of the order-shear source S_g (kramers.forms.source_shear),
    so that at g = 0 the exact solution is f00 + b f_2^(1,0) sin 2 theta.
    ``estimate``: also solve on a mesh with all spacings 1.5 times larger and estimate the
    error of the returned solution from the difference (:func:`_estimate_error`); at g = 0
    (u = const exact, :func:`_weight_exact`) the error is measured by a second quadrature
    instead (:func:`_quadrature_error`), with no second solve; ``adapt``:
    refine until the estimate is below tol (up to ``max_dofs``).
    """
    t_start = time.perf_counter()
    st = _setup(g=g, nu=nu, a=a, tol=tol, radius=radius, order=order, formulation=formulation,
                mesh=mesh, h_max=h_max, h_min=h_min, grading=grading, intorder=intorder,
                weight=weight, estimate=estimate, adapt=adapt, max_dofs=max_dofs,
                study_radius=study_radius, refine=refine, shear_source=shear_source, tail=tail,
                domain=domain, moment_order=moment_order)
    t_setup = time.perf_counter() - t_start
    sol, target, big = _adaptive_solve(st)
    t0 = time.perf_counter()
    _finish(st, sol, target, big)
    sol.timings["setup"] = t_setup
    sol.timings["finish"] = time.perf_counter() - t0
    sol.seconds = time.perf_counter() - t_start
    sol.timings["total"] = sol.seconds
    if not sol.converged:
        warnings.warn("kramers.fem.solve: " + sol.message, RuntimeWarning, stacklevel=2)
    return sol


# ---- setup: validation and model choice ------------------------------------------------------
def _setup(*, g, nu, a, tol, radius, order, formulation, mesh, h_max, h_min, grading, intorder,
           weight, estimate, adapt, max_dofs, study_radius, refine, shear_source, tail, domain,
           moment_order) -> _Setup:
    g = check_real("g", g)
    if abs(g) > 200:
        raise ParameterError("g", g, "|g| <= 200")
    from kramers.scene import A_MAX, NU_MAX

    nu = check_real("nu", nu, 0.0, NU_MAX)
    a = check_real("a", a, -A_MAX, A_MAX)
    shear_source = check_real("shear_source", shear_source, -A_MAX, A_MAX)
    tol = check_real("tol", tol, 1e-13, 0.1)
    formulation = check_choice("formulation", formulation, ("factored", "plain"))
    mesh_kind = check_choice("mesh", mesh, ("graded", "uniform", "image"))
    weight = check_choice("weight", weight, ("auto", "iso", "ou", "none"))
    max_dofs = check_int("max_dofs", max_dofs, 100)
    moment_order = check_int("moment_order", moment_order, 0, 12)
    domain = _choose_domain(domain, g, nu, formulation)
    order = _choose_order(domain, mesh_kind, tol) if order is None else \
        check_int("order", order, 1, MAX_ORDER)
    if intorder is None:  # sources are not smooth at q = 0; the ellipse's elements are long
        hard = a != 0 or shear_source != 0 or domain == "ellipse"  # (measured: docs/fem.md;
        # on the isotropic ellipse mesh too: intorder 8 left 4.6e-6 in the moments at 11.5k dofs)
        intorder = min(max(2 * order, 6) + (4 if hard else 0), _MAX_INTORDER)
    intorder = check_int("intorder", intorder, 1, _MAX_INTORDER)
    R, Rx, L = _choose_radius(domain, radius, g, nu, tol, moment_order)
    explicit_h = h_max is not None
    iso_ellipse = domain == "ellipse" and mesh_kind == "graded"
    scale0 = 1.0 if h_max is not None else _first_scale(order, tol, iso_ellipse)
    if g == 0 and a == 0 and shear_source == 0 and formulation == "factored" and h_max is None:
        scale0 = max(scale0, 1.0)  # u = const is in every space: only quadrature errs
    h_max = _default_h(g, nu, order, tol, iso_ellipse) if h_max is None else h_max
    h_max = check_real("h_max", h_max, 0.0, lo_open=True)
    if explicit_h and (R / h_max) ** 2 * order**2 * math.pi > 10 * max_dofs:  # ~ uniform-mesh dofs
        raise ParameterError("h_max", h_max, f">= {R * order * math.sqrt(math.pi / (10 * max_dofs)):.3g}"
                             f" at radius {R:.3g} and order {order}",
                             f"about {(R / h_max) ** 2 * order**2 * math.pi:.2g} dofs; max_dofs = {max_dofs}")
    if h_max > R / 2 and domain == "disk":
        raise ParameterError("h_max", h_max, f"<= radius/2 = {R / 2:g}",
                             "mesh too coarse to mean anything")
    if tail is None:  # coarsen the tail only where it is diffusive (measured: docs/fem.md)
        mild = g == 0 or (nu > 0 and abs(g) <= 2 * nu)
        tail = 0.5 / (order + 1) if formulation == "factored" and mild else 0.0
    return _Setup(
        g=g, nu=nu, a=a, shear_source=shear_source, tol=tol, order=order,
        formulation=formulation, mesh_kind=mesh_kind, intorder=intorder,
        M=_choose_weight(formulation, weight, g, nu), model=_model_name(g, nu, a),
        domain=domain, radius=R, auto_radius=radius is None, radius_unit=Rx, L=L,
        h_max=h_max, h_min=check_real("h_min", h_min, 0.0, lo_open=True),
        grading=check_real("grading", grading, 0.0, lo_open=True),
        tail=check_real("tail", tail, 0.0, 2.0), refine=check_int("refine", refine, 0, 4),
        scale0=scale0, s2=float(np.linalg.eigvalsh(ou_covariance(g, nu)).max()) if nu > 0 else None,
        estimate=bool(estimate), adapt=bool(adapt), max_dofs=max_dofs,
        study_radius=bool(study_radius), moment_order=moment_order, auto_h=not explicit_h)


#: on the ellipse (strong shear) the default order is 8 at tol <= this, else 4 (docs/fem.md:
#: at (10, 1) P8 took 1.47 s for tol 1e-7 against P4's 3.16 s, and reached 1e-8 with 59k dofs
#: where P4 stops at max_dofs; at tol 1e-6 and above P4's coarser first meshes win)
_HIGH_ORDER_TOL = 1e-7


def _choose_order(domain: str, mesh_kind: str, tol: float) -> int:
    """The element order when none is given: 4, or 8 on the isotropic ellipse mesh at tight tol."""
    if domain == "ellipse" and mesh_kind == "graded" and tol <= _HIGH_ORDER_TOL * (1 + 1e-9):
        return 8
    return 4


def _strong_shear(g: float, nu: float) -> bool:
    """Where the ellipse is the default domain: |g| > 2 nu, where the disk's mesh stops
    coarsening its tail (docs/fem.md: at (2.5, 1), (3, 1), (5, 1) and (10, 2) the disk missed
    tol 1e-8 after 3.5-94 s, the ellipse met it in 0.75-0.93 s; at (2, 1) the disk is faster)."""
    return abs(g) > 2 * nu


def _choose_domain(domain: str, g: float, nu: float, formulation: str) -> str:
    domain = check_choice("domain", domain, ("auto", "disk", "ellipse"))
    if domain == "auto":
        domain = "ellipse" if (nu > 0 and formulation == "factored" and _strong_shear(g, nu)) \
            else "disk"
    if domain == "ellipse" and nu == 0:
        raise ParameterError("domain", domain, "disk when nu = 0 (no Gaussian tail)")
    return domain


def _choose_radius(domain, radius, g, nu, tol, moment_order):
    """(R, R_x, L): the radius (semi-major axis on the ellipse), and on the ellipse R_x and the
    Cholesky factor L of Sigma (q = L x maps |x| <= R_x onto the domain)."""
    share = _TRUNCATION_SHARE * tol
    if domain == "disk":
        if radius is None:
            return _radius_in_range(choose_radius(g, nu, share, moment_order=moment_order), g, nu,
                                    None), math.nan, None
        return check_real("radius", radius, 1.0, 2000.0), math.nan, None
    Sig = ou_covariance(g, nu)
    lam_max = float(np.linalg.eigvalsh(Sig).max())
    if radius is None:  # standard 2D normal in x = L^-1 q
        Rx = _ellipse_radius(share, moment_order)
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


def _choose_weight(formulation: str, weight: str, g: float, nu: float) -> np.ndarray | None:
    """M of the factored weight exp(-|q| - q.M q/2); None for M = 0 or the plain form."""
    if formulation != "factored" or weight == "none" or nu == 0:
        return None
    if weight in ("ou", "auto"):
        return np.linalg.inv(ou_covariance(g, nu))
    return nu * np.eye(2)


def _default_h(g: float, nu: float, order: int, tol: float, iso_ellipse: bool = False) -> float:
    """Spacing far from q = 0 at scale 1 (measured, docs/fem.md): coarser for higher order.

    On the ellipse with the isotropic mesh (:func:`ellipse_mesh`) the spacing is in q: 1.4
    sqrt(lambda_min(Sigma)) for P4 (1.0 at (10, 1): relative L2 error 6.6e-6 with 24k dofs),
    grown with the square root of the aspect ratio beyond 10 so that the first mesh keeps
    about the same number of dofs at larger g/nu."""
    base = {1: 0.25, 2: 0.4, 3: 0.6}.get(order, 0.7)  # P5 ... P8: P4's spacing, the scales of docs/fem.md
    if iso_ellipse:
        lam = np.linalg.eigvalsh(ou_covariance(g, nu))
        aspect = math.sqrt(float(lam[1] / lam[0]))
        return base / 0.7 * 1.4 * math.sqrt(float(lam[0])) * max(1.0, math.sqrt(aspect / 10.0))
    if abs(g) > 1:
        base /= min(4.0, math.sqrt(abs(g)))
    return base


def _first_scale(order: int, tol: float, iso_ellipse: bool = False) -> float:
    """The mesh scale expected to give an error of 0.3 tol at (g, nu) = (1, 1) (on the
    isotropic ellipse mesh: at (10, 1))."""
    e1 = (_ERR_AT_SCALE1_ELLIPSE if iso_ellipse else _ERR_AT_SCALE1)[order]
    s = (0.3 * tol / e1) ** (1.0 / (2 * _RATE[order]))
    return min(max(s, 0.3), 1.5)  # above 1.5 the coarse mesh of the estimate stops coarsening


# ---- domain and mesh -------------------------------------------------------------------------
def _mesh_at(st: _Setup, scale: float, rad: float) -> MeshTri:
    """The mesh of the domain of radius ``rad`` with all spacings (but h_min) times ``scale``."""
    h = st.h_max * scale
    grading = min(0.7, st.grading * scale)
    kw = dict(h_min=st.h_min, grading=grading, kind=st.mesh_kind, refine=st.refine, tail=st.tail)
    if st.domain == "ellipse":
        rx = st.radius_unit * rad / st.radius
        if st.mesh_kind == "graded":
            minor = rx * math.sqrt(float(np.linalg.eigvalsh(st.L @ st.L.T).min()))
            return ellipse_mesh(st.L, rx, h_max=min(h, minor / 2), h_min=st.h_min,
                                grading=grading, tail=st.tail)
        # "image": the linear image q = L x of the graded disk mesh
        kw["kind"] = "graded" if st.mesh_kind == "image" else st.mesh_kind
        msh = disk_mesh(rx, h_max=min(h, rx / 4), s2=1.0, **kw)
        return MeshTri(np.ascontiguousarray(st.L @ msh.p), msh.t)
    if st.mesh_kind == "image":
        kw["kind"] = "graded"
    return disk_mesh(rad, h_max=min(h, rad / 4), s2=st.s2, **kw)


def _level(st: _Setup, scale: float, rad: float | None = None, msh: MeshTri | None = None
           ) -> FEMSolution:
    """Mesh (unless given), assemble and solve at one mesh scale: an FEMSolution without error
    estimates."""
    rad = st.radius if rad is None else rad
    t0 = time.perf_counter()
    msh = _mesh_at(st, scale, rad) if msh is None else msh
    t_mesh = time.perf_counter() - t0
    if msh.t.shape[1] < 8:
        raise ParameterError("h_max", st.h_max * scale, f"< {rad / 2:g}",
                             "mesh too coarse to mean anything")
    basis, u, lam, tm = _assemble_and_solve(msh, st.order, st.g, st.nu, st.a, st.formulation,
                                            st.M, st.intorder, st.shear_source)
    tm["mesh"] = t_mesh
    s = FEMSolution(g=st.g, nu=st.nu, a=st.a, radius=rad, order=st.order,
                    formulation=st.formulation, mesh=msh, basis=basis, coeffs=u, M=st.M,
                    dofs=basis.N, multiplier=lam, model=st.model, timings=tm,
                    shear_source=st.shear_source, domain=st.domain, moment_order=st.moment_order)
    if st.domain == "ellipse":
        s.to_unit, s.radius_unit = np.linalg.inv(st.L), st.radius_unit * rad / st.radius
    return s


# ---- adaptive loop and error estimate ----------------------------------------------------------
def _adaptive_solve(st: _Setup):
    """Solve at the first scale and, with ``estimate``, once more 1.5 times coarser (at g = 0,
    :func:`_weight_exact`, the error is measured instead); while the error exceeds the target,
    go to the scale predicted from it (e ~ N^-k). Returns the
    finest solution (its estimates set), the target and, at nu = 0 != g, the solve at 1.5 R.
    The timings of every level (mesh, assemble, solve) are summed into the returned solution's."""
    s = st.scale0
    tsum: dict = {}

    def level(scale, rad=None, msh=None):
        lv = _level(st, scale, rad, msh)
        for k, v in lv.timings.items():
            tsum[k] = tsum.get(k, 0.0) + v
        tsum["levels"] = tsum.get("levels", 0) + 1
        return lv

    msh = None
    if st.auto_h:  # an explicit h_max is the mesh asked for
        s, msh = _scale_within(st, s)
    exact = st.estimate and _weight_exact(st)
    need_coarse = st.estimate and not exact
    def first_pair(s, msh):
        fine = level(s, msh=msh)
        if not need_coarse:
            return fine, None
        try:
            return fine, level(s * _STEP)
        except _Unresolved:  # a closer coarse level (rho, not the counts, sets the ratio r)
            return fine, level(s * 1.2)

    # a mesh too coarse for a strong drift gives a Galerkin system that is not solved (at
    # (20, 1), P8 with 40k dofs: f dips to -2e-5 of its maximum and the dropped conservation
    # equation keeps a residual of 7.5e-6, _UNRESOLVED_MULTIPLIER); start finer
    for attempt in range(8):
        try:
            fine, coarse = first_pair(s, msh)
            break
        except _Unresolved:
            if not st.auto_h or attempt == 7:
                raise
            s_new = s / 1.25
            while _mesh_dofs(_mesh_at(st, s_new, st.radius), st.order) > st.max_dofs:
                s_new *= 1.05  # the finest mesh within max_dofs
                if s_new >= s / 1.02:
                    raise
            s, msh = s_new, None
    target, big = st.tol, None
    if st.nu == 0 and st.g != 0 and st.study_radius:
        # no steady state: the answer moves with R by far more than tol; spend dofs only down
        # to 1% of that truncation effect
        big = level(s, rad=1.5 * st.radius)
        q1, q2 = fine.summary_moments()["mean_q2"], big.summary_moments()["mean_q2"]
        target = max(st.tol, 0.01 * abs(q2 - q1) / abs(q1))
    if not st.estimate:
        fine.timings = tsum
        return fine, target, big
    # g = 0: u = const solves (W) exactly, so the only error is the quadrature of the weight;
    # it is measured (_quadrature_error), not estimated, and no coarse solve is needed (the
    # coarse solve of the Richardson estimate was made with the first one, above)
    prev = None
    # what the truncation leaves of the target, for f and for the moments (a posteriori; it
    # hardly depends on the mesh)
    trunc = _truncation_estimate(fine, st, _boundary_data(fine, st.intorder)) if big is None \
        else (0.0, 0.0)
    accept = max(target - trunc[0], 0.5 * target)
    # moments compared on f's scale; their measured errors (g = 0) as they are
    scale_m = 1.0 if exact else accept / max(target - trunc[1], 0.5 * target)
    while True:
        t0 = time.perf_counter()
        if exact:
            _quadrature_error(fine)
        else:
            prev = _estimate_error(fine, coarse, prev)
        tsum["estimate"] = tsum.get("estimate", 0.0) + time.perf_counter() - t0
        err = max(fine.discretization_error, fine.moment_error_max * scale_m)
        if not st.adapt or not err > accept:
            break
        s_new = _next_scale(s, err, accept, fine.dofs, st.max_dofs, st.order)
        if s_new is None:
            break
        try:
            nxt = level(s_new)
        except _Unresolved:  # finer than a mesh that solved, yet singular: stop with that one
            break
        if nxt.dofs < 1.1 * fine.dofs:  # the mesh no longer changes with the scale
            break
        coarse, fine, s = fine, nxt, s_new
    if not exact:
        tsum["coarse_dofs"] = fine.timings.get("coarse_dofs", 0)
        tsum["refinement"] = fine.timings.get("refinement", math.nan)
    fine.timings = tsum
    return fine, target, big


def _scale_within(st: _Setup, s: float) -> tuple[float, MeshTri]:
    """The first scale, coarsened until the mesh's dofs (counted before assembling: P_p has
    V + (p - 1) E + (p - 1)(p - 2)/2 T of them) fit in max_dofs, and its mesh: a tight tol
    asked of a hard case would otherwise start with a mesh too fine to solve."""
    for _ in range(30):
        m = _mesh_at(st, s, st.radius)
        if _mesh_dofs(m, st.order) <= st.max_dofs:
            break
        s *= 1.15
    return s, m


def _mesh_dofs(m: MeshTri, p: int) -> int:
    """The dofs of P_p on a mesh, counted before assembling: V + (p - 1) E + (p - 1)(p - 2)/2 T."""
    nv, nt = m.p.shape[1], m.t.shape[1]
    ne = nv + nt - 1  # Euler: V - E + T = 1 on a disk-like domain
    return nv + (p - 1) * ne + (p - 1) * (p - 2) // 2 * nt


def _next_scale(s, err, accept, dofs, max_dofs, order):
    """The scale expected to give 0.6 of the accepted error, at most a factor 2 finer (4x the
    dofs); None when even that would exceed max_dofs by too much to be worth a step."""
    f = (0.6 * accept / err) ** (1.0 / (2 * _RATE[order]))
    f = min(max(f, 0.5), 0.8)
    if dofs / f**2 > max_dofs:
        f = math.sqrt(dofs / max_dofs)
        if f > 0.9:
            return None
    return s * f


def _weight_exact(st: _Setup) -> bool:
    """True when u = const is the exact solution of (W) on any mesh: g = a = 0, no shear
    source, the factored form with M = nu I (then C = nu I - M = 0 and J = exp(-phi) grad u).
    The discrete solution is then that constant (K 1 = 0 exactly), and its only error is the
    quadrature of the weight in the unit mass (:func:`_quadrature_error`)."""
    if st.g != 0 or st.a != 0 or st.shear_source != 0 or st.formulation != "factored":
        return False
    M = np.zeros((2, 2)) if st.M is None else np.asarray(st.M)
    return bool(np.allclose(M, st.nu * np.eye(2), rtol=0.0, atol=1e-14 * max(1.0, st.nu)))


#: Gauss-Legendre points per direction of the collapsed (Duffy) rule of _quadrature_error
_DUFFY_POINTS = 12


def _quadrature_error(sol: FEMSolution) -> None:
    """Set the errors of a solution that is exactly exp(-phi) times a constant c
    (:func:`_weight_exact`) from a second, far more accurate quadrature of the weight on the
    same mesh: a collapsed Gauss-Legendre rule (Duffy) on every triangle, collapsed at the
    vertex q = 0 on the triangles that hold it, where it integrates the cone |q| of the weight
    without loss (|q| = u |v1 + s (v2 - v1)|, smooth in (u, s)). With I_n these integrals
    (n: 1, |q|, q^2, q_y q_z), the exact density on the mesh's domain is exp(-phi) / I_0:
    the relative L2 error of f is |c I_0 - 1| exactly, and each summary moment's relative
    error is |m - I_n / I_0| / (I_n / I_0) (<q_y q_z> relative to <q^2>). Exact up to the
    accuracy of the second rule (~1e-15 relative), not an estimate: ``convergence_rate`` is
    nan. With the untruncated normalisation Z, the truncated share |1 - I_0 / Z| and the error
    against the untruncated density, |c Z - 1|, are exact too (``_exact``; :func:`_finish`
    reports them as ``truncation_error`` and ``error_estimate``)."""
    from scipy.integrate import quad

    m = sol.mesh
    p, t = m.p, m.t
    r2 = (p**2).sum(0)
    i0 = int(np.argmin(r2))
    if r2[i0] != 0.0:
        raise RuntimeError("the mesh has no vertex at q = 0")
    # each triangle as (a, b, c) with a = q = 0 where it holds that vertex
    t = t.copy()
    for k in (1, 2):
        sw = t[k] == i0
        t[0, sw], t[k, sw] = t[k, sw], t[0, sw]
    x, w = np.polynomial.legendre.leggauss(_DUFFY_POINTS)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    U, S = np.meshgrid(x, x, indexing="ij")
    W = np.outer(w, w).ravel()
    U, S = U.ravel(), S.ravel()
    I = np.zeros(4)
    for lo in range(0, t.shape[1], 4096):  # blocks of triangles: bounded memory
        a, b, c = (p[:, t[k, lo:lo + 4096]] for k in range(3))
        e1, e2 = b - a, c - b
        det = np.abs(e1[0] * e2[1] - e1[1] * e2[0])  # q = a + u (e1 + s e2), dq = u det du ds
        q = a[:, :, None] + U[None, None, :] * (e1[:, :, None] + S[None, None, :] * e2[:, :, None])
        wt = forms.weight(q, sol.M) * (det[:, None] * (U * W)[None, :])
        r = np.sqrt((q**2).sum(0))
        I += [np.einsum("ij->", wt), np.einsum("ij,ij->", wt, r), np.einsum("ij,ij->", wt, r * r),
              np.einsum("ij,ij->", wt, q[0] * q[1])]
    I0, I1, I2, I3 = (float(v) for v in I)
    c = float(np.mean(sol.coeffs))
    sol.discretization_error = abs(c * I0 - 1.0)
    # the untruncated normalisation 2 pi int_0^inf r exp(-r - nu r^2/2) dr: the truncated share
    # of the mass and the error against the untruncated density, |c Z - 1| (signed sum of the two)
    Z = 2 * math.pi * (1.0 if sol.nu == 0 else quad(
        lambda v: v * math.exp(-v - 0.5 * sol.nu * v * v), 0, math.inf, epsabs=0, epsrel=1e-13,
        limit=200)[0])
    sol._exact = {"truncation": abs(1.0 - I0 / Z), "total": abs(c * Z - 1.0)}
    mf = sol.summary_moments()
    exact = {"mean_abs_q": I1 / I0, "mean_q2": I2 / I0, "mean_qy_qz": I3 / I0}
    sol.moment_error = {k: abs(mf[k] - v) / abs(exact["mean_q2" if k == "mean_qy_qz" else k])
                        for k, v in exact.items()}
    sol.convergence_rate = math.nan


def _estimate_error(fine: FEMSolution, coarse: FEMSolution, prev=None):
    """Richardson estimate of the error of ``fine`` from its difference to ``coarse``.

    With e ~ N^-k (k = _RATE[order], _MOMENT_RATE for moments) the two errors have the ratio
    r = rho^-k, the difference is d ~ e_c - e_f = e_f (1 - r)/r, so ``e_f = d r/(1 - r)``.
    rho is the refinement where the difference lives (:func:`_difference_and_refinement`: the
    local ratio of dof densities weighted by the squared difference), not the ratio of the dof
    counts N_f/N_c, which the parts of the mesh that do not scale (h_min, the caps) pull toward
    1. Applied to the
    relative L2 norm of f (``discretization_error``) and to each summary moment
    (``moment_error``: relative; <q_y q_z> relative to <q^2>, since it vanishes at g = 0).

    ``prev`` = (difference, fine dofs, coarse dofs) of the previous pair: from the third
    level on, the rate observed between the two differences caps k (never assume faster
    convergence than seen: at (10, 1) P4 converges like N^-1.4 in the range reached, docs/fem.md).
    Returns this pair's (difference, fine dofs, coarse dofs)."""
    d, ratio = _difference_and_refinement(fine, coarse)
    if not ratio > 1.0:  # no refinement where the difference is: fall back on the counts
        ratio = fine.dofs / coarse.dofs

    def factor(k):
        r = ratio ** -k
        return r / (1 - r) if r < 1 else math.nan

    k = _RATE[fine.order]
    if prev is not None and prev[0] > 0 and d > 0 and prev[1] > prev[2]:
        k = min(k, max(0.5, math.log(prev[0] / d) / math.log(prev[1] / prev[2])))
    fine.convergence_rate = k
    fine.discretization_error = d * factor(k)
    fac = factor(max(k, _MOMENT_RATE[fine.order] * k / _RATE[fine.order]))
    mf, mc = fine.summary_moments(), coarse.summary_moments()
    ref = {"mean_abs_q": mf["mean_abs_q"], "mean_q2": mf["mean_q2"], "mean_qy_qz": mf["mean_q2"]}
    fine.moment_error = {key: abs(mf[key] - mc[key]) * fac / max(abs(v), 1e-300) for key, v in ref.items()}
    fine.timings["coarse_dofs"] = coarse.dofs
    fine.timings["refinement"] = ratio
    return d, fine.dofs, coarse.dofs


# ---- result: boundary, identity, truncation, steady state, messages --------------------------
def _finish(st: _Setup, sol: FEMSolution, target: float, big: FEMSolution | None) -> None:
    bd = _boundary_data(sol, st.intorder)
    sol.boundary_term = bd["B"]
    sol.identity_residual, _ = _second_moment_identity(sol, bd["B"])
    sol.boundary = {"circle_integral_f": bd["circle_integral_f"], "max_f": bd["max_f"],
                    "normal_flux_l1": bd["normal_flux_l1"]}
    sol.truncation_error, sol.moment_truncation_error = _truncation_estimate(sol, st, bd)
    sol.steady, sol.steady_reason = True, "nu > 0: well posed for every g" if st.nu > 0 else \
        "g = 0: the exact steady state exp(-|q|)/(2 pi) is normalizable"
    if st.nu == 0 and st.g != 0:
        _no_steady_state(st, sol, bd, big)
    est = sol.discretization_error
    if sol._exact:  # g = 0: measured (_quadrature_error), not estimated
        sol.truncation_error = sol._exact["truncation"]
    sol.error_estimate = float(sol._exact["total"] if sol._exact else
                               np.nansum([est, sol.truncation_error]))
    msgs = []
    if st.estimate and math.isfinite(est) and max(est, sol.moment_error_max) > target:
        msgs.append(f"discretization error estimate {max(est, sol.moment_error_max):.2e} > tol "
                    f"{target:.1e} with {sol.dofs} dofs{_dofs_needed(sol, target)}: raise "
                    f"max_dofs, lower h_max or raise order (<= {MAX_ORDER})")
    if sol.steady and max(sol.truncation_error, sol.moment_truncation_error) > st.tol:
        msgs.append(f"truncated share {max(sol.truncation_error, sol.moment_truncation_error):.2e}"
                    f" > tol: increase radius"
                    + ("" if st.auto_radius else " (or leave it to be chosen from the tail)"))
    fv = sol._nodal_and_qp_values()
    fmax, fmin = float(fv.max()), float(fv.min())
    floor = max(1e-10, 0.1 * st.tol)  # negative values below the accuracy asked for are noise
    if st.a == 0 and st.shear_source == 0 and fmin < -floor * fmax:
        msgs.append(f"min f = {fmin:.2e} < -{floor:.0e} max f: spurious oscillations; refine the "
                    "mesh")
    if msgs:
        sol.converged = False
        sol.message = "; ".join(msgs)
    check_finite_result("the mass or the moments", [sol.mass, sol.summary_moments(), fmin, fmax],
                        "g" if st.a == 0 else "a", st.g if st.a == 0 else st.a,
                        f"inputs with a finite solution (g = {st.g:g}, nu = {st.nu:g}, a = {st.a:g})")


def _dofs_needed(sol: FEMSolution, target: float) -> str:
    """'; about N dofs would meet it ...': the dofs at which the estimates of f and of the
    moments reach ``target`` at the rates the estimate used (e ~ N^-k; the moments' rate as in
    :func:`_estimate_error`), or '' where no rate was used (g = 0: the error is measured)."""
    k = sol.convergence_rate
    if not (k > 0):
        return ""
    km = max(k, _MOMENT_RATE[sol.order] * k / _RATE[sol.order])
    need = max(sol.dofs * (sol.discretization_error / target) ** (1 / k),
               sol.dofs * (sol.moment_error_max / target) ** (1 / km))
    return f"; at the rate seen (e ~ N^-{k:.2g}) about {need:.2g} dofs would meet it"


def _truncation_estimate(sol: FEMSolution, st: _Setup, bd: dict) -> tuple[float, float]:
    """A posteriori truncated shares: of the mass, the boundary density times the local decay
    length (what the relative L2 error of f sees); of <|q|^n> for the highest moment reported
    (n = moment_order), that times R^n / <|q|^n>."""
    decay = 1.0 / (1.0 + (sol.radius / st.s2 if st.s2 else 0.0))
    mass = bd["circle_integral_f"] * decay
    n = st.moment_order
    x, fw = sol._quad()
    mn = _dot(fw, np.sqrt((x**2).sum(0)) ** n)
    return mass, max(mass, mass * sol.radius**n / max(mn, 1e-300))


def _no_steady_state(st: _Setup, sol: FEMSolution, bd: dict, big: FEMSolution | None) -> None:
    """nu = 0, g != 0: flag the result and compare with the solve at 1.5 R."""
    R = sol.radius
    sol.steady = False
    sol.steady_reason = ("nu = 0 and g != 0: the untruncated model has no steady state "
                         "(bounded Coulomb friction cannot hold the linear shear at large |q|); "
                         "this density is a property of the disk |q| <= R")
    if not st.study_radius:
        return
    bb = _boundary_data(big, st.intorder)
    m1, m2 = sol.summary_moments(), big.summary_moments()
    rel = abs(m2["mean_q2"] - m1["mean_q2"]) / abs(m1["mean_q2"])
    sol.radius_study = [
        {"radius": R, **m1, "boundary_max_f": bd["max_f"],
         "circle_integral_f": bd["circle_integral_f"]},
        {"radius": 1.5 * R, **m2, "boundary_max_f": bb["max_f"],
         "circle_integral_f": bb["circle_integral_f"]},
    ]
    sol.steady_reason += (f"; <q^2> changes by {rel:.2e} (relative) from R = {R:g} to "
                          f"{1.5 * R:g}, boundary term R oint f = {bd['B']:.3e}")
    sol.truncation_error = max(sol.truncation_error, rel)


def _model_name(g: float, nu: float, a: float) -> str:
    if g == 0 and a == 0 and nu == 0:
        return "closed-form exp(-|q|)/(2 pi) (solved as a check)"
    if g == 0 and a == 0:
        return "isotropic, nu > 0 (closed form exp(-|q| - nu q^2/2)/Z; solved as a check)"
    parts = ["full 2D"]
    if nu == 0 and g != 0:
        parts.append("no steady state without drag: truncated disk")
    return ", ".join(parts)


def solve_scene(scene, **kwargs) -> FEMSolution:
    """Solve for a :class:`kramers.scene.TracerScene` (or TracerParams): q-units inside."""
    p = scene.dimensionless() if hasattr(scene, "dimensionless") else scene
    return solve(g=p.g, nu=p.nu, a=p.a, **kwargs)


def radius_study(g: float, nu: float = 0.0, radii=(10, 15, 20, 30, 40), **kwargs) -> list[dict]:
    """Moments and boundary data of the truncated-disk solutions for growing R."""
    out = []
    for R in radii:
        s = solve(g=g, nu=nu, radius=R, study_radius=False, adapt=False, **kwargs)
        m = s.summary_moments()
        out.append({"radius": R, **m, "boundary_term": s.boundary_term, **s.boundary,
                    "dofs": s.dofs, "error_estimate": s.discretization_error})
    return out


# --------------------------------------------------------------------------------------------
# repeated solves on one mesh (forward model of the fits)
# --------------------------------------------------------------------------------------------
class AffineSolver:
    """Solves the factored problem for many (g, nu) on one mesh with matrices assembled once.

    With the weight ``exp(-|q|)`` (M = 0) the operator of (W) is affine in the parameters,
    ``K(g, nu) = K_0 + g K_g + nu K_nu`` (``K_0``: ``int wt grad u . grad v``, ``K_g``:
    ``int wt u q_z dv/dq_y``, ``K_nu``: ``int wt u q . grad v``), and the gradient source is linear
    in its amplitude, so each term is assembled once (:meth:`__init__`) and every call of
    :meth:`solve` costs one sparse LU of the combined matrix. One LU gives three fields: the
    unit-mass homogeneous solution ``u_h`` and the zero-mass responses ``w_z``, ``w_y`` to the
    sources ``(|q| - 2) q_z f00`` and ``(|q| - 2) q_y f00`` (the order-eps source of App. A along
    sin(theta) and cos(theta)); f = wt (u_h + a_z w_z + a_y w_y) is the solution for the source
    ``a_z S_z + a_y S_y``. Exact derivatives in g and nu come from the same LU:
    ``du/dg = -K^-1 K_g u`` (projected onto zero mass).

    The radius is fixed: at nu = 0 and g != 0 the untruncated problem has no steady state and the
    answer depends on it (module docstring); with nu > 0 choose it from :func:`choose_radius`.
    """

    def __init__(self, radius: float = 20.0, order: int = 3, h_max: float = 1.0, h_min: float = 2e-3,
                 grading: float = 0.3, intorder: int | None = None):
        t0 = time.perf_counter()
        self.radius = check_real("radius", radius, 2.0, 2000.0)
        self.order = check_int("order", order, 1, MAX_ORDER)
        intorder = (min(max(2 * order, 6) + 4, _MAX_INTORDER) if intorder is None
                    else check_int("intorder", intorder, 1, _MAX_INTORDER))
        self.mesh = disk_mesh(self.radius, h_max=h_max, h_min=h_min, grading=grading)
        self.basis = Basis(self.mesh, _ELEMENTS[self.order](), intorder=intorder)
        x = np.asarray(self.basis.global_coordinates())
        wt = forms.weight(x, None)
        zero = dict(c00=0.0, c01=0.0, c10=0.0, c11=0.0)
        K0 = forms.factored_operator.assemble(self.basis, wt=wt, **zero).tocsr()
        Kg = forms.factored_operator.assemble(self.basis, wt=wt, **{**zero, "c01": 1.0}).tocsr() - K0
        Kn = forms.factored_operator.assemble(self.basis, wt=wt, **{**zero, "c00": 1.0, "c11": 1.0}
                                              ).tocsr() - K0
        self.K0, self.Kg, self.Kn = K0, Kg, Kn
        self.m = forms.weighted_mass.assemble(self.basis, wt=wt)
        r = np.sqrt(x[0] ** 2 + x[1] ** 2)
        sz = (r - 2.0) * x[1] * forms.f00(r)
        sy = (r - 2.0) * x[0] * forms.f00(r)
        self.loads = np.column_stack([forms.source_load.assemble(self.basis, s=sz),
                                      forms.source_load.assemble(self.basis, s=sy)])
        N = self.basis.N
        self.i0 = int(np.argmin((self.basis.doflocs**2).sum(0)))
        self.keep = np.concatenate([np.arange(self.i0), np.arange(self.i0 + 1, N)])
        xq = self.basis.mapping.F(self.basis.quadrature[0])
        self.qp = xq.reshape(2, -1)
        # f dx at the quadrature points for coefficients u: (wt * interp(u) * dx).ravel()
        self._wdx = (forms.weight(xq, None) * self.basis.dx).ravel()
        self.solves = 0
        self.solve_seconds = 0.0
        self.setup_seconds = time.perf_counter() - t0

    @property
    def dofs(self) -> int:
        return self.basis.N

    def matrix(self, g: float, nu: float):
        return self.K0 + g * self.Kg + nu * self.Kn

    def solve(self, g: float, nu: float = 0.0, derivatives: bool = False) -> dict:
        """{"u_h", "w_z", "w_y"} (coefficient vectors) at (g, nu); with ``derivatives`` also
        their derivatives in g and nu ("d_g", "d_nu": dicts of the same keys)."""
        t0 = time.perf_counter()
        g = check_real("g", g)
        nu = check_real("nu", nu, 0.0)
        K = self.matrix(g, nu).tocsc()
        keep, i0 = self.keep, self.i0
        Kr = K[keep][:, keep]
        d = np.abs(Kr.diagonal())
        d = 1.0 / np.sqrt(np.where(d > 0, d, d[d > 0].min()))
        Dm = sp.diags(d)
        As = (Dm @ Kr @ Dm).tocsc()
        lu = spla.splu(As, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1,
                       options={"SymmetricMode": True})

        def sol(B):  # solve K[keep, keep] x = B with refinement
            Bs = B * d[:, None]
            X = lu.solve(Bs)
            X += lu.solve(Bs - As @ X)
            return X * d[:, None]

        N = self.basis.N
        col0 = np.asarray(K[keep, i0].todense()).ravel()
        X = sol(np.column_stack([-col0, self.loads[keep]]))
        U = np.zeros((N, 3))
        U[keep] = X
        U[i0, 0] = 1.0
        mdot = lambda v: float(np.einsum("i,i->", self.m, v))  # 1D BLAS dot is slow under load
        uh = U[:, 0] / mdot(U[:, 0])
        out = {"u_h": uh}
        for j, key in ((1, "w_z"), (2, "w_y")):
            out[key] = U[:, j] - mdot(U[:, j]) * uh

        def deriv(Kp):  # K du = -Kp u, du with zero mass; the dropped row is redundant
            R = -np.column_stack([Kp @ out[k] for k in ("u_h", "w_z", "w_y")])
            Y = np.zeros((N, 3))
            Y[keep] = sol(R[keep])
            # homogeneous part: add the multiple of u_h that makes the mass zero
            return {k: Y[:, j] - mdot(Y[:, j]) * uh
                    for j, k in enumerate(("u_h", "w_z", "w_y"))}

        if derivatives:
            out["d_g"] = deriv(self.Kg)
            out["d_nu"] = deriv(self.Kn)
        self.solves += 1
        self.solve_seconds += time.perf_counter() - t0
        return out

    def weights(self, u: np.ndarray) -> np.ndarray:
        """f dx at the quadrature points (``self.qp``) for coefficients u."""
        return np.asarray(self.basis.interpolate(u)).ravel() * self._wdx

    def solution(self, g: float, nu: float = 0.0, a: float = 0.0) -> FEMSolution:
        """A :class:`FEMSolution` for the source a S_z (the order-eps source of :func:`solve`)."""
        s = self.solve(g, nu)
        u = s["u_h"] + a * s["w_z"]
        return FEMSolution(g=g, nu=nu, a=a, radius=self.radius, order=self.order,
                           formulation="factored", mesh=self.mesh, basis=self.basis, coeffs=u, M=None,
                           dofs=self.basis.N, model=_model_name(g, nu, a),
                           steady=not (nu == 0 and g != 0),
                           steady_reason=("nu > 0: well posed" if nu > 0 else
                                          "g = 0: normalizable" if g == 0 else
                                          "nu = 0 and g != 0: no steady state; truncated at "
                                          f"R = {self.radius:g}"))
