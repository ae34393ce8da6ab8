"""Numba kernels of the MD engine (paper Sec. II, App. A). Arrays and scalars only.

Conventions shared by every kernel:

* positions in [-L/2, L/2)^3, flow along y, gradient along z;
* ``mode``: 0 plain periodic box, 1 Lees-Edwards (image at z + L displaced by ``delta`` along y and
  moving with +gamma-dot L along y), 2 flat moving walls at z = +-L/2 (periodic in x and y);
* the pair vector is r_ij = r_i - r_j - n (0, delta, L) - (periodic x, y), n the z-image index,
  and the image's velocity carries the offset: v_ij = v_i - v_j - n gamma-dot L e_y;
* work is split in ``NCHUNK`` fixed chunks of particle indices; each chunk owns a force buffer
  and scalar accumulators, summed in chunk order afterwards. The result therefore does not
  depend on how many threads run the chunks (bit for bit).
"""

from __future__ import annotations

import math

from md.core.omp import set_wait_policy

# Threads that wait at a barrier spin a bounded while, then sleep (md/core/omp.py): set before
# the OpenMP runtime starts; a policy the user set wins.
set_wait_policy()

import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402

from md.core import pair as _pair  # noqa: E402

NCHUNK = 8
#: rows of the list shorter than this take the one-pass loop in the lean force kernels (the
#: three passes cost more loop overhead than their SIMD saves; the WCA stage's rows hold ~3
#: pairs): both loops give the same values bit for bit
SHORT_ROW = 16

MODE_PERIODIC = 0
MODE_LEES_EDWARDS = 1
MODE_WALLS = 2

# slots of the per-chunk force accumulators
A_U = 0  # potential energy
A_VIR = 1  # 6 slots: conservative virial xx, yy, zz, xy, xz, yz (sum over pairs r_a F_b)
A_DVIR = 7  # 6 slots: dashpot virial
A_DISS = 13  # dashpot dissipation rate zeta sum (v_ij . r_hat)^2
A_POWER = 14  # boundary power gamma-dot L sum_pairs n F_ij,y
A_PAIRS = 15  # pairs inside the cutoff
NACC = 16
# U, the virials and the pair count are summed only when the force kernels get full=True (the
# steps where observables are taken); the dissipation rate and the boundary power every step.

# slots of the per-chunk drift accumulators
D_JUMP = 0  # kinetic-energy change of velocity jumps (LE crossings or wall reflections)
D_STEP = 1  # largest non-affine displacement in this step
D_BUILD1 = 2  # largest excess nrm |d_i| - sk_i of a displacement since the build (kick_drift)
D_BUILD2 = 3  # second largest excess
D_CROSS = 4  # number of boundary crossings / reflections
NDRIFT = 5


@njit(cache=True, inline="always")
def minimum_image(dx, dy, dz, L, delta, mode):
    """Minimum image of (dx, dy, dz) = r_i - r_j; returns (dx, dy, dz, n) with n the z image."""
    n = 0.0
    if mode != MODE_WALLS:
        if mode == MODE_LEES_EDWARDS:
            n = math.floor(dz / L + 0.5)
            dz -= n * L
            dy -= n * delta
        else:
            dz -= L * math.floor(dz / L + 0.5)
    dy -= L * math.floor(dy / L + 0.5)
    dx -= L * math.floor(dx / L + 0.5)
    return dx, dy, dz, n


@njit(cache=True, inline="always")
def minimum_image_inbox(dx, dy, dz, L, delta, mode):
    """:func:`minimum_image` for two particles inside the box (|components| < L): comparisons
    instead of floor divisions (the force and list kernels)."""
    h = 0.5 * L
    n = 0.0
    if mode != MODE_WALLS:
        if dz > h:
            dz -= L
            n = 1.0
        elif dz < -h:
            dz += L
            n = -1.0
        if mode == MODE_LEES_EDWARDS:
            dy -= n * delta
        else:
            n = 0.0
    if dy > h:
        dy -= L
        if dy > h:
            dy -= L
    elif dy < -h:
        dy += L
        if dy < -h:
            dy += L
    if dx > h:
        dx -= L
    elif dx < -h:
        dx += L
    return dx, dy, dz, n


@njit(cache=True)
def minimum_image_array(dr, L, delta, mode, out, nimg):
    """Vectorised :func:`minimum_image` for an (M, 3) array (for the Box value type and tests)."""
    for k in range(dr.shape[0]):
        dx, dy, dz, n = minimum_image(dr[k, 0], dr[k, 1], dr[k, 2], L, delta, mode)
        out[k, 0] = dx
        out[k, 1] = dy
        out[k, 2] = dz
        nimg[k] = n


@njit(cache=True, inline="always")
def wrap_one(x, y, z, vy, vz, L, delta, gammaL, mode):
    """Put one particle back into [-L/2, L/2)^3.

    Lees-Edwards: crossing z = +L/2 maps z -> z - L, y -> y - delta, v_y -> v_y - gamma-dot L
    (and the opposite at z = -L/2). Walls (App. A, corrected rule, see docs/md.md): at
    z = +-L/2 the particle is mirrored back, v_z -> -v_z and v_y -> +-gamma-dot L - v_y (the
    tangential velocity reversed in the frame of the wall moving at +-gamma-dot L/2). Returns
    (x, y, z, vy, vz, crossings, jump_y, jump_z) with jump = new - old velocity.
    """
    h = 0.5 * L
    cross = 0
    vy0 = vy
    vz0 = vz
    if mode == MODE_WALLS:
        if z >= h:
            z = L - z
            vy = gammaL - vy
            vz = -vz
            cross = 1
        elif z < -h:
            z = -L - z
            vy = -gammaL - vy
            vz = -vz
            cross = 1
        if z >= h:  # a particle faster than a box per step: keep it inside (blow-up guard stops)
            z = math.nextafter(h, 0.0)
    else:
        if z >= h or z < -h:
            n = math.floor(z / L + 0.5)
            z -= n * L
            if mode == MODE_LEES_EDWARDS:
                y -= n * delta
                vy -= n * gammaL
            cross = int(abs(n))
            if z >= h:
                z -= L
    if y >= h or y < -h:
        y -= L * math.floor(y / L + 0.5)
        if y >= h:
            y -= L
    if x >= h or x < -h:
        x -= L * math.floor(x / L + 0.5)
        if x >= h:
            x -= L
    return x, y, z, vy, vz, cross, vy - vy0, vz - vz0


