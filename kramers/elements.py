"""Lagrange triangles of any order for scikit-fem (whose own stop at P4).

``lagrange_triangle(p)`` returns an :class:`skfem.element.ElementH1` subclass with the nodes
i/p, j/p of the reference triangle, laid out as scikit-fem's ElementTriP1 ... P4 are: the three
vertices, then p - 1 nodes on each edge (0 -> 1, 1 -> 2, 0 -> 2, in the direction of the
edge's vertices, which scikit-fem's sorted elements orient alike from both sides), then the
(p - 1)(p - 2)/2 interior nodes. The basis is the monomial basis times the inverse of its
Vandermonde matrix at the nodes (well conditioned enough up to p = 8: the nodal values of
every polynomial of degree p are reproduced to ~1e-13, tested), so p = 2 ... 4 give the same
functions as scikit-fem's elements (tested). Used by :mod:`kramers.fem` for p = 5 ... 8.
"""

from __future__ import annotations

import functools

import numpy as np
from skfem.element.element_h1 import ElementH1
from skfem.refdom import RefTri

__all__ = ["lagrange_triangle", "MAX_ORDER"]

MAX_ORDER = 8


def _nodes(p: int) -> np.ndarray:
    nodes = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]
    nodes += [(k / p, 0.0) for k in range(1, p)]  # edge 0 -> 1
    nodes += [((p - k) / p, k / p) for k in range(1, p)]  # edge 1 -> 2
    nodes += [(0.0, k / p) for k in range(1, p)]  # edge 0 -> 2
    nodes += [(i / p, j / p) for j in range(1, p) for i in range(1, p) if i + j <= p - 1]
    return np.array(nodes)


@functools.cache
def lagrange_triangle(p: int) -> type:
    """The class of the Lagrange triangle of order p (1 <= p <= MAX_ORDER)."""
    if not 1 <= p <= MAX_ORDER:
        raise ValueError(f"p = {p}: the Lagrange triangles are built for 1 <= p <= {MAX_ORDER}")
    nodes = _nodes(p)
    mons = np.array([(a, b) for a in range(p + 1) for b in range(p + 1 - a)])
    V = nodes[:, 0:1] ** mons[None, :, 0] * nodes[:, 1:2] ** mons[None, :, 1]
    coef = np.linalg.inv(V)  # column i: the monomial coefficients of basis function i
    n_int = (p - 1) * (p - 2) // 2
    n = len(mons)
    # d/dx x^a y^b = a x^(a-1) y^b: the monomial it comes from and the factor (0 when a = 0)
    index = {(int(a), int(b)): k for k, (a, b) in enumerate(mons)}
    dx_src = np.array([index.get((a - 1, b), 0) for a, b in mons])
    dy_src = np.array([index.get((a, b - 1), 0) for a, b in mons])
    dx_fac, dy_fac = mons[:, 0].astype(float)[:, None], mons[:, 1].astype(float)[:, None]

    def monomials(x, y):
        """x^a y^b at the points, shape (n_monomials, n_points), in the order of ``mons``
        (by a, then b) by repeated products."""
        mon = np.empty((n, x.size))
        xa = np.ones_like(x)
        k = 0
        for a in range(p + 1):
            row = xa.copy()
            for _ in range(p + 1 - a):
                mon[k] = row
                row *= y
                k += 1
            xa *= x
        return mon

    class _Lagrange(ElementH1):
        nodal_dofs = 1
        facet_dofs = p - 1
        interior_dofs = n_int
        maxdeg = p
        dofnames = ["u"] * (1 + (p - 1) + n_int)
        doflocs = nodes
        refdom = RefTri

        _cache: tuple = (None, None, None)  # (X, values (n, ...), gradients (2, n, ...))

        def _all(self, X):
            """Every basis function and its gradient at X, computed once per X: the monomials
            times the coefficient matrix (one matrix product instead of a loop per function)."""
            if self._cache[0] is not X:
                x, y = np.asarray(X[0], float), np.asarray(X[1], float)
                shape = (n,) + x.shape
                mon = monomials(x.ravel(), y.ravel())
                self._cache = (X, (coef.T @ mon).reshape(shape),
                               np.stack([(coef.T @ (dx_fac * mon[dx_src])).reshape(shape),
                                         (coef.T @ (dy_fac * mon[dy_src])).reshape(shape)]))
            return self._cache[1], self._cache[2]

        def lbasis(self, X, i):
            phi, grad = self._all(X)
            return phi[i], grad[:, i]

        def lbasis_values(self, X) -> np.ndarray:
            """All basis functions at the points X (2, n_points): shape (n_basis, n_points);
            values only (no gradients), for evaluating a solution at many points."""
            return coef.T @ monomials(np.asarray(X[0], float), np.asarray(X[1], float))

    _Lagrange.__name__ = _Lagrange.__qualname__ = f"ElementTriLagrange{p}"
    _Lagrange.__doc__ = f"Lagrange triangle of order {p} (kramers.elements)."
    return _Lagrange
