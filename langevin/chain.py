"""The exact stationary law of the discrete schemes at g = nu = 0, without sampling noise.

At g = nu = 0 every scheme of :mod:`langevin.schemes` maps |q| to |q| (the chains are isotropic),
so the stationary law of the *discrete* chain is a 1D problem in r = |q|:

* noise alone over h: r -> Rice law, density (r/s2) exp(-(r^2 + r0^2)/(2 s2)) I0(r r0/s2),
  s2 = 2h (the 2D Gaussian kick of variance 2h per component);
* dry friction over s: r -> max(r - s, 0) (an atom at r = 0);
* Euler-Maruyama's drift step: r -> |r - h| (overshooting q = 0 flips the direction).

On a grid of cells of width dr = h / (2k) every shift is a whole number of cells, so the only
discretisation error is the (column-normalised) midpoint quadrature of the Rice kernel, O(dr^2), removed by
Richardson extrapolation in k. The stationary law solves (I - T) x = 0, sum x = 1 (dense LU). This gives the
weak error (bias) of each scheme's stationary moments to ~1e-6, which the Monte Carlo tests then
check the kernels against (docs/langevin.md, "Weak order").
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.special import i0e

from langevin.schemes import get_scheme
from powdershear import check_int, check_real

__all__ = ["stationary_chain_moments"]


def _rice_matrix(r: np.ndarray, dr: float, s2: float, width: float) -> sparse.csr_matrix:
    n = r.size
    band = int(np.ceil(width / dr))
    rows, cols, vals = [], [], []
    for j0 in range(0, n, 512):
        j = np.arange(j0, min(n, j0 + 512))
        lo = max(0, j0 - band)
        hi = min(n, j[-1] + band + 1)
        i = np.arange(lo, hi)
        ri, rj = r[i][:, None], r[j][None, :]
        k = (ri / s2) * np.exp(-((ri - rj) ** 2) / (2 * s2)) * i0e(ri * rj / s2) * dr
        keep = k > 1e-300
        ii, jj = np.nonzero(keep)
        rows.append(i[ii])
        cols.append(j[jj])
        vals.append(k[keep])
    return sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(n, n))


def _chain(h: float, code: int, k: int, r_max: float):
    dr = h / (2 * k)
    n = int(np.ceil(r_max / dr))
    r = (np.arange(n) + 0.5) * dr
    s2 = 2.0 * h
    K = _rice_matrix(r, dr, s2, 12.0 * np.sqrt(s2))
    k0 = (r / s2) * np.exp(-(r**2) / (2 * s2)) * dr  # from the atom at r = 0
    # columns normalised to one (midpoint-rule defects O(dr^2); the far tail beyond r_max,
    # ~1e-10 of the mass, is folded back): the chain stays exactly stochastic
    K = K @ sparse.diags(1.0 / np.asarray(K.sum(axis=0)).ravel())
    k0 = k0 / k0.sum()
    pre, post = {0: (0, 0), 1: (k, k), 2: (0, 2 * k)}[code]

    # the chain as one (n+1) x (n+1) column-stochastic matrix on (atom, cells), then the
    # stationary vector from (I - T + 1 1^T) x = 1 (nonsingular; sum(x) = 1, (I - T) x = 0)
    def shift_matrix(m):
        rows = np.concatenate([[0], np.zeros(min(m, n), dtype=int), np.arange(1, n - m + 1)])
        cols = np.concatenate([[0], np.arange(1, min(m, n) + 1), np.arange(m + 1, n + 1)])
        return sparse.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n + 1, n + 1))

    noise = sparse.bmat([[sparse.csr_matrix((1, 1)), sparse.csr_matrix((1, n))],
                         [sparse.csr_matrix(k0[:, None]), K]]).tocsr()
    T = shift_matrix(post) @ noise @ shift_matrix(pre)
    if code == 0:  # EM drift r -> |r - h|: cell i -> i - 2k, or 2k - 1 - i when i < 2k
        m = 2 * k
        i = np.arange(n)
        dest = np.where(i >= m, i - m, m - 1 - i)
        flip = sparse.csr_matrix((np.ones(n + 1), (np.concatenate([[0], dest + 1]),
                                                   np.arange(n + 1))), shape=(n + 1, n + 1))
        T = T @ flip
    A = np.eye(n + 1) - T.toarray() + 1.0
    x = np.linalg.solve(A, np.ones(n + 1))
    a, w = x[0], x[1:]
    return {"mean_abs_q": float(w @ r), "mean_q2": float(w @ r**2), "mean_q4": float(w @ r**4),
            "atom_at_zero": float(a), "r": r, "cell_mass": w}


def stationary_chain_moments(dt: float, scheme="strang", k: int = 8, r_max: float = 30.0,
                             cdf_at=None) -> dict[str, float]:
    """Stationary <|q|>, <q^2>, <q^4> of the discrete chain of ``scheme`` at g = nu = 0.

    Computed at grid refinements k and 2k and Richardson-extrapolated (error O(dr^2), dr =
    dt/(2k)); ``*_grid_error`` is the size of that correction. The measurement point is that of
    the kernels (after the full step).

    Parameters
    ----------
    dt : float
        The scheme's step (dimensionless).
    scheme : Scheme or str
        ``"strang"``, ``"lie"`` or ``"em"``.
    k : int
        Grid cells per half step of the coarser grid.
    r_max : float
        Extent of the radial grid.
    cdf_at : array_like, optional
        Also return ``cdf``, P(|q| <= x) at these points (from the finer grid, linear within
        cells).

    Returns
    -------
    dict
        ``mean_abs_q``, ``mean_q2``, ``mean_q4``, ``atom_at_zero``, each with ``*_grid_error``,
        and ``dt``, ``scheme``.

    Raises
    ------
    powdershear.ParameterError
        On a bad ``dt``, ``k`` or scheme.

    Examples
    --------
    The bias of the Strang splitting in <q^2> (exact: 6) at dt = 0.4, on a coarse grid:

    >>> m = stationary_chain_moments(0.4, k=1)
    >>> round(m["mean_q2"], 3), m["scheme"]
    (6.048, 'ExactSplitting')
    """
    dt = check_real("dt", dt, 0.0, lo_open=True)
    k = check_int("k", k, 1)
    code = get_scheme(scheme).code
    c1 = _chain(dt, code, k, r_max)
    c2 = _chain(dt, code, 2 * k, r_max)
    out = {}
    for key in ("mean_abs_q", "mean_q2", "mean_q4", "atom_at_zero"):
        out[key] = c2[key] + (c2[key] - c1[key]) / 3.0
        out[key + "_grid_error"] = abs(c2[key] - c1[key]) / 3.0
    out["dt"] = dt
    out["scheme"] = get_scheme(scheme).name
    if cdf_at is not None:  # P(|q| <= x) of the chain (finer grid; atom included)
        x = np.asarray(cdf_at, dtype=float)
        edges = np.concatenate([[0.0], c2["r"] + 0.5 * (c2["r"][1] - c2["r"][0])])
        cum = c2["atom_at_zero"] + np.concatenate([[0.0], np.cumsum(c2["cell_mass"])])
        out["cdf"] = np.interp(x, edges, cum)
    return out