@njit(cache=True)
def wrap_array(pos, vel, L, delta, gammaL, mode):
    """Wrap all particles in place; returns the number of boundary crossings."""
    total = 0
    for i in range(pos.shape[0]):
        x, y, z, vy, vz, c, _, _ = wrap_one(pos[i, 0], pos[i, 1], pos[i, 2], vel[i, 1], vel[i, 2],
                                            L, delta, gammaL, mode)
        pos[i, 0] = x
        pos[i, 1] = y
        pos[i, 2] = z
        vel[i, 1] = vy
        vel[i, 2] = vz
        total += c
    return total


# --------------------------------------------------------------------------------------------
# cells and Verlet lists
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def cell_sort(pos, L, delta, mode, nc):
    """Cell index of each particle in the fractional (sheared-cell) coordinates, and a stable
    counting sort by cell. Returns (perm, cell_start) with cell_start of length ncell + 1.

    Fractional coordinates: s_z = z/L + 1/2, s_y = (y - delta z / L)/L + 1/2 (mod 1),
    s_x = x/L + 1/2: the Lees-Edwards lattice {(L,0,0), (0,L,0), (0,delta,L)} becomes a simple
    cubic one, so a stencil of cells is periodic without special cases.
    """
    N = pos.shape[0]
    nx, ny, nz = nc[0], nc[1], nc[2]
    ncell = nx * ny * nz
    cell = np.empty(N, np.int64)
    tilt = delta / L if mode == MODE_LEES_EDWARDS else 0.0
    for i in range(N):
        sx = pos[i, 0] / L + 0.5
        sz = pos[i, 2] / L + 0.5
        sy = pos[i, 1] / L - tilt * pos[i, 2] / L + 0.5
        sy -= math.floor(sy)
        cx = min(max(int(sx * nx), 0), nx - 1)
        cy = min(max(int(sy * ny), 0), ny - 1)
        cz = min(max(int(sz * nz), 0), nz - 1)
        cell[i] = (cz * ny + cy) * nx + cx
    counts = np.zeros(ncell + 1, np.int64)
    for i in range(N):
        counts[cell[i] + 1] += 1
    for c in range(ncell):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    perm = np.empty(N, np.int64)
    for i in range(N):
        c = cell[i]
        perm[fill[c]] = i
        fill[c] += 1
    return perm, counts


@njit(cache=True)
def gather_rows(perm, src, dst):
    """dst[i] = src[perm[i]] for the rows of (N, 3) arrays: the re-sort of the per-particle
    state at a list build, done at every build (an explicit loop avoids the temporary and
    the generic indexing machinery of numpy's fancy indexing of rows)."""
    for i in range(perm.shape[0]):
        k = perm[i]
        dst[i, 0] = src[k, 0]
        dst[i, 1] = src[k, 1]
        dst[i, 2] = src[k, 2]


@njit(cache=True, inline="always")
def _seg_dist2(p0, p1, q0, q1, iqq, b0, b1):
    """min over t in [b0, b1] of |p + t q|^2 in the plane (p = (p0, p1), q = (q0, q1),
    iqq = 1 / |q|^2)."""
    t = -(p0 * q0 + p1 * q1) * iqq
    t = min(max(t, b0), b1)
    x = p0 + t * q0
    y = p1 + t * q1
    return x * x + y * y


@njit(cache=True, inline="always")
def _row_dist2(u0, u1, v0, v1, L, delta, iqb, iqc):
    """Squared distance from the origin to the parallelogram {(L u + delta v, L v): u in [u0, u1],
    v in [v0, v1]} of the (y, z) plane: the cross-section of a row of cells of the sheared cell
    (u, v the fractional offsets along b = (0, L, 0) and c = (0, delta, L); iqb = 1 / L^2,
    iqc = 1 / (L^2 + delta^2)). Exact: 0 if the origin (u = v = 0: the map is invertible) is
    inside; else the closest point lies on an edge that faces the origin (a convex polygon seen
    from outside), i.e. v = v0 if v0 > 0, v = v1 if v1 < 0, and likewise in u: at most two
    edges."""
    d = 1e300
    inside = True
    if v0 > 0.0 or v1 < 0.0:  # edge v = vv, u free: (delta vv, L vv) + u (L, 0)
        vv = v0 if v0 > 0.0 else v1
        d = _seg_dist2(delta * vv, L * vv, L, 0.0, iqb, u0, u1)
        inside = False
    if u0 > 0.0 or u1 < 0.0:  # edge u = uu, v free: (L uu, 0) + v (delta, L)
        uu = u0 if u0 > 0.0 else u1
        d = min(d, _seg_dist2(L * uu, 0.0, delta, L, iqc, v0, v1))
        inside = False
    return 0.0 if inside else d


