"""Forward models of the tracer fits and the observables they share (paper Sec. III B, App. D-F).

A forward model maps the tracer parameters (kappa, g, eps A, psi, optionally psi_grad and the
viscous drag nu; m = 1) to what the MD measures in a slab: the Cartesian moment tensor
M_ab = <u_y^a u_z^b> (central or raw) and the bin averages of the marginals P(u_y), P(u_z).
:func:`md.analysis.fit.fit_model` fits any of them.

* :class:`FirstOrderModel` -- the paper's first-order solution (kramers.analytic): moments in
  closed form, centred to first order, marginals with Bessel functions. No drag.
* :class:`FEMModel` -- the full equation (kramers.fem.AffineSolver): nonlinear in g, with the
  gradient source of amplitude a = eps A / kappa^4 along the node angle psi_grad and the drag nu.
  The operator is affine in (g, nu) and the source linear in a, so the matrices are assembled once
  and each new (g, nu) costs one LU; the moments are exact quadratures of the finite-element
  density, central moments exact (not linearised), and the marginals are line integrals of
  ``exp(-|q|) u`` with u interpolated by cubic splines from a grid.

Shared helpers (tested in tests/test_report.py and tests/test_md_analysis_models.py):
:func:`central_moment`, :class:`HistogramDensity`, :func:`rotated_marginal`,
:func:`rotate_tensor`, :func:`central_tensor`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from kramers.analytic import PerturbativeSolution, radial_moment
from kramers.fem import AffineSolver
from kramers.fem.affine import FIELDS
from kramers.observables import MarginalQuadrature, gauss_legendre_panels, marginal, rotated_density
from powdershear import ParameterError, check_real

__all__ = ["FirstOrderModel", "FEMModel", "first_order_moments_q", "model_cartesian_moments",
           "central_moment", "HistogramDensity", "rotated_marginal",
           "raw_tensor", "rotate_tensor", "central_tensor", "bin_average", "MODELS", "make_model"]

_NPHI = 64
_PHI = 2 * np.pi * np.arange(_NPHI) / _NPHI


def _radial(order: str, n: int) -> float:
    return radial_moment(order, n)


def first_order_moments_q(n: int, g: float, a: float, psi: float, psi_grad: float | None,
               centered: bool) -> np.ndarray:
    """[M_(n-k, k)], k = 0..n, of the first-order model in q-units (q = kappa p): the
    dimensionless shear rate ``g``, activity ``a``, the angle ``psi`` of the activity's flow
    term and ``psi_grad`` of its gradient term (default ``psi``); ``centered`` gives central
    moments for n >= 3."""
    pg = psi if psi_grad is None else psi_grad
    c, s = np.cos(_PHI), np.sin(_PHI)
    ang1 = np.sin(_PHI - pg)
    ang2 = np.sin(2 * (_PHI - psi))
    r0, r1, r2 = _radial("00", n), _radial("01", n), _radial("10", n)
    out = np.empty(n + 1)
    for k in range(n + 1):
        w = c ** (n - k) * s**k
        out[k] = r0 * np.mean(w) + a * r1 * np.mean(w * ang1) + g * r2 * np.mean(w * ang2)
    if centered and n >= 3:
        # first order: c_ab = M_ab - a mu_y M0_(a-1,b) - b mu_z M0_(a,b-1), M0 isotropic
        mu_y = a * _radial("01", 1) * np.mean(c * ang1)
        mu_z = a * _radial("01", 1) * np.mean(s * ang1)
        r0m = _radial("00", n - 1)
        for k in range(n + 1):
            aa, bb = n - k, k
            m1 = r0m * np.mean(c ** (aa - 1) * s**bb) if aa >= 1 else 0.0
            m2 = r0m * np.mean(c**aa * s ** (bb - 1)) if bb >= 1 else 0.0
            out[k] -= aa * mu_y * m1 + bb * mu_z * m2
    return out


def model_cartesian_moments(n: int, kappa: float, D: float, epsA: float, psi: float,
                            shear_rate: float, psi_grad: float | None = None,
                            centered: bool = True) -> np.ndarray:
    """[M_(n-k, k)] for k = 0..n of the first-order model, in physical units (m = 1)."""
    g = shear_rate / (D * kappa**2) if math.isfinite(D) else 0.0
    return first_order_moments_q(n, g, epsA / kappa**4, psi, psi_grad, centered) / kappa**n


NMAX = 4


# ------------------------------------------------------------------------------------------
# moment tensors
# ------------------------------------------------------------------------------------------
def central_moment(raw: dict, n: int) -> np.ndarray:
    """Central moment of order n of one variable from its raw moments.

    Parameters
    ----------
    raw : mapping of int to float or numpy.ndarray
        Raw moments ``raw[0..n]`` (``raw[0]`` the normalisation, 1 for a probability).
    n : int
        The order.

    Returns
    -------
    float or numpy.ndarray
        sum_j C(n, j) raw[n - j] (-mu)^j with mu = raw[1].

    Examples
    --------
    Mean 2 and second moment 5: the variance is 1.

    >>> float(central_moment({0: 1.0, 1: 2.0, 2: 5.0}, 2))
    1.0
    """
    mu = raw[1]
    return sum(math.comb(n, j) * raw[n - j] * (-mu) ** j for j in range(n + 1))


def raw_tensor(x: np.ndarray, w: np.ndarray, nmax: int = NMAX) -> np.ndarray:
    """T[k, l] = sum_i w_i x0_i^k x1_i^l for k + l <= nmax (zero elsewhere)."""
    T = np.zeros((nmax + 1, nmax + 1))
    py = [np.ones_like(x[0])]
    pz = [np.ones_like(x[1])]
    for _ in range(nmax):
        py.append(py[-1] * x[0])
        pz.append(pz[-1] * x[1])
    for k in range(nmax + 1):
        wk = w * py[k]
        for l in range(nmax + 1 - k):
            T[k, l] = float(np.einsum("i,i->", wk, pz[l]))  # (1D BLAS dot is slow when threads compete)
    return T


def rotate_tensor(T: np.ndarray, psi: float) -> np.ndarray:
    """Moments of the density rotated counterclockwise by psi, f_psi(q) = f(R(-psi) q): the
    moments of (c y - s z, s y + c z) under f."""
    nmax = T.shape[0] - 1
    c, s = math.cos(psi), math.sin(psi)
    out = np.zeros_like(T)
    for a in range(nmax + 1):
        for b in range(nmax + 1 - a):
            acc = 0.0
            for i in range(a + 1):
                ci = math.comb(a, i) * c**i * (-s) ** (a - i)
                for j in range(b + 1):
                    acc += ci * math.comb(b, j) * s**j * c ** (b - j) * T[i + j, a - i + b - j]
            out[a, b] = acc
    return out


def central_tensor(T: np.ndarray) -> np.ndarray:
    """Central moments <(y - mu_y)^a (z - mu_z)^b> of a (unit-mass) raw tensor."""
    nmax = T.shape[0] - 1
    my, mz = T[1, 0] / T[0, 0], T[0, 1] / T[0, 0]
    out = np.zeros_like(T)
    for a in range(nmax + 1):
        for b in range(nmax + 1 - a):
            acc = 0.0
            for i in range(a + 1):
                for j in range(b + 1):
                    acc += (math.comb(a, i) * math.comb(b, j) * (-my) ** (a - i) * (-mz) ** (b - j)
                            * T[i, j])
            out[a, b] = acc / T[0, 0]
    return out


def _vector(T: np.ndarray, labels, kappa: float) -> np.ndarray:
    return np.array([T[n - k, k] / kappa**n for n, k in labels])


def bin_average(fn, edges: np.ndarray) -> np.ndarray:
    """Simpson's rule on each bin: (1/du) int_bin fn(u) du, fn vectorised."""
    edges = np.asarray(edges, float)
    mid = 0.5 * (edges[1:] + edges[:-1])
    v = fn(np.concatenate([edges, mid]))
    ve, vm = v[: len(edges)], v[len(edges):]
    return (ve[:-1] + 4 * vm + ve[1:]) / 6.0


