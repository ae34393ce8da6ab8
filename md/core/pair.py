"""The pair forces of the model (paper Sec. II A), written once.

Reduced units (sigma = eps = m = 1). Plain arithmetic on floats or NumPy arrays; md.core._kernels
compiles the same functions as inlined numba helpers (``njit(inline="always")``), so the force
kernels, the engine, the restitution and the FCC code all evaluate these lines:

* Lennard-Jones (Eq. LJ): U(r) = 4 (r^-12 - r^-6), F_ij = f(r) r_ij with
  f = 24 r^-6 (2 r^-6 - 1) / r^2 (the force over the distance, -U'(r) / r);
* dashpot (Eq. dashpot): F_ij = -zeta Theta(sigma - r) (v_ij . r_hat) r_hat = g r_ij with
  g = -zeta (v_ij . r_ij) / r^2, dissipating zeta (v_ij . r_hat)^2 per unit time.

Cut-offs (the LJ truncation at r_c, the dashpot's Theta) are the caller's: the kernels apply
them branch-free, the Python code with masks.

numba's on-disk cache is keyed to the file of each cached function, so an edit here does not
invalidate the compiled force kernels: after changing this file, touch md/core/_kernels.py (or delete
md/__pycache__). The force tests compare the kernels with brute-force sums of their own formula.
"""

from __future__ import annotations

__all__ = ["lj_pair", "lj_energy", "lj_radial_force", "dashpot"]


def lj_pair(r2):
    """(U, F/r) of the untruncated LJ pair at squared distance ``r2``."""
    ir2 = 1.0 / r2
    ir6 = ir2 * ir2 * ir2
    return 4.0 * ir6 * (ir6 - 1.0), 24.0 * ir6 * (2.0 * ir6 - 1.0) * ir2


def lj_energy(r):
    """U(r) = 4 (r^-12 - r^-6), untruncated (floats or arrays)."""
    return lj_pair(r * r)[0]


def lj_radial_force(r):
    """-U'(r) = 24 (2 r^-13 - r^-7), the force along r_hat on the first particle."""
    return lj_pair(r * r)[1] * r


def dashpot(vdotr, r2, zeta):
    """(g, q) of the dashpot for a pair with v_ij . r_ij = ``vdotr`` inside sigma: the force
    g r_ij, g = -zeta (v_ij . r_ij) / r^2, and the dissipation rate q = zeta (v_ij . r_hat)^2."""
    vr = vdotr * (1.0 / r2)
    return -zeta * vr, zeta * vr * vr * r2