@njit(cache=True, inline="always")
def _scan(pos, yc, sk, nl, i, lo, hi, k, xs, ys, zs, ri, cap):
    """Append to row i of ``nl`` (from position k) the j in [max(lo, i + 1), hi) within
    ri + sk[j] of (xs, ys, zs), i's position shifted by the image of the cells scanned (so
    that r = (xs, ys, zs) - (x_j, yc_j, z_j) is the separation from that image of j; ``yc``
    the y of each particle in its fractional cell); returns the new k (rows longer than cap
    are counted, not written)."""
    for j in range(max(lo, i + 1), hi):
        dx = xs - pos[j, 0]
        dy = ys - yc[j]
        dz = zs - pos[j, 2]
        nl[i, min(k, cap - 1)] = j  # branch-free append: store always, advance when inside
        rl = ri + sk[j]
        k += 1 if dx * dx + dy * dy + dz * dz < rl * rl else 0
    return k


#: relative margin of the spherical stencil's ranges (fractional units): rounding of the
#: fractional coordinates (~1e-16) can never move a particle out of the cells searched
_STENCIL_EPS = 1e-9


@njit(cache=True, parallel=True)
def build_sphere(pos, L, delta, mode, nc, cell_start, rc, sk, skmax, nl, cnt):
    """Half Verlet list of cell-sorted particles with a per-particle spherical stencil: for each
    i the j > i within rc + sk[i] + sk[j], searched among the particles whose cells can hold a
    point within R_i = rc + sk[i] + skmax of i (``skmax`` >= every sk[j]). The same pairs as a
    search of the 27 cells around i's cell with cells as wide as the widest pair (the same
    acceptance test on a superset of the candidates), found among far fewer candidates:

    * cells are indexed by the fractional coordinates of the sheared cell (as :func:`cell_sort`),
      sorted with x fastest, so the cells of one (y, z) row that lie within a range of x are
      contiguous in the sorted order and are scanned as one or two (x-periodic) index ranges;
    * z slabs: the rows whose z-range comes within R_i of i (|r_z| < R_i);
    * y rows within a slab: a vector with |r| < R_i and r_z in the slab's range [L v0, L v1] has
      |r_y| < rho = sqrt(R_i^2 - dz^2) (dz the slab's z-distance to i) and fractional y offset
      (r_y - (delta/L) r_z) / L, which bounds the rows;
    * each row: the exact (y, z) distance d of i to the row's parallelogram (:func:`_row_dist2`);
      rows with d >= R_i are skipped and in the others only |r_x| < sqrt(R_i^2 - d^2) is
      scanned.

    Every bound is widened by ``_STENCIL_EPS`` (fractional) so that rounding in the cell
    indices cannot drop a pair. The ranges must not wrap onto themselves (checked by the
    caller: at most n_k cells in any range). Rows whose particles all precede i are skipped (half
    list). Returns the longest row (the caller regrows on overflow)."""
    N = pos.shape[0]
    cap = nl.shape[1]
    nx, ny, nz = nc[0], nc[1], nc[2]
    le = mode == MODE_LEES_EDWARDS
    dl = delta if le else 0.0
    tilt = dl / L
    zper = mode != MODE_WALLS
    eps = _STENCIL_EPS
    iqb = 1.0 / (L * L)
    iqc = 1.0 / (L * L + dl * dl)
    iny = 1.0 / ny
    yc = np.empty(N)  # y of each particle in its fractional cell: s_y in [0, 1)
    for i in prange(N):
        yc[i] = pos[i, 1] - L * math.floor(pos[i, 1] / L - tilt * pos[i, 2] / L + 0.5)
    for i in prange(N):
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        ri = rc + sk[i]
        R = ri + skmax
        R2 = R * R
        m2 = eps * R2
        sx = xi / L + 0.5
        sz = zi / L + 0.5
        sy = yi / L - tilt * zi / L + 0.5
        sy -= math.floor(sy)
        yci = yc[i]
        rf = R / L + eps
        jz_lo = int(math.floor((sz - rf) * nz))
        jz_hi = int(math.floor((sz + rf) * nz))
        if not zper:
            jz_lo = max(jz_lo, 0)
            jz_hi = min(jz_hi, nz - 1)
        k = 0
        for jzu in range(jz_lo, jz_hi + 1):
            v0 = jzu / nz - sz
            v1 = (jzu + 1) / nz - sz
            vz = 0.0 if v0 <= 0.0 <= v1 else min(abs(v0), abs(v1))
            dz = max(L * (vz - eps), 0.0)
            if dz * dz >= R2:
                continue
            rho = math.sqrt(R2 - dz * dz) / L
            t0 = tilt * v0
            t1 = tilt * v1
            jy_lo = int(math.floor((sy - rho - max(t0, t1) - eps) * ny))
            jy_hi = int(math.floor((sy + rho - min(t0, t1) + eps) * ny))
            jz = jzu
            zs = zi  # i shifted by minus the image of the slab: n_z c, c = (0, delta, L)
            ys0 = yci
            if jz < 0:
                jz += nz
                zs += L
                ys0 += dl
            elif jz >= nz:
                jz -= nz
                zs -= L
                ys0 -= dl
            jy = jy_lo
            ys0 -= L * math.floor(jy_lo / ny)  # and minus the y image n_y b of the first row
            while jy < 0:
                jy += ny
            while jy >= ny:
                jy -= ny
            for jyu in range(jy_lo, jy_hi + 1):
                row = (jz * ny + jy) * nx
                ys = ys0
                jy += 1
                if jy == ny:
                    jy = 0
                    ys0 -= L
                if cell_start[row + nx] <= i + 1:  # every particle of the row precedes i + 1
                    continue
                # the row's (y, z) distance to i, widened by the margin m: a = R^2 - d^2 + m
                a = R2 + m2 - _row_dist2(jyu * iny - sy, (jyu + 1) * iny - sy, v0, v1, L, dl,
                                         iqb, iqc)
                if a <= 0.0:
                    continue
                wf = math.sqrt(a) / L + eps
                jx_lo = int(math.floor((sx - wf) * nx))
                jx_hi = int(math.floor((sx + wf) * nx))
                # one or two (x-periodic) index ranges, in increasing x offset, each with
                # its x image
                if jx_lo < 0:
                    k = _scan(pos, yc, sk, nl, i, cell_start[row + jx_lo + nx],
                              cell_start[row + nx], k, xi + L, ys, zs, ri, cap)
                    k = _scan(pos, yc, sk, nl, i, cell_start[row], cell_start[row + jx_hi + 1],
                              k, xi, ys, zs, ri, cap)
                elif jx_hi >= nx:
                    k = _scan(pos, yc, sk, nl, i, cell_start[row + jx_lo], cell_start[row + nx],
                              k, xi, ys, zs, ri, cap)
                    k = _scan(pos, yc, sk, nl, i, cell_start[row],
                              cell_start[row + jx_hi - nx + 1], k, xi - L, ys, zs, ri, cap)
                else:
                    k = _scan(pos, yc, sk, nl, i, cell_start[row + jx_lo],
                              cell_start[row + jx_hi + 1], k, xi, ys, zs, ri, cap)
        cnt[i] = k
    return cnt.max() if N > 0 else 0


