"""Cell and half Verlet lists that know the Lees-Edwards shift (paper Sec. II; docs/md.md).

Cells are built in the fractional coordinates of the sheared cell (a = (L,0,0), b = (0,L,0),
c = (0, delta, L)), where the Lees-Edwards lattice is simple cubic and a stencil of cells needs
no special case. The cell search scans, for each particle, only the cells of its own search
sphere of radius r_c + sk_i + max sk_j, among fine cells (:func:`md.core._kernels.build_sphere`,
whose docstring and docs/md.md prove that no pair is missed). When the box is too small for it
(the search range along a periodic direction would hold a cell twice) the list is built by the
O(N^2) loop instead. A build sorts the particles by cell (locality); the caller applies the
permutation to its arrays.

Rebuild rule. At each build a reference flow u(z) e_y is fixed and every particle gets the
reference velocity u_i = u(z_i(t_b)); d_i = r_i(t) - r_i(t_b) - u_i (t - t_b) e_y (minimum
image) is its displacement relative to that flow. ``rule="affine"`` (the default) takes
u(z) = gamma-dot z;
``rule="profile"`` takes the streaming profile measured at the build: the mean
v_y in z bins, linearly interpolated between bin centres, u(z + L) = u(z) + gamma-dot L (the
Lees-Edwards image moves with +gamma-dot L). With G the largest slope |du/dz| of u (the largest
local shear rate of the reference), a pair separation evolves as
s(t) = A s(t_b) + (d_i - d_j), A = 1 + eps e_y e_z^T, where eps = g (t - t_b) and g, the slope
of the chord of u over the pair's z-extent (mean value theorem, |g| <= G), so a pair inside r_c at
t was inside r_c + skin at t_b as long as

    ||A^-1|| (r_c + d_1 + d_2) <= r_c + skin,   ||A^-1|| <= G (t - t_b)/2 + sqrt(1 + (G (t - t_b))^2/4),

with d_1, d_2 the two largest |d_i|. This is exact (no pair is ever missed) for any Lipschitz
u, whatever its accuracy; the profile only decides how long the list lasts. With the affine
reference G = |gamma-dot|; once a rigid plate has formed (flat v_y(z)) the plate's particles
drift from gamma-dot z e_y by gamma-dot times their distance from the plate's centre, and the
affine rule fires every few steps, while the profile follows the plate. Derivation in
docs/md.md.
"""

from __future__ import annotations

import math

import numpy as np

from md.core import _kernels as K
from md.core.box import Box
from powdershear import check_choice, check_real

__all__ = ["NeighborList", "shear_norm", "REBUILD_RULES", "PROFILE_BIN_WIDTH"]