class HistogramDensity:
    """A 2D histogram as a density with ``evaluate(qy, qz)`` (nearest bin, zero outside).

    Parameters
    ----------
    h : object
        Anything with ``bin_edges`` (edges_y, edges_z) and ``density`` (per unit area), such as
        ``EnsembleResult.hist2d``.

    Examples
    --------
    >>> import numpy as np
    >>> from types import SimpleNamespace
    >>> h = SimpleNamespace(bin_edges=(np.array([-1.0, 0.0, 1.0]), np.array([-1.0, 1.0])),
    ...                     density=np.array([[0.2], [0.3]]))
    >>> HistogramDensity(h).evaluate([-0.5, 0.5, 2.0], 0.0).tolist()
    [0.2, 0.3, 0.0]
    """

    def __init__(self, h):
        self.ey, self.ez = (np.asarray(e, float) for e in h.bin_edges)
        self.d = np.asarray(h.density, float)

    def evaluate(self, qy, qz):
        qy, qz = np.broadcast_arrays(np.asarray(qy, float), np.asarray(qz, float))
        iy = np.searchsorted(self.ey, qy, side="right") - 1
        iz = np.searchsorted(self.ez, qz, side="right") - 1
        ok = (iy >= 0) & (iy < len(self.ey) - 1) & (iz >= 0) & (iz < len(self.ez) - 1)
        out = np.zeros(qy.shape)
        out[ok] = self.d[iy[ok], iz[ok]]
        return out