@njit(cache=True)
def flow_profile(pos, vel, L, gamma, mode, nb, w):
    """Streaming profile for the rebuild rule (md/core/neighbors.py): ``w[k]`` = mean of the
    non-affine velocity v_y - gamma-dot z over the particles in z bin k of ``nb`` (width L/nb),
    0 in empty bins. Serial (deterministic). Returns the largest slope |du/dz| of the
    piecewise-linear reference u(z) = gamma-dot z + w(z) interpolated between bin centres:
    periodic in w for Lees-Edwards (the segment from the last centre to the first one + L
    included), flat w beyond the end centres with walls."""
    sums = np.zeros(nb)
    counts = np.zeros(nb)
    for i in range(pos.shape[0]):
        z = pos[i, 2]
        k = min(max(int((z / L + 0.5) * nb), 0), nb - 1)
        sums[k] += vel[i, 1] - gamma * z
        counts[k] += 1.0
    for k in range(nb):
        w[k] = sums[k] / counts[k] if counts[k] > 0 else 0.0
    h = L / nb
    g = abs(gamma)
    nseg = nb if mode != MODE_WALLS else nb - 1
    for k in range(nseg):
        k1 = k + 1 if k + 1 < nb else 0
        s = abs(gamma + (w[k1] - w[k]) / h)
        if s > g:
            g = s
    return g


@njit(cache=True)
def reference_velocity(pos, L, gamma, mode, w, uref):
    """uref[i] = u(z_i) = gamma-dot z_i + w(z_i), w linearly interpolated between the bin
    centres of :func:`flow_profile` (periodic for Lees-Edwards, flat beyond the end centres
    with walls)."""
    nb = w.shape[0]
    for i in range(pos.shape[0]):
        z = pos[i, 2]
        q = (z / L + 0.5) * nb - 0.5
        k0 = int(math.floor(q))
        f = q - k0
        if mode == MODE_WALLS:
            if k0 < 0:
                k0 = 0
                f = 0.0
            elif k0 >= nb - 1:
                k0 = nb - 1
                f = 0.0
            k1 = min(k0 + 1, nb - 1)
        else:
            if k0 < 0:
                k0 += nb
            elif k0 >= nb:
                k0 -= nb
            k1 = k0 + 1 if k0 + 1 < nb else 0
        uref[i] = gamma * z + ((1.0 - f) * w[k0] + f * w[k1])


@njit(cache=True, parallel=True)
def build_all_pairs(pos, L, delta, mode, rc, sk, nl, cnt):
    """Half Verlet list by the O(N^2) loop (small boxes with fewer than 3 cells a side)."""
    N = pos.shape[0]
    cap = nl.shape[1]
    for i in prange(N):
        k = 0
        for j in range(i + 1, N):
            dx, dy, dz, _ = minimum_image_inbox(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1],
                                          pos[i, 2] - pos[j, 2], L, delta, mode)
            rl = rc + sk[i] + sk[j]
            if dx * dx + dy * dy + dz * dz < rl * rl:
                if k < cap:
                    nl[i, k] = j
                k += 1
        cnt[i] = k
    return cnt.max() if N > 0 else 0


# --------------------------------------------------------------------------------------------
# forces
# --------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _chunk_bounds(c, N, nchunk):
    return (c * N) // nchunk, ((c + 1) * N) // nchunk


@njit(cache=True)
def pair_chunks(cnt, nchunk, bounds):
    """Split the particles (in list order) into ``nchunk`` ranges of about equal listed pairs:
    bounds[c] is the first i of chunk c (bounds[0] = 0, bounds[nchunk] = N). The force kernels
    give chunk c the rows bounds[c] <= i < bounds[c + 1]; the split depends on the list only,
    not on the thread count, so the forces stay the same bit for bit on any number of threads.
    (Equal index ranges put most pairs on one thread in a clustered state: the dense slab is
    a contiguous range of the cell-sorted order.)"""
    N = cnt.shape[0]
    total = 0
    for i in range(N):
        total += cnt[i]
    bounds[0] = 0
    c = 1
    run = 0
    for i in range(N):
        while c < nchunk and run * nchunk >= c * total:
            bounds[c] = i
            c += 1
        run += cnt[i]
    while c <= nchunk:
        bounds[c] = N
        c += 1


# ---- pair forces (md.core.pair, compiled and inlined into every force kernel) -------------------------
_lj_untruncated = njit(inline="always", cache=True)(_pair.lj_pair)
dashpot = njit(inline="always", cache=True)(_pair.dashpot)


