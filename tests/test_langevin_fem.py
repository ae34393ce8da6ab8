"""langevin against the kramers FEM solution (slow): moments within 5 standard errors of the
Monte Carlo, marginals by Hotelling's T^2 across chunks with p > 1e-4 (langevin.estimators).

The FEM tolerance (1e-6 relative L2) is far below the Monte Carlo errors; the splitting's step
bias at dt = 0.05 (~1e-3 relative in <q^2> at g = 0, from the exact chain) is below a third of
a standard error here.
"""

import numpy as np
import pytest

from kramers import fem
from langevin.ensemble import Save, integrate
from langevin.estimators import histogram_fit

P_MIN = 1e-4


def _bin_averaged_marginal(sol, axis, edges, points=4):
    gx, gw = np.polynomial.legendre.leggauss(points)
    lo, hi = edges[:-1], edges[1:]
    x = (0.5 * (hi - lo)[:, None] * gx + 0.5 * (hi + lo)[:, None]).ravel()
    inside = np.abs(x) < sol.radius
    vals = np.zeros_like(x)
    vals[inside] = sol.marginal(axis, x[inside])
    return (vals.reshape(-1, points) * gw).sum(axis=1) / 2.0


def _check(res, sol):
    fm = sol.summary_moments()
    for k in ("mean_abs_q", "mean_q2", "mean_qy_qz"):
        m, se = res.moments[k], res.moments[k + "_stderr"]
        assert abs(m - fm[k]) < 5 * se, (k, m, se, fm[k])
    for axis in ("y", "z"):
        h = res.marginal(axis)
        exp = _bin_averaged_marginal(sol, axis, h.bin_edges[0])
        fit = histogram_fit(h, exp)
        assert fit["bins"] > 10 and fit["p_value"] > P_MIN, (axis, fit)


@pytest.mark.slow
def test_fem_cross_check_with_drag_and_shear():
    g, nu = 0.5, 0.5
    sol = fem.solve(g=g, nu=nu, tol=1e-6)
    res = integrate({"g": g, "nu": nu}, "strang", tracers=20000, steps=2000, dt=0.05, seed=31,
                    save=Save(bins=48, q_max=8.0), chunks=128)
    assert res.stationary
    _check(res, sol)


@pytest.mark.slow
def test_fem_cross_check_small_g_without_drag():
    """nu = 0, g = 0.05: no true steady state; the FEM solves on a disk whose truncated mass is
    ~1e-6 and the ensemble averages a window of tau = 200 after a burn-in of 20, during which
    the escaping tail carries a negligible mass (docs/langevin.md: at g = 0.1 the bulk and the 99.9%
    quantile stay put up to tau = 640)."""
    g = 0.05
    sol = fem.solve(g=g, nu=0.0, tol=1e-6)
    res = integrate({"g": g, "nu": 0.0}, "strang", tracers=20000, steps=4000, dt=0.05, seed=32,
                    save=Save(bins=48, q_max=12.0), chunks=128, warn=False)
    assert res.stationary is False and res.steady_state_exists is False
    _check(res, sol)