#: reference flows of the rebuild rule: the affine flow gamma-dot z e_y, or the streaming
#: profile measured at each build
REBUILD_RULES = ("affine", "profile", "adaptive")
#: sphere stencil: cells (r_c + skin) / SPHERE_CELLS wide along (x, y, z)
SPHERE_CELLS = (6, 1, 1)
#: width of the z bins of the measured profile [sigma] (the bins are L / round(L / width) wide)
PROFILE_BIN_WIDTH = 2.0
#: relative slack of the rebuild test (floating-point rounding of d_i and u_i)
_SLACK = 1e-9
#: rule "adaptive": half skins sk_i = (skin / 2) clip(c_i / c_q, 1, ADAPTIVE_MAX) with c_i the
#: particle's speed relative to the reference flow at the build and c_q its ADAPTIVE_QUANTILE
ADAPTIVE_MAX = 3.0
ADAPTIVE_QUANTILE = 0.75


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
                 rule: str = "affine", bin_width: float = PROFILE_BIN_WIDTH,
                 fine: tuple = SPHERE_CELLS):
        self.rule = check_choice("rebuild_rule", rule, REBUILD_RULES)
        self.fine = tuple(float(f) for f in fine)  # cells of (r_c + skin) / fine wide
        self.bin_width = check_real("bin_width", bin_width, 0.0, lo_open=True)
        self.uref = np.zeros(N)
        self.sk = np.full(N, 0.5 * float(skin))  # per-particle half skins
        self.rate = 0.0  # largest slope G of the reference flow
        self.profile = np.zeros(1)
        self.cutoff = float(cutoff)
        self.skin = float(skin)
        self.radius = self.cutoff + self.skin  # the largest pair radius of the list
        est = density * 4.0 / 3.0 * math.pi * self.radius**3
        self.capacity = int(max(16, 1.5 * est + 16))
        self.nl = np.zeros((N, self.capacity), np.int32)
        self.cnt = np.zeros(N, np.int64)
        # the force kernels' chunks of rows (K.pair_chunks, set by every build)
        self.bounds = (np.arange(K.NCHUNK + 1, dtype=np.int64) * N) // K.NCHUNK
        self.builds = 0
        self.method = ""
        self.ncells = (0, 0, 0)

    def _sphere_grid(self, box: Box, skmax: float):
        """Cells of the spherical stencil, about (r_c + skin) / fine wide, or None (then the
        O(N^2) loop) if the box is too small for it. The kernel
        (:func:`md.core._kernels.build_sphere`) scans, along each periodic direction k, an
        index range of at most (2 R / L + w_k) n_k + 2 cells (R = r_c + 2 skmax the widest
        pair, w_y = |delta| / (L n_z) the tilt of a z slab, w_x = w_z = 0, plus the rounding
        margins): the range must not hold a cell twice, so n_k is raised to the smallest count
        for which it fits, if that is at most max(4 times the count asked for, 16)."""
        L = box.L
        tilt = box.offset / L if box.boundary == "lees-edwards" else 0.0
        wy = L / math.sqrt(1.0 + tilt * tilt)
        base = self.cutoff + self.skin
        want = [max(1, int(w * f // base)) for w, f in zip((L, wy, L), self.fine, strict=True)]
        rf = (self.cutoff + 2.0 * skmax) / L + 2.0 * K._STENCIL_EPS
        periodic = [True, True, box.boundary != "walls"]

        def least(extra):  # the smallest n with (2 rf + extra) n + 2 <= n
            room = 1.0 - 2.0 * rf - extra
            return math.inf if room <= 0.0 else math.ceil(2.0 / room)

        nz = max(want[2], least(0.0)) if periodic[2] else want[2]
        nc = [max(want[0], least(0.0)), max(want[1], least(abs(tilt) / nz)), nz]
        if any(n > max(4 * w, 16) for n, w in zip(nc, want, strict=True)):
            return None
        return np.array(nc, np.int64)

    def build(self, pos: np.ndarray, box: Box) -> np.ndarray | None:
        """Build the list for ``pos``, which is sorted by cell in place: pairs within
        cutoff + sk_i + sk_j (the half skins of :meth:`set_reference`, skin / 2 each by
        default). Returns the permutation that the caller must apply to every other
        per-particle array (None if the O(N^2) method was used and nothing moved); ``uref`` and
        ``sk`` are permuted here."""
        if len(self.sk) != len(pos):
            self.sk = np.full(len(pos), 0.5 * self.skin)
        sk = self.sk
        skmax = float(sk.max())  # unchanged by the sort below
        self.radius = self.cutoff + 2.0 * skmax
        rc = self.cutoff
        perm = None
        nc = self._sphere_grid(box, skmax)
        if nc is None:
            self.method = "all-pairs"
            self.ncells = (1, 1, 1)
            build = lambda: K.build_all_pairs(pos, box.L, box.offset, box.mode, rc, sk, self.nl,
                                              self.cnt)
        else:
            self.method = "sphere"
            self.ncells = tuple(int(n) for n in nc)
            perm, start = K.cell_sort(pos, box.L, box.offset, box.mode, nc)
            scratch = np.empty_like(pos)
            K.gather_rows(perm, pos, scratch)
            pos[:] = scratch
            sk = self.sk = np.ascontiguousarray(sk[perm])
            if len(self.uref) == len(pos):
                self.uref = np.ascontiguousarray(self.uref[perm])
            build = lambda: K.build_sphere(pos, box.L, box.offset, box.mode, nc, start, rc, sk,
                                           skmax, self.nl, self.cnt)
        longest = build()
        if longest > self.capacity:
            self.capacity = int(longest * 1.25) + 8
            self.nl = np.zeros((len(pos), self.capacity), np.int32)
            longest = build()
            assert longest <= self.capacity
        K.pair_chunks(self.cnt, K.NCHUNK, self.bounds)
        self.builds += 1
        return perm

    @property
    def pairs(self) -> int:
        return int(self.cnt.sum())

    def set_reference(self, pos: np.ndarray, vel: np.ndarray, box: Box) -> np.ndarray:
        """Fix the reference flow of the rebuild rule for the next build (call it just before
        :meth:`build`, which permutes what it sets): ``uref`` (the reference v_y of each
        particle), ``rate`` (the largest slope G of the reference), ``profile`` (the binned
        non-affine part w(z) of u, zero for the affine rule) and the half skins ``sk``
        (skin / 2, or by speed for the adaptive rule). Without shear (plain periodic box)
        u = 0."""
        N = len(pos)
        if len(self.uref) != N:
            self.uref = np.zeros(N)
        self.sk = np.full(N, 0.5 * self.skin)
        g = box.shear_rate if box.boundary != "periodic" else 0.0
        if g == 0.0:
            self.uref[:] = 0.0
            self.rate = 0.0
            self.profile = np.zeros(1)
        elif self.rule == "affine":
            np.multiply(g, pos[:, 2], out=self.uref)
            self.rate = abs(g)
            self.profile = np.zeros(1)
        else:
            nb = max(1, int(round(box.L / self.bin_width)))
            w = np.zeros(nb)
            self.rate = float(K.flow_profile(pos, vel, box.L, g, box.mode, nb, w))
            K.reference_velocity(pos, box.L, g, box.mode, w, self.uref)
            self.profile = w
        if self.rule == "adaptive" and N > 1:
            c = vel.copy()
            c[:, 1] -= self.uref
            c = np.sqrt(np.einsum("ij,ij->i", c, c))
            k = min(int(ADAPTIVE_QUANTILE * N), N - 1)
            cq = float(np.partition(c, k)[k])
            # the largest pair radius must stay within the minimum-image limit L / 2
            smax = min(ADAPTIVE_MAX * 0.5 * self.skin, 0.25 * box.L - 0.5 * self.cutoff)
            if cq > 0 and smax > 0.5 * self.skin:
                self.sk = np.clip(0.5 * self.skin * c / cq, 0.5 * self.skin, smax)
        return self.uref

    def strain_norm(self, elapsed: float) -> float:
        """Bound on ||A^-1|| of the reference strain between any two particles after
        ``elapsed`` time since the build (the reference's largest slope times it)."""
        return shear_norm(self.rate * elapsed)

    def needs_rebuild(self, e1: float, e2: float, nrm: float) -> bool:
        """True if a pair now inside the cutoff may have been outside the list at the build:
        ``e1``, ``e2`` the two largest excesses nrm |d_i| - sk_i (d_i the displacement relative
        to the reference flow, ``nrm`` = :meth:`strain_norm`). No pair is missed while
        nrm (r_c + |d_i| + |d_j|) <= r_c + sk_i + sk_j for all i != j, i.e.
        e1 + e2 <= -(nrm - 1) r_c."""
        return e1 + e2 > -(nrm - 1.0) * self.cutoff - _SLACK * (self.cutoff + self.skin)

    def pair_array(self) -> np.ndarray:
        """All listed pairs as an (M, 2) array (for tests)."""
        rows = np.repeat(np.arange(len(self.cnt)), self.cnt)
        cols = np.concatenate([self.nl[i, :c] for i, c in enumerate(self.cnt)]) if len(rows) \
            else np.zeros(0, np.int64)
        return np.stack([rows, cols], axis=1)