def rotated_marginal(sol, axis: str, x, psi: float, extent: float) -> np.ndarray:
    """The marginal P(q_axis = x) of a 2D density rotated counterclockwise by psi.

    Parameters
    ----------
    sol : object
        Anything with ``evaluate(qy, qz)`` (a solution of kramers, :class:`HistogramDensity`).
    axis : {"y", "z"}
        The axis of the marginal.
    x : array_like
        Where to evaluate it.
    psi : float
        Rotation angle [rad].
    extent : float
        The density vanishes for |q| > extent (the quadrature's range; the cusp-aware rule of
        :func:`kramers.observables.marginal`).

    Returns
    -------
    numpy.ndarray
        P at ``x``.
    """

    return marginal(rotated_density(sol.evaluate, psi), axis, np.asarray(x, float),
                    MarginalQuadrature(qmax=extent))


# ------------------------------------------------------------------------------------------
# forward models
# ------------------------------------------------------------------------------------------
class FirstOrderModel:
    """The paper's first-order solution (kramers.analytic) as a forward model. No drag."""

    name = "first-order"
    supports_nu = False

    def __init__(self):
        self.evaluations = 0

    def moments(self, labels, kappa, g, epsA, psi, psi_grad=None, nu=0.0, centered=True):
        self.evaluations += 1
        ords = sorted({n for n, _ in labels})
        parts = {n: first_order_moments_q(n, g, epsA / kappa**4, psi, psi_grad, centered) / kappa**n
                 for n in ords}
        return np.array([parts[n][k] for n, k in labels])

    def mean(self, kappa, g, epsA, psi, psi_grad=None, nu=0.0):
        """(<u_y>, <u_z>) of the model (first order)."""
        m1 = first_order_moments_q(1, g, epsA / kappa**4, psi, psi_grad, False) / kappa
        return float(m1[0]), float(m1[1])

    def marginals(self, edges, kappa, g, epsA, psi, nu=0.0, centered=True):
        """Bin averages of P(u_y), P(u_z) (m = 1) over ``edges`` (fluctuations about the model's
        mean when ``centered``)."""

        self.evaluations += 1
        sol = PerturbativeSolution(g=g, a=epsA / kappa**4, psi=_wrap(psi), kappa=kappa)
        my, mz = self.mean(kappa, g, epsA, psi) if centered else (0.0, 0.0)
        py = bin_average(lambda u: kappa * sol.closed_form_marginal("y", kappa * (u + my)), edges)
        pz = bin_average(lambda u: kappa * sol.closed_form_marginal("z", kappa * (u + mz)), edges)
        return py, pz

    def describe(self) -> dict:
        return {"model": self.name, "evaluations": self.evaluations}


