"""Assembly of (W) on one mesh and its solve with unit mass (kramers.forms has the weak forms).

The columns of K sum to zero (conservation), so one equation is redundant: the row and column
of the dof at q = 0 are dropped, the homogeneous problem is solved with u(0) = 1 (and a source
problem with u(0) = 0 from the same LU factors), and the result is scaled to m . u = 1 (``m``
the weighted mass vector). The residual of the dropped equation is the ``multiplier``. (A
bordered system [[K, m], [m^T, 0]] is the textbook alternative; its dense row and column cost
3-30x more fill in SuperLU, docs/fem.md.)
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from skfem import Basis, ElementTriP1, ElementTriP2, ElementTriP3, ElementTriP4

from kramers import forms
from kramers.elements import MAX_ORDER, lagrange_triangle
from powdershear import ParameterError

__all__ = ["ELEMENTS", "MAX_INTORDER", "assemble", "assemble_and_solve", "solve_unit_mass",
           "reduce_and_scale", "sparse_solve", "dot", "Unresolved", "UNRESOLVED_MULTIPLIER"]


# scikit-fem's own up to P4, then kramers.elements' Lagrange triangles (P5 ... P8)
ELEMENTS = {1: ElementTriP1, 2: ElementTriP2, 3: ElementTriP3, 4: ElementTriP4,
             **{p: lagrange_triangle(p) for p in range(5, MAX_ORDER + 1)}}


MAX_INTORDER = 19  # the highest triangle quadrature of scikit-fem


def dot(a, b) -> float:
    """a . b of two vectors by einsum, which stays in one thread: a 1D BLAS dot product (np.dot)
    wakes OpenBLAS's threads, which wait for the cores when other processes hold them."""
    return float(np.einsum("i,i->", np.ravel(a), np.ravel(b)))


def assemble_and_solve(mesh, order, g, nu, a, formulation, M, intorder, s_shear=0.0,
                       colamd=False):
    """Assemble (W) and solve it with unit mass. Returns (basis, u, multiplier, timings);
    ``timings["fallback"]`` is 1 where the LU fell back on COLAMD (``colamd``: use it at once)."""
    t0 = time.perf_counter()
    basis, K, m, rhs = assemble(mesh, order, g, nu, a, formulation, M, intorder, s_shear)
    t1 = time.perf_counter()
    why = ""
    try:
        u, lam, fell_back = solve_unit_mass(basis, K, m, rhs, colamd)
        if lam > UNRESOLVED_MULTIPLIER:
            why = f"the dropped conservation equation is left with a residual of {lam:.1e}"
    except RuntimeError as e:  # singular: the shear is what the mesh does not resolve
        why = " ".join(str(e).split())  # SuperLU's text may hold newlines
    if why:
        if g != 0:
            raise Unresolved("g", g, f"a shear that the finite-element mesh resolves at nu = "
                             f"{nu:g} (raise nu or max_dofs, lower h_max, or lower |g|)",
                             f"singular system with {basis.N} dofs: {why}") from None
        raise Unresolved("nu", nu, "a drag whose Gaussian the finite-element mesh resolves "
                         "(lower h_max or nu)", f"singular system with {basis.N} dofs: {why}"
                         ) from None
    return basis, u, lam, {"assemble": t1 - t0, "solve": time.perf_counter() - t1,
                           "fallback": float(fell_back)}


def assemble(mesh, order, g, nu, a, formulation, M, intorder, s_shear=0.0):
    """The operator K of (W), the weighted mass vector m (mass of f = m . u) and the load."""
    basis = Basis(mesh, ELEMENTS[order](), intorder=intorder)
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
        s = s + forms.source_eps(x, a, nu)
    if s_shear != 0.0:
        s = s + forms.source_shear(x, s_shear)
    rhs = forms.source_load.assemble(basis, s=s) if np.any(s) else np.zeros(basis.N)
    return basis, K, m, rhs


def solve_unit_mass(basis, K, m, rhs, colamd=False):
    """Solve K u = rhs with m . u = 1 without densifying (returns u and the multiplier).

    The columns of K sum to zero (conservation), so one equation is redundant. Drop the row and
    column of the dof at q = 0, solve the homogeneous problem with u_0 = 1 and the source
    problem with u_0 = 0 from one factorisation, then fix the multiple of the homogeneous
    solution by the mass. The residual of the dropped equation is the multiplier."""
    N = basis.N
    i0 = int(np.argmin((basis.doflocs**2).sum(0)))
    keep = np.concatenate([np.arange(i0), np.arange(i0 + 1, N)])
    As, d, col0 = reduce_and_scale(K, i0)
    rhs_h = -col0 * d
    B = np.column_stack([rhs_h, rhs[keep] * d]) if np.any(rhs) else rhs_h[:, None]
    sols, fell_back = sparse_solve(As, B, colamd)  # RuntimeError when singular (caller names g)
    uh = np.empty(N)
    uh[keep] = sols[:, 0] * d
    uh[i0] = 1.0
    u = uh / dot(m, uh)
    if sols.shape[1] > 1:
        us = np.zeros(N)
        us[keep] = sols[:, 1] * d
        u = u + us - dot(m, us) * u
    # the dropped equation holds when the others do (conservation): report its residual
    r = K @ u - rhs
    return u, float(abs(r[i0]) / max(np.abs(K).max(), 1e-300)), fell_back


def reduce_and_scale(K, i0: int):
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


def sparse_solve(A, B, colamd=False):
    """SuperLU with a minimum-degree ordering of A + A^T and diagonal-preferring pivoting
    (far less fill than the default COLAMD on these meshes, docs/fem.md), one step
    of iterative refinement (two when the residual is in [1e-10, 1e-8): if the second gains less
    than 2x the residual is rounding); falls back to COLAMD with partial pivoting if the
    residual is not small, and takes COLAMD at once with ``colamd`` (where the fallback was
    needed before: under a drift the mesh does not resolve the diagonal pivots are refused and
    the symmetric ordering's fill explodes). Returns (X, whether COLAMD was used). Out of
    memory in SuperLU (a singular system) is a RuntimeError."""
    res = np.inf
    if not colamd:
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
        return X, True
    return X, False


#: the residual of the equation dropped for the unit mass (conservation; ``multiplier``) above
#: which a level counts as unresolved: ~1e-15 when the system is solved (every case measured),
#: 7.5e-6 for P8 at (20, 1) on a mesh 2.1 wide, whose f then dips to -2e-5 of its maximum
UNRESOLVED_MULTIPLIER = 1e-8


class Unresolved(ParameterError):
    """The system of one mesh is not solved: LU fails, or the dropped conservation equation
    keeps a residual above UNRESOLVED_MULTIPLIER. At strong shear: elements too coarse for the
    drift (the adaptive loop then starts finer, :func:`_adaptive_solve`)."""

    def __init__(self, name, value, valid, detail=""):
        super().__init__(name, value, valid, detail)
        self.detail = detail