@njit(inline="always", cache=True)
def lj_pair(r2, rc2):
    """(U, F/r) of md.core.pair.lj_pair truncated at r^2 = rc2: both 0 beyond (branch-free selects,
    not jumps: listed pairs are inside r_c at random, and mispredicted branches cost more than
    the arithmetic)."""
    inside = r2 < rc2
    u, fr = _lj_untruncated(r2)
    return (u if inside else 0.0), (fr if inside else 0.0)


@njit(cache=True, parallel=True, error_model="numpy")
def forces_lj(pos, nl, cnt, bounds, L, delta, gammaL, mode, rc2, eshift, full, fbuf, acc, force):
    """LJ forces (Eq. LJ), truncated at sqrt(rc2) and shifted by ``eshift`` (0 for the paper's
    truncated-not-shifted LJ, 1 for WCA at rc = 2^(1/6)). Writes ``force`` and per-chunk
    accumulators ``acc`` (see the A_* slots)."""
    N = pos.shape[0]
    nchunk = fbuf.shape[0]
    for c in prange(nchunk):
        lo, hi = bounds[c], bounds[c + 1]
        fb = fbuf[c]
        for k in range(lo, N):
            fb[k, 0] = 0.0
            fb[k, 1] = 0.0
            fb[k, 2] = 0.0
        u = 0.0
        vxx = 0.0
        vyy = 0.0
        vzz = 0.0
        vxy = 0.0
        vxz = 0.0
        vyz = 0.0
        pw = 0.0
        npair = 0
        for i in range(lo, hi):
            xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
            fxi = 0.0
            fyi = 0.0
            fzi = 0.0
            for kk in range(cnt[i]):
                j = nl[i, kk]
                dx, dy, dz, n, r2 = _separation(pos, j, xi, yi, zi, L, delta, mode)
                inside = r2 < rc2
                e, fr = lj_pair(r2, rc2)  # F_ij = fr r_ij
                fx = fr * dx
                fy = fr * dy
                fz = fr * dz
                fxi, fyi, fzi, pw = _add_pair(fb, j, fx, fy, fz, n, fxi, fyi, fzi, pw)
                if full:  # only on observation steps
                    u += (e + eshift) if inside else 0.0
                    vxx += dx * fx
                    vyy += dy * fy
                    vzz += dz * fz
                    vxy += dx * fy
                    vxz += dx * fz
                    vyz += dy * fz
                    npair += 1 if inside else 0
            fb[i, 0] += fxi
            fb[i, 1] += fyi
            fb[i, 2] += fzi
        a = acc[c]
        for s in range(NACC):
            a[s] = 0.0
        a[A_U] = u
        a[A_VIR] = vxx
        a[A_VIR + 1] = vyy
        a[A_VIR + 2] = vzz
        a[A_VIR + 3] = vxy
        a[A_VIR + 4] = vxz
        a[A_VIR + 5] = vyz
        a[A_POWER] = gammaL * pw
        a[A_PAIRS] = npair
    _reduce(fbuf, bounds, force)


@njit(cache=True, parallel=True, error_model="numpy")
def forces_lj_dashpot(pos, vel, nl, cnt, bounds, L, delta, gammaL, mode, rc2, zeta, full, fbuf, acc,
                      force):
    """LJ (Eq. LJ, truncated not shifted) plus the dashpot (Eq. dashpot)
    F = -zeta Theta(1 - r)(v_ij . r_hat) r_hat, with v_ij carrying the Lees-Edwards offset."""
    N = pos.shape[0]
    nchunk = fbuf.shape[0]
    for c in prange(nchunk):
        lo, hi = bounds[c], bounds[c + 1]
        fb = fbuf[c]
        for k in range(lo, N):
            fb[k, 0] = 0.0
            fb[k, 1] = 0.0
            fb[k, 2] = 0.0
        u = 0.0
        vxx = 0.0
        vyy = 0.0
        vzz = 0.0
        vxy = 0.0
        vxz = 0.0
        vyz = 0.0
        dxx = 0.0
        dyy = 0.0
        dzz = 0.0
        dxy = 0.0
        dxz = 0.0
        dyz = 0.0
        diss = 0.0
        pw = 0.0
        npair = 0
        for i in range(lo, hi):
            xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
            uxi, uyi, uzi = vel[i, 0], vel[i, 1], vel[i, 2]
            fxi = 0.0
            fyi = 0.0
            fzi = 0.0
            for kk in range(cnt[i]):
                j = nl[i, kk]
                dx, dy, dz, n, r2 = _separation(pos, j, xi, yi, zi, L, delta, mode)
                inside = r2 < rc2
                e, fr = lj_pair(r2, rc2)
                fx = fr * dx
                fy = fr * dy
                fz = fr * dz
                if full:  # only on observation steps
                    u += e
                    vxx += dx * fx
                    vyy += dy * fy
                    vzz += dz * fz
                    vxy += dx * fy
                    vxz += dx * fz
                    vyz += dy * fz
                    npair += 1 if inside else 0
                if r2 < 1.0:
                    g, q = _dashpot_pair(vel, j, uxi, uyi, uzi, dx, dy, dz, n, r2, gammaL, zeta)
                    gx = g * dx
                    gy = g * dy
                    gz = g * dz
                    if full:
                        dxx += dx * gx
                        dyy += dy * gy
                        dzz += dz * gz
                        dxy += dx * gy
                        dxz += dx * gz
                        dyz += dy * gz
                    diss += q
                    fx += gx
                    fy += gy
                    fz += gz
                fxi, fyi, fzi, pw = _add_pair(fb, j, fx, fy, fz, n, fxi, fyi, fzi, pw)
            fb[i, 0] += fxi
            fb[i, 1] += fyi
            fb[i, 2] += fzi
        a = acc[c]
        a[A_U] = u
        a[A_VIR] = vxx
        a[A_VIR + 1] = vyy
        a[A_VIR + 2] = vzz
        a[A_VIR + 3] = vxy
        a[A_VIR + 4] = vxz
        a[A_VIR + 5] = vyz
        a[A_DVIR] = dxx
        a[A_DVIR + 1] = dyy
        a[A_DVIR + 2] = dzz
        a[A_DVIR + 3] = dxy
        a[A_DVIR + 4] = dxz
        a[A_DVIR + 5] = dyz
        a[A_DISS] = diss
        a[A_POWER] = gammaL * pw
        a[A_PAIRS] = npair
    _reduce(fbuf, bounds, force)


