"""Cell and half Verlet lists that know the Lees-Edwards shift (paper Sec. II; docs/md.md).

Cells are built in the fractional coordinates of the sheared cell (a = (L,0,0), b = (0,L,0),
c = (0, delta, L)), where the Lees-Edwards lattice is simple cubic and the 27-cell stencil needs
no special case. The number of cells along y accounts for the tilt: the distance between the
planes of constant s_y is L^2 / (n_y sqrt(L^2 + delta^2)). With fewer than 3 cells along a
periodic direction the list is built by the O(N^2) loop instead. A build sorts the particles by
cell (locality); the caller applies the permutation to its arrays.

Rebuild rule, measured relative to the affine flow: with d_i the non-affine displacement since
the build, d_i = r_i(t) - r_i(t_b) - gamma-dot z_i(t_b) (t - t_b) e_y (minimum image), a pair
separation evolves as s(t) = A s(t_b) + (d_i - d_j) with the shear A = 1 + eps e_y e_z^T,
eps = gamma-dot (t - t_b). A pair inside r_c at t was inside r_c + skin at t_b as long as

    ||A^-1|| (r_c + d_1 + d_2) <= r_c + skin,   ||A^-1|| = eps/2 + sqrt(1 + eps^2/4),

with d_1, d_2 the two largest |d_i|. This is exact (no pair is ever missed), and for small
strain it reads d_1 + d_2 + eps r_c / 2 <= skin: a lab-frame rule would instead rebuild whenever
gamma-dot z t reached the skin, i.e. every few steps at high shear.
"""

from __future__ import annotations

import math

import numpy as np

from md.core import _kernels as K
from md.core.box import Box

__all__ = ["NeighborList", "shear_norm"]


def shear_norm(strain: float) -> float:
    """Operator norm of the inverse of the simple shear 1 + strain e_y e_z^T."""
    e = abs(strain)
    return 0.5 * e + math.sqrt(1.0 + 0.25 * e * e)


class NeighborList:
    """A half Verlet list (pairs i < j in the sorted order) of radius cutoff + skin.

    ``nl[i, :cnt[i]]`` are the partners of i. Capacity grows on overflow (the build is redone),
    so no pair is ever dropped.
    """

    def __init__(self, N: int, cutoff: float, skin: float, density: float = 1.0,
                 reach: int = 1):
        self.cutoff = float(cutoff)
        self.skin = float(skin)
        self.radius = self.cutoff + self.skin
        self.reach = int(reach)  # cells of width >= radius / reach, (2 reach + 1)^3 searched
        est = density * 4.0 / 3.0 * math.pi * self.radius**3
        self.capacity = int(max(16, 1.5 * est + 16))
        self.nl = np.zeros((N, self.capacity), np.int32)
        self.cnt = np.zeros(N, np.int64)
        self.builds = 0
        self.method = ""
        self.ncells = (0, 0, 0)

    def cells_for(self, box: Box, m: int = 1) -> np.ndarray:
        """Cells per direction when cells are at least radius / m wide (perpendicular)."""
        L, rl = box.L, self.radius / m
        tilt = box.offset if box.boundary == "lees-edwards" else 0.0
        wy = L * L / math.sqrt(L * L + tilt * tilt)
        return np.array([int(L // rl), int(wy // rl), int(L // rl)], np.int64)

    def _stencil(self, box: Box):
        """(cells, m) of the finest usable grid, or None for the O(N^2) loop."""
        periodic = [True, True, box.boundary != "walls"]
        for m in (self.reach, 1):
            nc = self.cells_for(box, m)
            if nc.min() >= 1 and all(n >= 2 * m + 1 for n, p in zip(nc, periodic, strict=True)
                                     if p):
                return nc, m
        return None

    def build(self, pos: np.ndarray, box: Box) -> np.ndarray | None:
        """Build the list for ``pos``, which is sorted by cell in place. Returns the permutation
        that the caller must apply to every other per-particle array (None if the O(N^2)
        method was used and nothing moved)."""
        st = self._stencil(box)
        rl2 = self.radius**2
        perm = None
        if st is None:
            self.method = "all-pairs"
            self.ncells = (1, 1, 1)
            build = lambda: K.build_all_pairs(pos, box.L, box.offset, box.mode, rl2, self.nl,
                                              self.cnt)
        else:
            nc, m = st
            self.method = "cells"
            self.ncells = tuple(int(n) for n in nc)
            perm, start = K.cell_sort(pos, box.L, box.offset, box.mode, nc)
            pos[:] = pos[perm]
            build = lambda: K.build_cells(pos, box.L, box.offset, box.mode, nc, m, start, rl2,
                                          self.nl, self.cnt)
        longest = build()
        if longest > self.capacity:
            self.capacity = int(longest * 1.25) + 8
            self.nl = np.zeros((len(pos), self.capacity), np.int32)
            longest = build()
            assert longest <= self.capacity
        self.builds += 1
        return perm

    @property
    def pairs(self) -> int:
        return int(self.cnt.sum())

    def needs_rebuild(self, d1: float, d2: float, strain: float) -> bool:
        """True if a pair now inside the cutoff may have been outside the list at the build."""
        return shear_norm(strain) * (self.cutoff + d1 + d2) > self.radius

    def pair_array(self) -> np.ndarray:
        """All listed pairs as an (M, 2) array (for tests)."""
        rows = np.repeat(np.arange(len(self.cnt)), self.cnt)
        cols = np.concatenate([self.nl[i, :c] for i, c in enumerate(self.cnt)]) if len(rows) \
            else np.zeros(0, np.int64)
        return np.stack([rows, cols], axis=1)
