"""Repeated solves on one mesh with the matrices assembled once (the forward model of the fits)."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from skfem import Basis

from kramers import forms
from kramers.elements import MAX_ORDER
from kramers.fem.linear import ELEMENTS, MAX_INTORDER, dot
from kramers.fem.mesh import disk_mesh
from kramers.fem.solution import FEMSolution, model_name
from powdershear import ParameterError, check_int, check_real

__all__ = ["AffineSolver", "FIELDS"]

#: the fields of one solve: the unit-mass homogeneous solution, the responses to the
#: kappa-gradient source along q_z and q_y, and to the density-gradient source along q_z and q_y
FIELDS = ("u_h", "w_z", "w_y", "v_z", "v_y")


class AffineSolver:
    """Solves the factored problem for many (g, nu) on one mesh with matrices assembled once.

    With the weight ``exp(-|q|)`` (M = 0) the operator of (W) is affine in the parameters,
    ``K(g, nu) = K_0 + g K_g + nu K_nu`` (``K_0``: ``int wt grad u . grad v``, ``K_g``:
    ``int wt u q_z dv/dq_y``, ``K_nu``: ``int wt u q . grad v``), and the gradient source is linear
    in its amplitude, so each term is assembled once (:meth:`__init__`) and every call of
    :meth:`solve` costs one sparse LU of the combined matrix. One LU gives three fields: the
    unit-mass homogeneous solution ``u_h`` and the zero-mass responses ``w_z``, ``w_y`` to the
    sources ``(|q| - m1) q_z f0_nu`` and ``(|q| - m1) q_y f0_nu`` (the order-eps source of App. A
    along sin(theta) and cos(theta), built on the base state of the same drag nu,
    kramers.forms.source_eps; ``(|q| - 2) q f00`` at nu = 0); f = wt (u_h + a_z w_z + a_y w_y) is
    the solution for the source ``a_z S_z + a_y S_y``. The same LU gives ``v_z``, ``v_y``, the
    responses to the density-gradient sources ``q_z f0_nu`` and ``q_y f0_nu``
    (kramers.forms.source_ngrad), added as ``b_z v_z + b_y v_y``. Exact derivatives in g and nu come from the
    same LU: ``du/dg = -K^-1 K_g u``, ``dw/dnu = K^-1 (dS/dnu - K_nu w)`` (projected onto zero
    mass). The loads of the last few nu are kept.

    The radius is fixed: at nu = 0 and g != 0 the untruncated problem has no steady state and the
    answer depends on it (module docstring); with nu > 0 choose it from :func:`choose_radius`.

    Parameters
    ----------
    radius : float
        Radius of the disk, in [2, 2000].
    order : int
        Element order 1..8.
    h_max, h_min, grading : float
        The graded disk mesh (:func:`disk_mesh`).
    intorder : int or None
        Quadrature order 1..19 (default max(2 order, 6) + 4).
    delta : float
        Smoothing of the friction at q = 0, in [0, 5]: the drift q / sqrt(|q|^2 + delta^2) and the
        weight exp(-sqrt(|q|^2 + delta^2)) instead of Coulomb's (0); the sources sit on the
        matching base state (kramers.forms.source_eps).

    Raises
    ------
    ParameterError
        A parameter out of range.
    """

    def __init__(self, radius: float = 20.0, order: int = 3, h_max: float = 1.0, h_min: float = 2e-3,
                 grading: float = 0.3, intorder: int | None = None, delta: float = 0.0):
        t0 = time.perf_counter()
        self.radius = check_real("radius", radius, 2.0, 2000.0)
        self.delta = check_real("delta", delta, 0.0, 5.0)
        self.order = check_int("order", order, 1, MAX_ORDER)
        intorder = (min(max(2 * order, 6) + 4, MAX_INTORDER) if intorder is None
                    else check_int("intorder", intorder, 1, MAX_INTORDER))
        self.mesh = disk_mesh(self.radius, h_max=h_max, h_min=h_min, grading=grading)
        self.basis = Basis(self.mesh, ELEMENTS[self.order](), intorder=intorder)
        x = np.asarray(self.basis.global_coordinates())
        wt = forms.weight(x, None, self.delta)
        zero = dict(c00=0.0, c01=0.0, c10=0.0, c11=0.0)
        K0 = forms.factored_operator.assemble(self.basis, wt=wt, **zero).tocsr()
        Kg = forms.factored_operator.assemble(self.basis, wt=wt, **{**zero, "c01": 1.0}).tocsr() - K0
        Kn = forms.factored_operator.assemble(self.basis, wt=wt, **{**zero, "c00": 1.0, "c11": 1.0}
                                              ).tocsr() - K0
        self.K0, self.Kg, self.Kn = K0, Kg, Kn
        self._wt = wt
        self._Kb = None  # the anisotropic noise's two matrices, assembled on first use (Kb)
        self.m = forms.weighted_mass.assemble(self.basis, wt=wt)
        self._x = x
        self._loads = {}  # nu -> (loads, their nu-derivatives), the last few
        N = self.basis.N
        self.i0 = int(np.argmin((self.basis.doflocs**2).sum(0)))
        self.keep = np.concatenate([np.arange(self.i0), np.arange(self.i0 + 1, N)])
        xq = self.basis.mapping.F(self.basis.quadrature[0])
        self.qp = xq.reshape(2, -1)
        # f dx at the quadrature points for coefficients u: (wt * interp(u) * dx).ravel()
        self._wdx = (forms.weight(xq, None, self.delta) * self.basis.dx).ravel()
        # interpolation at the quadrature points as one sparse matrix: 8x faster than
        # Basis.interpolate, which the fits call for every field of every solve
        b = self.basis
        nel, nqp = b.basis[0][0].value.shape
        rows = np.broadcast_to(np.arange(nel * nqp), (len(b.basis), nel * nqp)).ravel()
        cols = np.concatenate([np.repeat(b.element_dofs[j], nqp) for j in range(len(b.basis))])
        vals = np.concatenate([b.basis[j][0].value.ravel() for j in range(len(b.basis))])
        self._interp = sp.csr_matrix((vals, (rows, cols)), shape=(nel * nqp, N))
        self.solves = 0
        self.solve_seconds = 0.0
        self.setup_seconds = time.perf_counter() - t0

    @property
    def dofs(self) -> int:
        return self.basis.N

    @property
    def Kb(self) -> tuple:
        """The matrices of an anisotropic noise D (I + B), B = [[b0, b1], [b1, -b0]], for b0 and
        b1 (kramers.forms.aniso_operator): the operator is affine in them too. Assembled on
        first use, so that solvers without the anisotropy do not pay for them."""
        if self._Kb is None:
            gp = forms.grad_phi(self._x, None, self.delta)
            asm = forms.aniso_operator.assemble
            self._Kb = tuple(asm(self.basis, wt=self._wt, b0=b0, b1=b1, gp0=gp[0], gp1=gp[1]).tocsr()
                             for b0, b1 in ((1.0, 0.0), (0.0, 1.0)))
        return self._Kb

    def matrix(self, g: float, nu: float, aniso=(0.0, 0.0)):
        K = self.K0 + g * self.Kg + nu * self.Kn
        if aniso[0] or aniso[1]:
            K = K + aniso[0] * self.Kb[0] + aniso[1] * self.Kb[1]
        return K

    def loads(self, nu: float) -> tuple[np.ndarray, np.ndarray]:
        """The loads of the unit sources on the base state of drag nu and their derivatives in
        nu, each of shape (N, 4): the kappa-gradient source (kramers.forms.source_eps) along q_z
        and q_y, then the density-gradient source (kramers.forms.source_ngrad) along q_z and q_y."""
        if nu not in self._loads:
            x, xs = self._x, self._x[::-1]  # the q_y source is the q_z one with the axes swapped
            asm = forms.source_load.assemble
            d = self.delta
            srcs = (forms.source_eps, forms.source_ngrad)
            dsrcs = (forms.source_eps_dnu, forms.source_ngrad_dnu)
            L = np.column_stack([asm(self.basis, s=f(pts, 1.0, nu, d)) for f in srcs for pts in (x, xs)])
            dL = np.column_stack([asm(self.basis, s=f(pts, 1.0, nu, d)) for f in dsrcs for pts in (x, xs)])
            if len(self._loads) >= 8:
                self._loads.pop(next(iter(self._loads)))
            self._loads[nu] = (L, dL)
        return self._loads[nu]

    def solve(self, g: float, nu: float = 0.0, derivatives: bool = False, aniso=(0.0, 0.0)) -> dict:
        """The five fields at (g, nu) from one LU.

        Parameters
        ----------
        g : float
            Shear.
        nu : float
            Drag, >= 0.
        derivatives : bool
            Also the derivatives in g and nu.
        aniso : (float, float)
            (b0, b1) of an anisotropic noise D (I + B), B = [[b0, b1], [b1, -b0]];
            b0^2 + b1^2 < 1.

        Returns
        -------
        dict
            Coefficient vectors "u_h" (unit mass), "w_z", "w_y", "v_z", "v_y" (zero mass); with
            ``derivatives`` also "d_g" and "d_nu", dicts of the same keys.

        Raises
        ------
        ParameterError
            g not finite or nu < 0.
        """
        t0 = time.perf_counter()
        g = check_real("g", g)
        nu = check_real("nu", nu, 0.0)
        b0, b1 = (check_real("aniso", float(b), -1.0, 1.0) for b in aniso)
        if b0 * b0 + b1 * b1 >= 1.0:
            raise ParameterError("aniso", (b0, b1), "b0^2 + b1^2 < 1 (a positive-definite noise)")
        K = self.matrix(g, nu, (b0, b1)).tocsc()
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
        loads, dloads = self.loads(nu)
        X = sol(np.column_stack([-col0, loads[keep]]))
        U = np.zeros((N, len(FIELDS)))
        U[keep] = X
        U[i0, 0] = 1.0
        def mdot(v):
            return dot(self.m, v)

        uh = U[:, 0] / mdot(U[:, 0])
        out = {"u_h": uh}
        for j, key in enumerate(FIELDS[1:], start=1):
            out[key] = U[:, j] - mdot(U[:, j]) * uh

        def deriv(Kp, dS=None):  # K du = dS - Kp u, du with zero mass; the dropped row is redundant
            R = -np.column_stack([Kp @ out[k] for k in FIELDS])
            if dS is not None:  # the sources depend on the parameter too
                R[:, 1:] += dS
            Y = np.zeros((N, len(FIELDS)))
            Y[keep] = sol(R[keep])
            # homogeneous part: add the multiple of u_h that makes the mass zero
            return {k: Y[:, j] - mdot(Y[:, j]) * uh for j, k in enumerate(FIELDS)}

        if derivatives:
            out["d_g"] = deriv(self.Kg)
            out["d_nu"] = deriv(self.Kn, dloads)
        self.solves += 1
        self.solve_seconds += time.perf_counter() - t0
        return out

    def weights(self, u: np.ndarray) -> np.ndarray:
        """f dx at the quadrature points (``self.qp``).

        Parameters
        ----------
        u : numpy.ndarray
            Coefficients (a field of :meth:`solve` or a combination).

        Returns
        -------
        numpy.ndarray
            One weight per quadrature point.
        """
        return (self._interp @ u) * self._wdx

    def solution(self, g: float, nu: float = 0.0, a: float = 0.0) -> FEMSolution:
        """A :class:`FEMSolution` for the source a S_z (the order-eps source of :func:`solve`).

        Parameters
        ----------
        g, nu, a : float
            Shear, drag and source strength.

        Returns
        -------
        FEMSolution
            Without error estimates (one fixed mesh).
        """
        if self.delta:
            raise ParameterError("delta", self.delta, "0 for a FEMSolution (it knows only the Coulomb "
                                 "weight exp(-|q|); use weights() with a smoothed friction)")
        s = self.solve(g, nu)
        u = s["u_h"] + a * s["w_z"]
        return FEMSolution(g=g, nu=nu, a=a, radius=self.radius, order=self.order,
                           formulation="factored", mesh=self.mesh, basis=self.basis, coeffs=u, M=None,
                           dofs=self.basis.N, model=model_name(g, nu, a),
                           steady=not (nu == 0 and g != 0),
                           steady_reason=("nu > 0: well posed" if nu > 0 else
                                          "g = 0: normalizable" if g == 0 else
                                          "nu = 0 and g != 0: no steady state; truncated at "
                                          f"R = {self.radius:g}"))