@njit(cache=True, inline="always")
def _lj_rows(pos, nli, m, xi, yi, zi, L, delta, mode, rc2, t):
    """The LJ part of row i of the list in two passes over scratch ``t`` (5, capacity): first
    the differences r_i - r_j (a gather, scalar), then the minimum image, r^2 and F_ij = fr r_ij
    over contiguous arrays, which the compiler turns into SIMD code (no reductions, no
    scatters, no fast-math: every value is the one the scalar kernels compute, bit for bit).
    On return t[0:3, k] holds F_ij, t[3, k] r^2 and t[4, k] the z image n of pair k."""
    tx = t[0]
    ty = t[1]
    tz = t[2]
    tr = t[3]
    tn = t[4]
    for kk in range(m):
        j = nli[kk]
        tx[kk] = xi - pos[j, 0]
        ty[kk] = yi - pos[j, 1]
        tz[kk] = zi - pos[j, 2]
    for kk in range(m):
        dx, dy, dz, n = minimum_image_inbox(tx[kk], ty[kk], tz[kk], L, delta, mode)
        r2 = dx * dx + dy * dy + dz * dz
        _, fr = lj_pair(r2, rc2)
        tx[kk] = fr * dx
        ty[kk] = fr * dy
        tz[kk] = fr * dz
        tr[kk] = r2
        tn[kk] = n


@njit(cache=True, inline="always")
def _separation(pos, j, xi, yi, zi, L, delta, mode):
    """(dx, dy, dz, n, r^2) of the pair (i, j) for i at (xi, yi, zi): the arithmetic of every
    force kernel."""
    dx, dy, dz, n = minimum_image_inbox(xi - pos[j, 0], yi - pos[j, 1], zi - pos[j, 2], L, delta,
                                        mode)
    return dx, dy, dz, n, dx * dx + dy * dy + dz * dz


@njit(cache=True, inline="always")
def _dashpot_pair(vel, j, uxi, uyi, uzi, dx, dy, dz, n, r2, gammaL, zeta):
    """(g, q) of :func:`dashpot` for the pair (i, j) inside sigma: v_ij . r_ij / r^2 with the
    image velocity offset -n gamma-dot L e_y (i's velocity (uxi, uyi, uzi))."""
    return dashpot((uxi - vel[j, 0]) * dx + (uyi - vel[j, 1] - n * gammaL) * dy
                   + (uzi - vel[j, 2]) * dz, r2, zeta)


@njit(cache=True, inline="always")
def _add_dashpot(vel, j, uxi, uyi, uzi, dx, dy, dz, n, r2, gammaL, zeta, fx, fy, fz, diss):
    """The dashpot of a pair inside sigma added to its force (fx, fy, fz) and to ``diss``, as
    :func:`forces_lj_dashpot` adds it."""
    g, q = _dashpot_pair(vel, j, uxi, uyi, uzi, dx, dy, dz, n, r2, gammaL, zeta)
    return fx + g * dx, fy + g * dy, fz + g * dz, diss + q


@njit(cache=True, inline="always")
def _add_pair(fb, j, fx, fy, fz, n, fxi, fyi, fzi, pw):
    """F_ij into i's sums and -F_ij into j's buffer row, and the boundary power n F_ij,y, in the
    order every force kernel sums them in; returns the new (fxi, fyi, fzi, pw)."""
    fxi += fx
    fyi += fy
    fzi += fz
    fb[j, 0] -= fx
    fb[j, 1] -= fy
    fb[j, 2] -= fz
    return fxi, fyi, fzi, pw + n * fy


@njit(cache=True, parallel=True, error_model="numpy")
def forces_lj_lean(pos, nl, cnt, bounds, L, delta, gammaL, mode, rc2, eshift, fbuf, acc, force):
    """:func:`forces_lj` without U, virials and pair count (steps without observers): the same
    forces bit for bit. Rows of ``SHORT_ROW`` pairs or more are computed in the passes of
    :func:`_lj_rows`, then summed and scattered in list order, as :func:`forces_lj` sums them;
    shorter rows in one pass."""
    N = pos.shape[0]
    nchunk = fbuf.shape[0]
    for c in prange(nchunk):
        lo, hi = bounds[c], bounds[c + 1]
        fb = fbuf[c]
        for k in range(lo, N):
            fb[k, 0] = 0.0
            fb[k, 1] = 0.0
            fb[k, 2] = 0.0
        t = np.empty((5, nl.shape[1]))
        pw = 0.0
        for i in range(lo, hi):
            m = cnt[i]
            nli = nl[i]
            xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
            fxi = 0.0
            fyi = 0.0
            fzi = 0.0
            if m < SHORT_ROW:  # one pass
                for kk in range(m):
                    j = nli[kk]
                    dx, dy, dz, n, r2 = _separation(pos, j, xi, yi, zi, L, delta, mode)
                    _, fr = lj_pair(r2, rc2)
                    fxi, fyi, fzi, pw = _add_pair(fb, j, fr * dx, fr * dy, fr * dz, n, fxi, fyi,
                                                  fzi, pw)
            else:
                _lj_rows(pos, nli, m, xi, yi, zi, L, delta, mode, rc2, t)
                for kk in range(m):
                    fxi, fyi, fzi, pw = _add_pair(fb, nli[kk], t[0, kk], t[1, kk], t[2, kk],
                                                  t[4, kk], fxi, fyi, fzi, pw)
            fb[i, 0] += fxi
            fb[i, 1] += fyi
            fb[i, 2] += fzi
        a = acc[c]
        for s in range(NACC):
            a[s] = 0.0
        a[A_POWER] = gammaL * pw
    _reduce(fbuf, bounds, force)


