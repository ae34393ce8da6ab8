"""Point location on a triangulation: which triangle holds each point."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["TriFinder"]


class TriFinder:
    """The triangle of a triangulation (p, t) that contains each point, -1 outside: candidates
    are the triangles with the nearest centroids (a k-d tree), tested by barycentric
    coordinates; the few points that none of them contains are tested against every triangle
    whose bounding box holds them. Same answers as matplotlib's trifinder (tested), without
    importing matplotlib, which costs more than a small solve."""

    def __init__(self, p: np.ndarray, t: np.ndarray):
        self.p, self.t = p, t
        x0, x1, x2 = p[:, t[0]], p[:, t[1]], p[:, t[2]]
        a00, a10, a01, a11 = x1[0] - x0[0], x1[1] - x0[1], x2[0] - x0[0], x2[1] - x0[1]
        det = a00 * a11 - a01 * a10
        # per triangle: x0 and the inverse of [x1 - x0, x2 - x0] (x -> reference coordinates)
        self.aff = np.ascontiguousarray(np.array([x0[0], x0[1], a11 / det, -a01 / det,
                                                  -a10 / det, a00 / det]).T)  # (e, 6)
        self.lo = np.minimum(np.minimum(x0, x1), x2)
        self.hi = np.maximum(np.maximum(x0, x1), x2)
        self.tree = cKDTree(((x0 + x1 + x2) / 3).T)
        self.eps = 1e-12

    def _inside(self, pts, cand):
        """Which candidate triangles cand (n, k) contain the points pts (2, n)."""
        a = self.aff[cand]  # (n, k, 6): one gather
        dx = pts[0][:, None] - a[..., 0]
        dy = pts[1][:, None] - a[..., 1]
        X = a[..., 2] * dx + a[..., 3] * dy
        Y = a[..., 4] * dx + a[..., 5] * dy
        e = self.eps
        return (X >= -e) & (Y >= -e) & (X + Y <= 1 + e)

    def __call__(self, x, y) -> np.ndarray:
        pts = np.vstack([np.ravel(x), np.ravel(y)]).astype(float)
        n, ne = pts.shape[1], self.t.shape[1]
        out = np.full(n, -1, dtype=np.int64)
        todo = np.arange(n)
        for k in (4, 40):
            if todo.size == 0:
                break
            k = min(k, ne)
            cand = self.tree.query(pts[:, todo].T, k)[1].reshape(todo.size, k)
            ins = self._inside(pts[:, todo], cand)
            hit = ins.any(1)
            out[todo[hit]] = cand[hit, ins[hit].argmax(1)]
            todo = todo[~hit]
        chunk = max(1, 2**19 // ne)  # the rest (near strong grading, or outside the polygon)
        for c in range(0, todo.size, chunk):
            idx = todo[c:c + chunk]
            px, py = pts[0, idx][:, None], pts[1, idx][:, None]
            ip, ie = np.nonzero((self.lo[0] <= px) & (px <= self.hi[0]) & (self.lo[1] <= py)
                                & (py <= self.hi[1]))
            ins = self._inside(pts[:, idx[ip]], ie[:, None])[:, 0]
            ip, ie = ip[ins], ie[ins]
            first = np.unique(ip, return_index=True)[1]  # np.nonzero is row-major: lowest e
            out[idx[ip[first]]] = ie[first]
        return out.reshape(np.shape(x))
