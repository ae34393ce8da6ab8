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
                shape = x.shape
                x, y = x.ravel(), y.ravel()
                xp = np.stack([x**a for a in range(p + 1)])
                yp = np.stack([y**b for b in range(p + 1)])
                zero = np.zeros_like(x)
                mon = np.stack([xp[a] * yp[b] for a, b in mons])
                mdx = np.stack([a * xp[a - 1] * yp[b] if a > 0 else zero for a, b in mons])
                mdy = np.stack([b * xp[a] * yp[b - 1] if b > 0 else zero for a, b in mons])
                n = coef.shape[1]
                self._cache = (X, (coef.T @ mon).reshape((n,) + shape),
                               np.stack([(coef.T @ mdx).reshape((n,) + shape),
                                         (coef.T @ mdy).reshape((n,) + shape)]))
            return self._cache[1], self._cache[2]

        def lbasis(self, X, i):
            phi, grad = self._all(X)
            return phi[i], grad[:, i]

        def lbasis_values(self, X) -> np.ndarray:
            """All basis functions at the points X (2, n_points): shape (n_basis, n_points);
            values only (no gradients), for evaluating a solution at many points."""
            x, y = np.asarray(X[0], float), np.asarray(X[1], float)
            mon = np.empty((len(mons), x.size))
            xa = np.ones_like(x)
            k = 0
            for a in range(p + 1):  # mons is ordered by a, then b
                row = xa.copy()
                for _ in range(p + 1 - a):
                    mon[k] = row
                    row *= y
                    k += 1
                xa *= x
            return coef.T @ mon

    _Lagrange.__name__ = _Lagrange.__qualname__ = f"ElementTriLagrange{p}"
    _Lagrange.__doc__ = f"Lagrange triangle of order {p} (kramers.elements)."
    return _Lagrange