@njit(cache=True, parallel=True, error_model="numpy")
def forces_lj_dashpot_lean(pos, vel, nl, cnt, bounds, L, delta, gammaL, mode, rc2, zeta, fbuf,
                           acc, force):
    """:func:`forces_lj_dashpot` without U, virials and pair count (steps without observers):
    the same forces bit for bit. The LJ part of a row of ``SHORT_ROW`` pairs or more comes from
    :func:`_lj_rows`; the dashpot is added in the scalar pass that sums and scatters, for the
    few pairs inside sigma only (their r_ij recomputed by the same arithmetic), so the
    velocities are read only there. Shorter rows in one pass."""
    N = pos.shape[0]
    nchunk = fbuf.shape[0]
    for c in prange(nchunk):
        lo, hi = bounds[c], bounds[c + 1]
        fb = fbuf[c]
        for k in range(lo, N):
            fb[k, 0] = 0.0
            fb[k, 1] = 0.0
            fb[k, 2] = 0.0
        t = np.empty((5, nl.shape[1]))
        diss = 0.0
        pw = 0.0
        for i in range(lo, hi):
            xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
            m = cnt[i]
            nli = nl[i]
            uxi, uyi, uzi = vel[i, 0], vel[i, 1], vel[i, 2]
            fxi = 0.0
            fyi = 0.0
            fzi = 0.0
            if m < SHORT_ROW:  # one pass
                for kk in range(m):
                    j = nli[kk]
                    dx, dy, dz, n, r2 = _separation(pos, j, xi, yi, zi, L, delta, mode)
                    _, fr = lj_pair(r2, rc2)
                    fx = fr * dx
                    fy = fr * dy
                    fz = fr * dz
                    if r2 < 1.0:
                        fx, fy, fz, diss = _add_dashpot(vel, j, uxi, uyi, uzi, dx, dy, dz, n, r2,
                                                        gammaL, zeta, fx, fy, fz, diss)
                    fxi, fyi, fzi, pw = _add_pair(fb, j, fx, fy, fz, n, fxi, fyi, fzi, pw)
            else:
                _lj_rows(pos, nli, m, xi, yi, zi, L, delta, mode, rc2, t)
                for kk in range(m):
                    j = nli[kk]
                    fx = t[0, kk]
                    fy = t[1, kk]
                    fz = t[2, kk]
                    n = t[4, kk]
                    if t[3, kk] < 1.0:
                        dx, dy, dz, n, r2 = _separation(pos, j, xi, yi, zi, L, delta, mode)
                        fx, fy, fz, diss = _add_dashpot(vel, j, uxi, uyi, uzi, dx, dy, dz, n, r2,
                                                        gammaL, zeta, fx, fy, fz, diss)
                    fxi, fyi, fzi, pw = _add_pair(fb, j, fx, fy, fz, n, fxi, fyi, fzi, pw)
            fb[i, 0] += fxi
            fb[i, 1] += fyi
            fb[i, 2] += fzi
        a = acc[c]
        for s in range(NACC):
            a[s] = 0.0
        a[A_DISS] = diss
        a[A_POWER] = gammaL * pw
    _reduce(fbuf, bounds, force)


@njit(cache=True, parallel=True)
def _reduce(fbuf, bounds, force):
    """force[k] = sum over chunks c (in order) of fbuf[c, k]; chunk c only touched k >= bounds[c]."""
    nchunk = fbuf.shape[0]
    N = force.shape[0]
    for k in prange(N):
        fx = 0.0
        fy = 0.0
        fz = 0.0
        for c in range(nchunk):
            if k >= bounds[c]:
                fx += fbuf[c, k, 0]
                fy += fbuf[c, k, 1]
                fz += fbuf[c, k, 2]
        force[k, 0] = fx
        force[k, 1] = fy
        force[k, 2] = fz


