"""Where a joint fit misses: its Pearson chi^2 split into shells of |u| and angular modes.

A chi^2/dof far above 1 says that a model is rejected, not why. The split says which part of
the distribution carries the misfit: the core (|u| < 0.6, where the Coulomb friction puts its
cusp exp(-kappa |u|)), the shoulders, the tails; and, in the shell 1 <= |u| < 3 where most
samples sit, the Fourier modes k of the normalised residuals (n - mu) / sqrt(mu) in the angle
of (u_y, u_z): k = 0 the radial shape, k = 1 the odd (gradient) part, k = 2 the shear
quadrupole. For residuals that are pure noise each |c_k| is of order 1.
"""

from __future__ import annotations

import numpy as np

from md.analysis.joint_hist import JointHistogram

__all__ = ["SHELLS", "residual_structure"]

#: shell edges in |u| (units of the fluctuation velocity)
SHELLS = (0.0, 0.6, 1.5, 3.0, 5.0, 9.0)


def residual_structure(fit, h: JointHistogram, shells=SHELLS, mode_shell=(1.0, 3.0),
                       modes: int = 5) -> dict:
    """The Pearson chi^2 of ``fit`` (a JointFit of ``h``) over the cells with expectation >= 5,
    divided by the fit's dispersion, per shell of |u| (bin centres): cells, the model's counts,
    chi2, chi2 per cell and the ratio data / model of the counts; and the modes
    |c_k| = |sum z e^{-ik theta}| / sqrt(cells), k < ``modes``, of z = (n - mu) / sqrt(mu) in
    ``mode_shell``."""
    P = np.asarray(fit.predictions["bins"], float)
    mu = h.total * P
    n = np.asarray(h.counts, float)
    phi = float(getattr(fit, "dispersion", 1.0) or 1.0)
    c = 0.5 * (h.edges[1:] + h.edges[:-1])
    uy, uz = np.meshgrid(c, c, indexing="ij")
    r = np.hypot(uy, uz)
    ok = mu >= 5
    safe = np.where(ok, mu, 1.0)
    X = np.where(ok, (n - mu) ** 2 / safe, 0.0) / phi
    rows = []
    for lo, hi in zip(shells[:-1], shells[1:], strict=True):
        s = ok & (r >= lo) & (r < hi)
        m = float(mu[s].sum())
        rows.append({"from": lo, "to": hi, "cells": int(s.sum()), "model_counts": m,
                     "chi2": float(X[s].sum()),
                     "chi2_per_cell": float(X[s].sum() / s.sum()) if s.any() else float("nan"),
                     "data_over_model": float(n[s].sum() / m) if m > 0 else float("nan")})
    s = ok & (r >= mode_shell[0]) & (r < mode_shell[1])
    th = np.arctan2(uz[s], uy[s])
    z = ((n - mu) / np.sqrt(safe))[s] / np.sqrt(phi)
    cks = [float(abs(np.sum(z * np.exp(-1j * k * th))) / np.sqrt(max(s.sum(), 1))) for k in range(modes)]
    return {"total_chi2": float(X.sum()), "cells": int(ok.sum()), "shells": rows,
            "mode_shell": list(mode_shell), "modes": cks}
