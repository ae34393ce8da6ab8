"""Initial configurations other than the paper's random placement: a pre-formed plate or
cylinder plus gas (used by ``md patterns`` runs from a pre-formed pattern and by ``md report
--start plate``). They give positions only; :meth:`md.engine.Simulation.set_configuration`
starts a run from them (the velocities stay the Maxwell velocities drawn at set-up).
"""

from __future__ import annotations

import math

import numpy as np

from powdershear import ParameterError

__all__ = ["plate_start", "cylinder_start", "SHAPES"]


def _fill_gas(dense, N, L, excluded, rng, min_gas_distance):
    """Add random gas points (outside ``excluded(p)``, at least ``min_gas_distance`` from every
    point) to the dense points until there are N."""
    n = N / L**3
    pts = [p for p in dense]
    tries = 0
    while len(pts) < N:
        tries += 1
        if tries > 200 * N:
            raise ParameterError("N", N, f"a gas that fits outside the dense phase at n* = {n:.3g}")
        p = rng.uniform(-0.5 * L, 0.5 * L, 3)
        if excluded(p):
            continue
        d = np.asarray(pts) - p
        d -= L * np.round(d / L)
        if np.min(np.einsum("ij,ij->i", d, d)) >= min_gas_distance**2:
            pts.append(p)
    return np.asarray(pts)


def _lattice(L, n_l):
    a = n_l ** (-1.0 / 3.0)
    m = int(L // a)
    return L / m, m  # lattice commensurate with the box


def plate_start(N: int, L: float, n_l: float = 0.8, seed: int = 0, min_gas_distance: float = 1.0):
    """Positions of a pre-formed plate normal to z (a jittered simple cubic lattice at density
    ``n_l`` for |z| < h) plus gas (random, at least ``min_gas_distance`` from any particle),
    N in total at the box density N/L^3, for starting a run near the plate+gas state."""
    rng = np.random.default_rng(seed)
    a, m = _lattice(L, n_l)
    nz_layers = max(1, int(round(0.8 * N / (m * m))))  # 80 % of the particles in the plate
    nz_layers = min(nz_layers, int(L // a) - 2)
    k = np.arange(m)
    X, Y, Z = np.meshgrid(k, k, np.arange(nz_layers), indexing="ij")
    dense = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]) * a
    dense[:, :2] -= 0.5 * L - 0.5 * a
    dense[:, 2] -= 0.5 * (nz_layers - 1) * a
    dense += rng.uniform(-0.05, 0.05, dense.shape)
    if len(dense) > N:
        dense = dense[rng.choice(len(dense), N, replace=False)]
    h = 0.5 * nz_layers * a
    return _fill_gas(dense, N, L, lambda p: abs(p[2]) < h + 0.5, rng, min_gas_distance)


def cylinder_start(N: int, L: float, n_l: float = 0.8, seed: int = 0,
                   min_gas_distance: float = 1.0, fraction: float = 0.8):
    """Like :func:`plate_start` for a pre-formed cylinder along y (the flow direction, Fig.
    steady (c), (f)) holding ``fraction`` of the particles, plus gas."""
    rng = np.random.default_rng(seed)
    a, m = _lattice(L, n_l)
    R = min(math.sqrt(fraction * N * a**3 / (math.pi * L)), 0.5 * L - 1.5 * a)
    k = np.arange(m) * a - 0.5 * L + 0.5 * a
    X, Y, Z = np.meshgrid(k, k, k, indexing="ij")
    dense = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    dense = dense[dense[:, 0] ** 2 + dense[:, 2] ** 2 < R**2]
    dense += rng.uniform(-0.05, 0.05, dense.shape)
    if len(dense) > N:
        dense = dense[rng.choice(len(dense), N, replace=False)]
    return _fill_gas(dense, N, L, lambda p: p[0] ** 2 + p[2] ** 2 < (R + 0.5) ** 2, rng,
                     min_gas_distance)


SHAPES = {"plate": plate_start, "cylinder": cylinder_start}
