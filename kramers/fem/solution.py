"""The finite-element solution: point values, moments, marginals, boundary integrals and the
second-moment identity."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from skfem import Basis, FacetBasis, MeshTri

from kramers import forms
from kramers.fem.linear import dot
from kramers.fem.locate import TriFinder
from powdershear import check_choice, check_int, check_real

__all__ = ["FEMSolution", "relative_l2_difference", "boundary_data", "second_moment_identity",
           "model_name"]


@dataclass
class FEMSolution:
    """A finite-element solution in q-units, with the shared observables contract.

    ``evaluate``, ``moment``, ``rotated_moments``, ``marginal``, ``summary_moments`` and
    ``grid`` have the same names and meanings as on the analytic solution.

    Attributes
    ----------
    g, nu, a : float
        The parameters solved for.
    radius : float
        Radius of the disk (semi-major axis of the ellipse).
    order, dofs : int
        Element order and number of unknowns.
    error_estimate : float
        Estimated relative L2 error of f against the untruncated density: discretization
        plus truncation.
    discretization_error, truncation_error : float
        Its two parts.
    moment_error : dict
        Estimated relative errors of <|q|>, <q^2>, <q_y q_z> (the last relative to <q^2>).
    steady : bool
        False where the untruncated model has no steady state (nu = 0, g != 0).
    converged : bool
        False when tol was not met; ``message`` says why (and which budget stopped).
    boundary_term, identity_residual : float
        B of the second-moment identity and its residual.
    timings : dict
        Seconds per phase, summed over the levels, and the number of levels.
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
        """Integral of f over the domain (1 to rounding)."""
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
        """Maximum of f over the vertices and quadrature points."""
        return float(self._nodal_and_qp_values().max())

    # ---- point values ------------------------------------------------------------------
    def evaluate(self, qy, qz):
        """The density f(q_y, q_z) in q-units.

        Parameters
        ----------
        qy, qz : array_like
            Components of q, broadcasting.

        Returns
        -------
        numpy.ndarray
            f, 0 outside the domain.
        """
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
            self._finder = TriFinder(self.mesh.p, self.mesh.t)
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
        """<q_y^k q_z^l> over the domain.

        Parameters
        ----------
        k, l : int
            Powers of q_y and q_z.

        Returns
        -------
        float
        """
        x, fw = self._quad()
        return dot(fw, x[0] ** k * x[1] ** l)

    def moment(self, n: int, theta=0.0, axis: str = "y"):
        """<q_y'^n> (axis "y") or <q_z'^n> (axis "z") in the frame rotated by theta,
        q_y' = q cos(phi - theta), q_z' = q sin(phi - theta).

        Parameters
        ----------
        n : int
            Order, 0..12.
        theta : float or array_like
            Rotation angle(s) in radians.
        axis : {"y", "z"}
            Which rotated component.

        Returns
        -------
        float or numpy.ndarray
            Shaped like ``theta``.

        Raises
        ------
        ParameterError
            n out of range or an unknown axis.
        """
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
        """{"y2": <q_y'^2>, "z2": <q_z'^2>, ...} for each order, at the angles ``theta``."""
        return {f"{ax}{n}": self.moment(n, theta, ax) for n in orders for ax in ("y", "z")}

    def summary_moments(self) -> dict:
        """{"mean_abs_q", "mean_q2", "mean_qy_qz", "mass"}: <|q|>, <q^2>, <q_y q_z>, mass."""
        x, fw = self._quad()
        r = np.sqrt((x**2).sum(0))
        return {"mean_abs_q": dot(fw, r), "mean_q2": dot(fw, r * r),
                "mean_qy_qz": dot(fw, x[0] * x[1]), "mass": float(fw.sum())}

    def marginal(self, axis: str, x, panels: int = 96, points: int = 8):
        """P(q_y = x) (axis "y") or P(q_z = x) (axis "z"): f integrated along the chord
        (composite Gauss-Legendre, split at the other coordinate = 0 where the cusp is).

        Parameters
        ----------
        axis : {"y", "z"}
            The marginal's component.
        x : float or array_like
            Its values.
        panels, points : int
            Panels along the chord and Gauss points per panel.

        Returns
        -------
        float or numpy.ndarray
            The marginal density per unit q, 0 outside the domain.
        """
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
            out[i] = dot(ww, vals)
        return out if np.ndim(x) else float(out[0])

    def grid(self, n: int = 101, extent: float | None = None):
        """(qy, qz, f) on an n x n grid over [-extent, extent]^2.

        Parameters
        ----------
        n : int
            Points per axis, 2..4000.
        extent : float or None
            Half width (default: the radius).

        Returns
        -------
        tuple of numpy.ndarray
            qy, qz and f, each (n, n).
        """
        n = check_int("n", n, 2, 4000)
        e = self.radius if extent is None else check_real("extent", extent, 0.0, lo_open=True)
        ax = np.linspace(-e, e, n)
        qy, qz = np.meshgrid(ax, ax, indexing="xy")
        return qy, qz, self.evaluate(qy, qz)

    def to_dict(self) -> dict:
        """The result as a JSON-able dict (what ``kramers solve`` prints and saves)."""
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


def _graded_edges(half: float, n: int) -> np.ndarray:
    """0 = e_0 < ... < e_n = half, fine near 0 (where the cusp of f is)."""
    s = np.linspace(0.0, 1.0, n + 1)
    return half * s**2


def relative_l2_difference(s1: FEMSolution, s2: FEMSolution | Any) -> float:
    """||f1 - f2|| / ||f2|| in L2 over the quadrature points of s1's mesh.

    Parameters
    ----------
    s1 : FEMSolution
        Its mesh's quadrature points carry the norm.
    s2 : FEMSolution, object with ``evaluate(qy, qz)``, or callable
        The reference.

    Returns
    -------
    float
    """
    x, f1 = s1._f_at_qp()  # s1 at its own quadrature points
    dx = s1.basis.dx
    ev = s2.evaluate if hasattr(s2, "evaluate") else s2
    f2 = ev(x[0], x[1])
    return float(np.sqrt(np.sum((f1 - f2) ** 2 * dx) / np.sum(f2**2 * dx)))


def boundary_data(sol: FEMSolution, intorder: int) -> dict:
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


def second_moment_identity(sol: FEMSolution, B: float) -> tuple[float, float]:
    """Residual of <|q|> + nu <q^2> + g <q_y q_z> = 2 mass - B - int (q^2/2) S."""
    x, fw = sol._quad()
    r = np.sqrt((x**2).sum(0))
    lhs = dot(fw, r + sol.nu * r * r + sol.g * x[0] * x[1])
    sq = 0.0
    if sol.a != 0.0 or sol.shear_source != 0.0:
        b = sol.basis
        xx = b.mapping.F(b.quadrature[0])
        src = forms.source_eps(xx, sol.a, sol.nu) + forms.source_shear(xx, sol.shear_source)
        sq = float(np.sum(0.5 * (xx**2).sum(0) * src * b.dx))
    rhs = 2 * fw.sum() - B - sq
    return float(lhs - rhs), float(lhs)


def model_name(g: float, nu: float, a: float) -> str:
    if g == 0 and a == 0 and nu == 0:
        return "closed-form exp(-|q|)/(2 pi) (solved as a check)"
    if g == 0 and a == 0:
        return "isotropic, nu > 0 (closed form exp(-|q| - nu q^2/2)/Z; solved as a check)"
    parts = ["full 2D"]
    if nu == 0 and g != 0:
        parts.append("no steady state without drag: truncated disk")
    return ", ".join(parts)
