"""Numba kernels of md.analysis. Arrays and scalars only.

``label_components`` is the breadth-first search of md.analysis.phases.components compiled: the
same traversal order (start cells in C order, a FIFO queue, the six face neighbours in the order
+x, -x, +y, -y, +z, -z), the same floating-point arithmetic for the unwrapped cell positions
(Python's ``round`` and ``np.rint`` both round half to even), hence the same components, cell
orders and wrap vectors as the reference implementation, bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                 dtype=np.int64)


@njit(cache=True)
def label_components(mask, s, dirs):
    """Connected components of the boolean grid ``mask`` (nx, ny, nz) with face neighbours,
    periodic in x and y; across the z faces the neighbour of (x, y) is the cell at y - s (above)
    or y + s (below), rounded, the rounding carried in the unwrapped position.

    Returns (order, starts, wraps, wstarts): ``order`` the flat cell indices in BFS order,
    component c owning order[starts[c]:starts[c + 1]]; ``wraps`` (n, 3) the distinct non-zero
    lattice vectors (i, j, k) found on closing a loop, in order of discovery, component c owning
    wraps[wstarts[c]:wstarts[c + 1]].
    """
    nx, ny, nz = mask.shape
    ntot = nx * ny * nz
    seen = np.zeros(ntot, dtype=np.bool_)
    pos = np.zeros((ntot, 3))
    order = np.empty(ntot, dtype=np.int64)
    q = np.empty((ntot, 3), dtype=np.int32)
    starts = np.empty(ntot + 1, dtype=np.int64)
    wcap = 64
    wraps = np.empty((wcap, 3), dtype=np.int64)
    wstarts = np.empty(ntot + 1, dtype=np.int64)
    flat = mask.ravel()
    tail = 0
    nw = 0
    nc = 0
    for start in range(ntot):
        if not flat[start] or seen[start]:
            continue
        starts[nc] = tail
        wstarts[nc] = nw
        nc += 1
        seen[start] = True
        ix0 = start // (ny * nz)
        iy0 = (start // nz) % ny
        iz0 = start % nz
        pos[start, 0] = ix0
        pos[start, 1] = iy0
        pos[start, 2] = iz0
        head = tail
        order[tail] = start
        q[tail, 0] = ix0
        q[tail, 1] = iy0
        q[tail, 2] = iz0
        tail += 1
        while head < tail:
            c = order[head]
            ix = np.int64(q[head, 0])
            iy = np.int64(q[head, 1])
            iz = np.int64(q[head, 2])
            head += 1
            ux = pos[c, 0]
            uy = pos[c, 1]
            uz = pos[c, 2]
            for d in range(6):
                dx = dirs[d, 0]
                dy = dirs[d, 1]
                dz = dirs[d, 2]
                jx = ix + dx
                jy = iy + dy
                jz = iz + dz
                extra_y = 0.0
                if jz == nz or jz == -1:
                    sign = 1 if jz == nz else -1
                    jz = 0 if jz == nz else nz - 1
                    t = iy - sign * s
                    jy = int(np.rint(t))
                    extra_y = jy - t
                    jy = jy % ny
                # face steps leave the range by at most one cell: wrap without a division
                if jx == nx:
                    jx = 0
                elif jx == -1:
                    jx = nx - 1
                if jy == ny:
                    jy = 0
                elif jy == -1:
                    jy = ny - 1
                j = (jx * ny + jy) * nz + jz
                if not flat[j]:
                    continue
                wx = (ux + dx) + 0.0
                wy = (uy + dy) + extra_y
                wz = (uz + dz) + 0.0
                if not seen[j]:
                    seen[j] = True
                    pos[j, 0] = wx
                    pos[j, 1] = wy
                    pos[j, 2] = wz
                    order[tail] = j
                    q[tail, 0] = jx
                    q[tail, 1] = jy
                    q[tail, 2] = jz
                    tail += 1
                else:
                    ex = wx - pos[j, 0]
                    ey = wy - pos[j, 1]
                    ez = wz - pos[j, 2]
                    # |e| < n/2 rounds to 0 exactly (e / n <= 0.5, half to even): skip the divisions
                    if abs(ex) < 0.5 * nx and abs(ey) < 0.5 * ny and abs(ez) < 0.5 * nz:
                        continue
                    k = int(np.rint(ez / nz))
                    jj = int(np.rint((ey - k * s) / ny))
                    i = int(np.rint(ex / nx))
                    if i == 0 and jj == 0 and k == 0:
                        continue
                    new = True
                    for m in range(wstarts[nc - 1], nw):
                        if wraps[m, 0] == i and wraps[m, 1] == jj and wraps[m, 2] == k:
                            new = False
                            break
                    if new:
                        if nw == wcap:
                            wcap *= 2
                            grown = np.empty((wcap, 3), dtype=np.int64)
                            grown[:nw] = wraps[:nw]
                            wraps = grown
                        wraps[nw, 0] = i
                        wraps[nw, 1] = jj
                        wraps[nw, 2] = k
                        nw += 1
    starts[nc] = tail
    wstarts[nc] = nw
    return order[:tail], starts[:nc + 1].copy(), wraps[:nw].copy(), wstarts[:nc + 1].copy()


@njit(cache=True)
def cell_counts(positions, L, M):
    """Particles per cell of an M^3 grid over [-L/2, L/2)^3, cell floor((r + L/2) / L * M) mod M
    (the arithmetic of the NumPy expression, so the same cell for every particle)."""
    out = np.zeros((M, M, M))
    half = 0.5 * L
    for n in range(positions.shape[0]):
        ix = int(np.floor((positions[n, 0] + half) / L * M)) % M
        iy = int(np.floor((positions[n, 1] + half) / L * M)) % M
        iz = int(np.floor((positions[n, 2] + half) / L * M)) % M
        out[ix, iy, iz] += 1.0
    return out