# --------------------------------------------------------------------------------------------
# integrator (velocity Verlet with a predicted velocity for the dashpot)
# --------------------------------------------------------------------------------------------
@njit(cache=True, parallel=True)
def kick_drift(pos, vel, force, vpred, xref, uref, sk, nrm, tb, dt, L, delta_new, gamma, mode,
               predict, dacc):
    """First half of a step: v += dt/2 F; x += dt v; wrap (with the velocity jumps at the
    boundary); the predicted velocity vpred = v + dt/2 F used by the dashpot force.

    Per chunk (``dacc``): kinetic energy of the velocity jumps evaluated with the half-step
    velocity, the largest non-affine displacement of the step (|dt (v - gamma-dot z e_y)|) and
    the two largest displacements since the list build at time tb ago relative to the
    reference flow of the build: |r - r_ref - u_ref tb e_y| in the minimum image (``xref``:
    positions at build, ``uref``: the reference velocity of each particle, md/core/neighbors.py),
    reported as the two largest excesses e_i = nrm |d_i| - sk[i] over the particle's half skin
    (``nrm``: the bound on ||A^-1|| of the strain since the build; e_i = |d_i| with nrm = 1 and
    sk = 0).
    Mass m = 1.
    """
    N = pos.shape[0]
    nchunk = dacc.shape[0]
    hdt = 0.5 * dt
    gammaL = gamma * L
    for c in prange(nchunk):
        lo, hi = _chunk_bounds(c, N, nchunk)
        jump = 0.0
        dstep = 0.0
        b1 = -1e300
        b2 = -1e300
        ncross = 0
        for i in range(lo, hi):
            vx = vel[i, 0] + hdt * force[i, 0]
            vy = vel[i, 1] + hdt * force[i, 1]
            vz = vel[i, 2] + hdt * force[i, 2]
            z0 = pos[i, 2]
            sx = dt * vx
            sy = dt * (vy - gamma * z0)
            sz = dt * vz
            d = math.sqrt(sx * sx + sy * sy + sz * sz)
            if not d <= dstep and dstep == dstep:  # NaN sticks
                dstep = d
            znew = z0 + dt * vz
            if mode == MODE_WALLS and (znew >= 0.5 * L or znew < -0.5 * L):
                # wall collision within the step: reflect at the midpoint of the step, i.e.
                # x += dt/2 (v + R v); z stays, y moves with the mean of old and new v_y. This
                # keeps the energy budget second order (docs/md.md, walls).
                x, y, z, vy2, vz2, cr, jy, jz = wrap_one(pos[i, 0] + dt * vx, pos[i, 1],
                                                         0.5 * L if znew > 0 else -0.5 * L - 1.0,
                                                         vy, vz, L, delta_new, gammaL, mode)
                y = pos[i, 1] + hdt * (vy + vy2)
                z = z0
                if y >= 0.5 * L or y < -0.5 * L:
                    y -= L * math.floor(y / L + 0.5)
            else:
                x, y, z, vy2, vz2, cr, jy, jz = wrap_one(pos[i, 0] + dt * vx, pos[i, 1] + dt * vy,
                                                         znew, vy, vz, L, delta_new, gammaL, mode)
            if cr > 0:
                ncross += cr
                jump += vy * jy + 0.5 * jy * jy + vz * jz + 0.5 * jz * jz
            pos[i, 0] = x
            pos[i, 1] = y
            pos[i, 2] = z
            vel[i, 0] = vx
            vel[i, 1] = vy2
            vel[i, 2] = vz2
            if predict:
                vpred[i, 0] = vx + hdt * force[i, 0]
                vpred[i, 1] = vy2 + hdt * force[i, 1]
                vpred[i, 2] = vz2 + hdt * force[i, 2]
            dx, dy, dz, _ = minimum_image(x - xref[i, 0], y - xref[i, 1] - uref[i] * tb,
                                          z - xref[i, 2], L, delta_new, mode)
            b = math.sqrt(dx * dx + dy * dy + dz * dz)
            if not b <= 1e300:  # NaN or infinite position: reported as a NaN step
                dstep = math.nan
            b = nrm * b - sk[i]
            if not b <= b1:
                b2 = b1
                b1 = b
            elif b > b2:
                b2 = b
        dacc[c, D_JUMP] = jump
        dacc[c, D_STEP] = dstep
        dacc[c, D_BUILD1] = b1
        dacc[c, D_BUILD2] = b2
        dacc[c, D_CROSS] = ncross


@njit(cache=True)
def kick(vel, force, dt):
    """Second half of a step: v += dt/2 F (m = 1). Serial: a parallel region costs more."""
    hdt = 0.5 * dt
    for i in range(vel.shape[0]):
        vel[i, 0] += hdt * force[i, 0]
        vel[i, 1] += hdt * force[i, 1]
        vel[i, 2] += hdt * force[i, 2]


@njit(cache=True)
def kinetic_tensor(pos, vel, gamma, out):
    """Sum of u_a u_b over particles of the peculiar velocity u = v - gamma-dot z e_y (m = 1),
    and the lab kinetic energy: out = [xx, yy, zz, xy, xz, yz, K_lab]."""
    for s in range(7):
        out[s] = 0.0
    for i in range(pos.shape[0]):
        ux = vel[i, 0]
        uy = vel[i, 1] - gamma * pos[i, 2]
        uz = vel[i, 2]
        out[0] += ux * ux
        out[1] += uy * uy
        out[2] += uz * uz
        out[3] += ux * uy
        out[4] += ux * uz
        out[5] += uy * uz
        out[6] += 0.5 * (vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)


# --------------------------------------------------------------------------------------------
# set-up: overlap removal with a soft repulsion
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def soft_descent_step(pos, nl, cnt, L, mode, diameter, max_move, force):
    """One steepest-descent step of the harmonic soft repulsion (1 - r/d)^2 (overlap removal).
    Moves each particle along its force, capped at max_move; returns the smallest distance."""
    N = pos.shape[0]
    force[:] = 0.0
    rmin2 = 1e300
    d2 = diameter * diameter
    for i in range(N):
        for kk in range(cnt[i]):
            j = nl[i, kk]
            dx, dy, dz, _ = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1],
                                          pos[i, 2] - pos[j, 2], L, 0.0, mode)
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < rmin2:
                rmin2 = r2
            if r2 < d2:
                r = math.sqrt(r2) + 1e-12
                f = (1.0 - r / diameter) / r
                force[i, 0] += f * dx
                force[i, 1] += f * dy
                force[i, 2] += f * dz
                force[j, 0] -= f * dx
                force[j, 1] -= f * dy
                force[j, 2] -= f * dz
    for i in range(N):
        fx, fy, fz = force[i, 0], force[i, 1], force[i, 2]
        f = math.sqrt(fx * fx + fy * fy + fz * fz)
        s = 1.0
        if f > max_move:
            s = max_move / f
        pos[i, 0] += s * fx
        pos[i, 1] += s * fy
        pos[i, 2] += s * fz
        if mode == MODE_WALLS:  # keep inside the walls
            h = 0.5 * L - 1e-9
            if pos[i, 2] > h:
                pos[i, 2] = h
            if pos[i, 2] < -h:
                pos[i, 2] = -h
    return math.sqrt(rmin2)