def _wrap(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


class FEMModel:
    """The full equation on a fixed disk |q| <= radius (kramers.fem.AffineSolver).

    Defaults (P3, h_max = 1.5, h_min = 0.01, grading 0.4, R = 20: 7.4k dofs) reproduce the adaptive
    :func:`kramers.fem.solve` at g <= 0.3 to 1e-5 relative in <q^2> and 2e-4 in <q_y^4>, far below
    the sampling errors of the MD moments. At nu = 0 and g > 0 the answer depends on R (no
    steady state). Solves are cached; a request within 1e-5 of the last solved (g, nu) is
    answered by the exact first-order expansion in (g, nu) (the derivatives come from the same
    LU), so a finite-difference Jacobian costs no extra solve.
    """

    name = "fem"
    supports_nu = True

    def __init__(self, radius: float = 20.0, order: int = 3, h_max: float = 1.5, h_min: float = 0.01,
                 grading: float = 0.4, grid_step: float = 0.1, grid_extent: float = 16.0,
                 delta: float = 0.0):

        self.solver = AffineSolver(radius=radius, order=order, h_max=h_max, h_min=h_min,
                                   grading=grading, delta=delta)
        self.delta = self.solver.delta
        self.radius = self.solver.radius
        self.grid_step = check_real("grid_step", grid_step, 1e-3, 1.0)
        # the marginals integrate |q| <= grid_extent (beyond, f < exp(-16) of its peak)
        self.grid_extent = min(check_real("grid_extent", grid_extent, 1.0), self.radius)
        self._base = None  # (g, nu, fields, tensors, derivative tensors)
        self._bases = []  # the last ``cache`` solved bases, newest first
        self.cache = 4
        self._P = None
        self.evaluations = 0

    # ---- fields -------------------------------------------------------------------------
    def _at(self, g, nu, aniso=(0.0, 0.0)):
        """Coefficient fields (kramers.fem.affine.FIELDS) at (g, nu): exact, or the linear expansion about
        the nearest of the last few solved points when (g, nu) is within 1e-5 of it."""
        aniso = (float(aniso[0]), float(aniso[1]))
        best = None
        for b in self._bases:
            if b["aniso"] != aniso:  # the noise's anisotropy is matched exactly (no expansion)
                continue
            dg, dn = g - b["g"], nu - b["nu"]
            if abs(dg) <= 1e-5 * (1 + abs(b["g"])) and abs(dn) <= 1e-5 * (1 + abs(b["nu"])):
                if best is None or abs(dg) + abs(dn) < best[1] + best[2]:
                    best = (b, abs(dg), abs(dn), dg, dn)
        if best is not None:
            b = best[0]
            self._base = b
            return b, best[3], best[4]
        s = self.solver.solve(g, nu, derivatives=True, aniso=aniso)
        keys = FIELDS
        S = self.solver
        T = {k: raw_tensor(S.qp, S.weights(s[k])) for k in keys}
        Tg = {k: raw_tensor(S.qp, S.weights(s["d_g"][k])) for k in keys}
        Tn = {k: raw_tensor(S.qp, S.weights(s["d_nu"][k])) for k in keys}
        self._base = {"g": g, "nu": nu, "aniso": aniso, "fields": s, "T": T, "Tg": Tg, "Tn": Tn, "grid": None}
        # a finite-difference gradient returns to the centre after each step in g: keeping the
        # last few solves spares the repeated solve (and the spline filter of the grid)
        self._bases = [self._base] + self._bases[:self.cache - 1]
        return self._base, 0.0, 0.0

    def _amplitudes(self, kappa, epsA, psi, psi_grad, b_n=0.0):
        """(a_z, a_y, b_z, b_y): the sources' components in the frame rotated by psi, the
        kappa-gradient one of strength eps A / kappa^4 and the density-gradient one of strength
        b_n (q-units), both along psi_grad (psi when None)."""
        a = epsA / kappa**4
        d = 0.0 if psi_grad is None else psi_grad - psi
        c, s = math.cos(d), -math.sin(d)
        return a * c, a * s, b_n * c, b_n * s

    @staticmethod
    def _coefs(a_z, a_y, b_z=0.0, b_y=0.0):
        return tuple(zip(FIELDS, (1.0, a_z, a_y, b_z, b_y), strict=True))

    def tensor(self, kappa, g, epsA, psi, psi_grad=None, nu=0.0, centered=True, b_n=0.0,
               aniso=(0.0, 0.0)) -> np.ndarray:
        """Moment tensor in q-units of the density rotated by psi (central when ``centered``);
        ``aniso`` = (b0, b1) of an anisotropic noise (kramers.fem.AffineSolver.solve)."""
        b, dg, dn = self._at(float(g), float(nu), aniso)
        T = np.zeros((NMAX + 1, NMAX + 1))
        for k, c in self._coefs(*self._amplitudes(kappa, epsA, psi, psi_grad, b_n)):
            if c:
                T += c * (b["T"][k] + dg * b["Tg"][k] + dn * b["Tn"][k])
        T = rotate_tensor(T, psi)
        return central_tensor(T) if centered else T / T[0, 0]

    def moments(self, labels, kappa, g, epsA, psi, psi_grad=None, nu=0.0, centered=True):
        self.evaluations += 1
        return _vector(self.tensor(kappa, g, epsA, psi, psi_grad, nu, centered), labels, kappa)

    def mean(self, kappa, g, epsA, psi, psi_grad=None, nu=0.0, b_n=0.0, aniso=(0.0, 0.0)):
        T = self.tensor(kappa, g, epsA, psi, psi_grad, nu, centered=False, b_n=b_n, aniso=aniso)
        return float(T[1, 0] / kappa), float(T[0, 1] / kappa)

    # ---- marginals ----------------------------------------------------------------------
    def _interp_matrix(self):
        """Sparse matrix from coefficients to u on the grid (built once)."""
        if self._P is None:
            import scipy.sparse as sp
            from matplotlib.tri import Triangulation

            S = self.solver
            R, h = self.grid_extent, self.grid_step
            n = int(round(2 * R / h)) + 1
            ax = np.linspace(-R, R, n)
            qy, qz = np.meshgrid(ax, ax, indexing="ij")
            pts = np.vstack([qy.ravel(), qz.ravel()])
            m = S.mesh
            finder = Triangulation(m.p[0], m.p[1], m.t.T).get_trifinder()
            el = np.asarray(finder(pts[0], pts[1]))
            ok = np.flatnonzero(el >= 0)
            e = el[ok]
            t = m.t[:, e]
            p0, p1, p2 = m.p[:, t[0]], m.p[:, t[1]], m.p[:, t[2]]
            a00, a10 = p1[0] - p0[0], p1[1] - p0[1]
            a01, a11 = p2[0] - p0[0], p2[1] - p0[1]
            det = a00 * a11 - a01 * a10
            dx, dy = pts[0, ok] - p0[0], pts[1, ok] - p0[1]
            X = np.vstack([(a11 * dx - a01 * dy) / det, (-a10 * dx + a00 * dy) / det])
            dofs = S.basis.element_dofs[:, e]
            rows, cols, vals = [], [], []
            for i in range(dofs.shape[0]):
                rows.append(ok)
                cols.append(dofs[i])
                vals.append(S.basis.elem.lbasis(X, i)[0])
            self._P = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                    shape=(pts.shape[1], S.basis.N))
            self._grid_n = n
        return self._P

    def _grid(self, b):
        """Cubic-spline coefficients of the fields and their derivatives on the grid (the spline
        filter is linear, so the combination for any sources and (g, nu) near the base is a sum)."""
        if b["grid"] is None:
            from scipy.ndimage import spline_filter

            P = self._interp_matrix()
            n = self._grid_n
            f = b["fields"]
            keys = FIELDS

            def sf(v):
                return spline_filter((P @ v).reshape(n, n), order=3, mode="nearest")

            b["grid"] = {
                "u": {k: sf(f[k]) for k in keys},
                "g": {k: sf(f["d_g"][k]) for k in keys},
                "nu": {k: sf(f["d_nu"][k]) for k in keys},
            }
        return b["grid"]

    def marginal_q(self, axis, x, g, a_z, a_y, psi, nu=0.0, panels=8, points=6, b_z=0.0, b_y=0.0):
        """P(q_axis = x) of the density rotated by psi (q-units)."""
        from scipy.ndimage import map_coordinates


        key = (panels, points)
        if getattr(self, "_gl", (None,))[0] != key:
            self._gl = (key, gauss_legendre_panels(0.0, 1.0, panels, points))
        uu, wu = self._gl[1]
        b, dg, dn = self._at(float(g), float(nu))
        gr = self._grid(b)
        U = np.zeros((self._grid_n, self._grid_n))
        for k, c in self._coefs(a_z, a_y, b_z, b_y):
            if c:
                U += c * (gr["u"][k] + dg * gr["g"][k] + dn * gr["nu"][k])
        xs = np.asarray(x, float).ravel()
        R = self.grid_extent
        ax = np.abs(xs)
        c = np.where(ax > 1e-3, ax, 1e-3)
        tmax = np.sqrt(np.maximum(R**2 - ax**2, 0.0))
        smax = np.arcsinh(tmax / c)
        s = smax[:, None] * uu[None, :]
        t = c[:, None] * np.sinh(s)
        jac = smax[:, None] * wu[None, :] * c[:, None] * np.cosh(s)
        t = np.concatenate([t, -t], axis=1)
        jac = np.concatenate([jac, jac], axis=1)
        xx = np.broadcast_to(xs[:, None], t.shape)
        cp, sp_ = math.cos(psi), math.sin(psi)
        qy, qz = (xx, t) if axis == "y" else (t, xx)
        # the rotated density at q is f(R(-psi) q)
        y0, z0 = cp * qy + sp_ * qz, -sp_ * qy + cp * qz
        h = self.grid_step
        coords = np.vstack([((y0 + R) / h).ravel(), ((z0 + R) / h).ravel()])
        u = map_coordinates(U, coords, order=3, mode="nearest", prefilter=False).reshape(t.shape)
        r = np.sqrt(qy**2 + qz**2)
        inside = r <= R
        f = np.where(inside, np.exp(-np.sqrt(r * r + self.delta**2)) * u, 0.0)
        return (f * jac).sum(axis=1).reshape(np.shape(x))

    def _density_grid(self, g, a_z, a_y, nu, b_z=0.0, b_y=0.0, aniso=(0.0, 0.0)):
        """Cubic-spline coefficients on the grid of u for one (g, a_z, a_y, nu) (the last one is
        kept). The spline filter is linear, so filtering the combined field equals combining the
        filtered fields of :meth:`_grid`; a likelihood fit asks for a new (g, nu) at nearly every
        call, and one filter per call is cheaper than nine per solve."""
        from scipy.ndimage import spline_filter

        b, dg, dn = self._at(g, nu, aniso)
        key = (b["g"], b["nu"], b["aniso"], dg, dn, a_z, a_y, b_z, b_y)
        last = getattr(self, "_dgrid", None)
        if last is not None and last[0] == key:
            return last[1]
        coefs = [(k, c) for k, c in self._coefs(a_z, a_y, b_z, b_y) if c]
        if b["grid"] is not None:
            gr = b["grid"]
            U = np.zeros((self._grid_n, self._grid_n))
            for k, c in coefs:
                U += c * (gr["u"][k] + dg * gr["g"][k] + dn * gr["nu"][k])
        else:
            P = self._interp_matrix()
            f = b["fields"]
            v = sum(c * (f[k] + dg * f["d_g"][k] + dn * f["d_nu"][k]) for k, c in coefs)
            U = spline_filter((P @ v).reshape(self._grid_n, self._grid_n), order=3, mode="nearest")
        self._dgrid = (key, U)
        return U

    def density_q(self, qy, qz, g, a_z=0.0, a_y=0.0, nu=0.0, b_z=0.0, b_y=0.0, aniso=(0.0, 0.0)):
        """f(q) = exp(-sqrt(|q|^2 + delta^2)) u(q) of the unrotated solution for the sources
        a_z S_z + a_y S_y + b_z N_z + b_y N_y (kramers.forms.source_eps and source_ngrad; q-units,
        per unit q_y q_z), u from the cubic-spline grid; zero beyond ``grid_extent``."""
        from scipy.ndimage import map_coordinates

        U = self._density_grid(float(g), float(a_z), float(a_y), float(nu), float(b_z), float(b_y),
                               aniso)
        qy, qz = np.broadcast_arrays(np.asarray(qy, float), np.asarray(qz, float))
        R, h = self.grid_extent, self.grid_step
        coords = np.vstack([((qy + R) / h).ravel(), ((qz + R) / h).ravel()])
        u = map_coordinates(U, coords, order=3, mode="nearest", prefilter=False).reshape(qy.shape)
        r = np.sqrt(qy**2 + qz**2)
        return np.where(r <= R, np.exp(-np.sqrt(r * r + self.delta**2)) * u, 0.0)

    def _field(self, g, nu, a_z, a_y, b_z, b_y, aniso=(0.0, 0.0)) -> np.ndarray:
        """Coefficients of the density's field at (g, nu) for the given sources."""
        b, dg, dn = self._at(float(g), float(nu), aniso)
        f = b["fields"]
        return sum(c * (f[k] + dg * f["d_g"][k] + dn * f["d_nu"][k])
                   for k, c in self._coefs(a_z, a_y, b_z, b_y) if c)

    def negative_mass_q(self, g, a_z=0.0, a_y=0.0, nu=0.0, b_z=0.0, b_y=0.0, aniso=(0.0, 0.0)) -> float:
        """int max(-f, 0) d^2q of the finite-element density (the solver's quadrature points)."""
        u = self._field(g, nu, a_z, a_y, b_z, b_y, aniso)
        return float(np.sum(np.maximum(-self.solver.weights(u), 0.0)))

    def negative_tensor_q(self, g, a_z=0.0, a_y=0.0, nu=0.0, b_z=0.0, b_y=0.0,
                          aniso=(0.0, 0.0)) -> np.ndarray:
        """Raw moment tensor (q-units, unrotated) of min(f, 0): what the negative part of the
        finite-element density contributes to each moment."""
        u = self._field(g, nu, a_z, a_y, b_z, b_y, aniso)
        return raw_tensor(self.solver.qp, np.minimum(self.solver.weights(u), 0.0))

    def marginals(self, edges, kappa, g, epsA, psi, nu=0.0, centered=True, psi_grad=None):
        self.evaluations += 1
        az, ay, _, _ = self._amplitudes(kappa, epsA, psi, psi_grad)
        my, mz = self.mean(kappa, g, epsA, psi, psi_grad, nu) if centered else (0.0, 0.0)
        out = []
        for axis, mu in (("y", my), ("z", mz)):
            out.append(bin_average(lambda u, axis=axis, mu=mu: kappa * self.marginal_q(
                axis, kappa * (u + mu), g, az, ay, psi, nu), edges))
        return tuple(out)

    def solution(self, g, nu=0.0, a=0.0):
        return self.solver.solution(g, nu, a)

    def describe(self) -> dict:
        S = self.solver
        return {"model": self.name, "radius": self.radius, "order": S.order, "dofs": S.dofs,
                "delta": self.delta, "setup_seconds": S.setup_seconds, "solves": S.solves,
                "solve_seconds": S.solve_seconds,
                "evaluations": self.evaluations}


MODELS = ("first-order", "fem")


def make_model(name: str, **kw):
    """A forward model by name ('first-order' or 'fem'), or the object itself."""
    if not isinstance(name, str):
        return name
    if name == "first-order":
        return FirstOrderModel()
    if name == "fem":
        return FEMModel(**kw)
    raise ParameterError("model", name, "first-order, fem, or a forward-model object")


def timed(fn, *a, **kw):
    t0 = time.perf_counter()
    r = fn(*a, **kw)
    return r, time.perf_counter() - t0
