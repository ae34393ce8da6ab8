"""Meshes of the domain: the graded disk (rings around a vertex at q = 0) and the ellipse
mesh, isotropic in q and graded toward q = 0; their dof counts before assembling."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import Delaunay
from skfem import MeshTri

from powdershear import ParameterError, check_real

__all__ = ["disk_mesh", "ellipse_mesh", "mesh_dofs", "triangle_areas"]


def disk_mesh(radius: float, h_max: float = 1.0, h_min: float = 1e-3, grading: float = 0.35,
              kind: str = "graded", refine: int = 0, tail: float = 0.0, s2: float | None = None,
              r0: float = 2.0) -> MeshTri:
    """A triangulation of the disk |q| <= radius with a vertex at q = 0.

    ``kind="graded"``: rings at radii r_0 = 0, r_1 = h_min, r_{k+1} = r_k + h(r_k) (the last
    one moved to ``radius``), each with a multiple of 4 vertices about 2 pi r / h apart (so the
    mesh is mirror symmetric), joined by a Delaunay triangulation. The spacing is
    ``h(r) = min(max(h_min, grading r), h_max) exp(tail max(0, psi(r) - psi(r0)))`` with
    ``psi(r) = r + r^2/(2 s2)``, the slowest radial decay exponent of f: where f is
    exponentially small its absolute error may be exponentially larger, so with ``tail`` =
    1/(order + 1) the elements grow as fast as the accuracy needed there allows.
    ``kind="uniform"``: scikit-fem's ``init_circle`` refined until the edge length is below
    ``h_max`` (``refine`` more times if asked).

    Parameters
    ----------
    radius : float
        Radius of the disk (> 0).
    h_max, h_min : float
        Largest spacing and the spacing at q = 0 (> 0); h_max <= radius/2 when graded.
    grading : float
        Growth of the spacing with r near q = 0 (> 0).
    kind : {"graded", "uniform"}
        The construction.
    refine : int
        Uniform refinements after the construction.
    tail : float
        Growth rate of the spacing where f is exponentially small (0: none).
    s2 : float or None
        Gaussian variance in psi(r) (None: no Gaussian factor, nu = 0).
    r0 : float
        Radius from which the tail growth starts.

    Returns
    -------
    skfem.MeshTri

    Raises
    ------
    ParameterError
        A size out of range, or h_max > radius/2 for the graded mesh.
    """
    R = check_real("radius", radius, 0.0, lo_open=True)
    h_max = check_real("h_max", h_max, 0.0, lo_open=True)
    if kind == "uniform":
        m = MeshTri.init_circle(0)
        m = MeshTri(m.p * R, m.t)
        while _max_edge(m) > h_max:
            m = _refine_circle(m, R)
        for _ in range(refine):
            m = _refine_circle(m, R)
        return m
    h_min = check_real("h_min", h_min, 0.0, lo_open=True)
    grading = check_real("grading", grading, 0.0, lo_open=True)
    if h_max > R / 2:
        raise ParameterError("h_max", h_max, f"<= radius/2 = {R / 2:g}", "mesh too coarse")

    def psi(r):
        return r + (r * r / (2 * s2) if s2 else 0.0)

    def spacing(r):
        h = min(max(h_min, grading * r), h_max)
        if tail > 0:
            h *= math.exp(min(50.0, tail * max(0.0, psi(r) - psi(r0))))
        return min(h, R / 3)

    radii = _ring_radii(R, min(h_min, R / 4), spacing)
    pts = [np.zeros((2, 1))]
    for k, r in enumerate(radii[1:], start=1):
        h = spacing(r)
        n = 4 * max(2, int(math.ceil(2 * math.pi * r / h / 4)))  # mirror symmetric rings
        ang = 2 * math.pi * (np.arange(n) + 0.5 * (k % 2)) / n
        pts.append(np.vstack([r * np.cos(ang), r * np.sin(ang)]))
    p = np.hstack(pts)
    tri = Delaunay(p.T)
    t = tri.simplices.T.copy()
    # drop slivers of zero area that Delaunay may produce on co-circular points
    a = _areas(p, t)
    t = np.ascontiguousarray(t[:, np.abs(a) > 1e-14 * R**2])
    m = MeshTri(np.ascontiguousarray(p), t)
    for _ in range(refine):
        m = _refine_circle(m, R)
    return m


def ellipse_mesh(L: np.ndarray, rx: float, h_max: float = 1.0, h_min: float = 1e-3,
                 grading: float = 0.3, tail: float = 0.0) -> MeshTri:
    """A triangulation of the ellipse |L^-1 q| <= rx that is isotropic in q, graded toward q = 0.

    Vertices: q = 0, circles |q| = r_k with the spacing ``h(r) = min(max(h_min, grading r),
    h_max)`` of :func:`disk_mesh` (each a multiple of 4 vertices, so the mesh is symmetric
    under q -> -q), kept where they are more than 0.6 h inside the ellipse, and the ellipse
    itself sampled at the local spacing; Delaunay triangulation. ``tail`` > 0 thins the
    vertices where the Gaussian weight is small, by ``exp(tail max(0, |x|^2/2 - 2))``,
    x = L^-1 q.

    Measured at (g, nu) = (10, 1), P4 (docs/fem.md): 11.5k dofs give a relative L2 error of
    4.7e-5 where the linear image of the disk mesh (elements ~10 times longer along the
    sheared axis than across) gave 3.5e-3 with 15k dofs: the Gaussian is in the weight, and
    what is left in u varies on the scale of the friction, |q| ~ 1, in every direction.

    Parameters
    ----------
    L : array_like, shape (2, 2)
        The map q = L x (the Cholesky factor of the covariance).
    rx : float
        Radius of the ellipse in x (> 0).
    h_max, h_min, grading, tail : float
        As in :func:`disk_mesh`, spacings in q.

    Returns
    -------
    skfem.MeshTri

    Raises
    ------
    ParameterError
        A size out of range.
    """
    L = np.asarray(L, float)
    Li = np.linalg.inv(L)
    rx = check_real("rx", rx, 0.0, lo_open=True)
    h_max = check_real("h_max", h_max, 0.0, lo_open=True)
    h_min = check_real("h_min", h_min, 0.0, lo_open=True)

    def h_iso(r):
        return np.minimum(np.maximum(h_min, grading * r), h_max)

    def h_at(q):
        h = h_iso(np.sqrt((q**2).sum(0)))
        if tail > 0:
            x2 = ((Li @ q) ** 2).sum(0)
            h = h * np.exp(np.minimum(50.0, tail * np.maximum(0.0, x2 / 2 - 2.0)))
        return h

    # the boundary, at the local spacing (arc length in q over h, integrated in the x angle)
    phi = np.linspace(0.0, 2 * math.pi, 20001)
    qb = L @ (rx * np.vstack([np.cos(phi), np.sin(phi)]))
    s = np.concatenate([[0.0], np.cumsum(np.sqrt((np.diff(qb, axis=1) ** 2).sum(0)) / h_at(qb[:, :-1]))])
    nb = 4 * max(4, int(math.ceil(s[-1] / 4)))
    tb = np.interp(np.arange(nb) * s[-1] / nb, s, phi)
    pts = [np.zeros((2, 1)), L @ (rx * np.vstack([np.cos(tb), np.sin(tb)]))]
    r_end = math.sqrt(float(np.linalg.eigvalsh(L @ L.T).max())) * rx
    r, k = min(h_min, rx / 4), 1
    while r < r_end:
        hr = float(h_iso(r))
        n = 4 * max(2, int(math.ceil(2 * math.pi * r / hr / 4)))
        ang = 2 * math.pi * (np.arange(n) + 0.5 * (k % 2)) / n
        q = r * np.vstack([np.cos(ang), np.sin(ang)])
        xq = Li @ q
        x = np.sqrt((xq**2).sum(0))
        # distance to the boundary ~ (rx - |x|) / |grad_q |x||
        grad = np.sqrt(((Li.T @ xq) ** 2).sum(0)) / np.maximum(x, 1e-300)
        hq = h_at(q)
        keep = (rx - x) / grad > 0.6 * hq
        if tail > 0 and keep.any():  # every (hq/hr)-th vertex of the ring, in angle order
            sel = np.flatnonzero(keep)
            acc = np.floor(np.cumsum(hr / hq[sel]) + 1e-9)
            keep = np.zeros(n, bool)
            keep[sel[np.diff(np.concatenate([[-1.0], acc])) > 0]] = True
        pts.append(q[:, keep])
        r += hr
        k += 1
    p = np.hstack(pts)
    t = Delaunay(p.T).simplices.T.copy()
    a = _areas(p, t)
    t = t[:, np.abs(a) > 1e-14 * rx**2]
    return MeshTri(np.ascontiguousarray(p), np.ascontiguousarray(t))


def _ring_radii(R: float, r1: float, spacing) -> list[float]:
    """0, r1, r1 + h(r1), ... with the last ring moved to R (dropped if closer than 0.3 h)."""
    radii = [0.0, r1]
    while True:
        r = radii[-1]
        step = spacing(r)
        if r + step >= R - 0.3 * step:
            break
        radii.append(r + step)
    radii.append(R)
    return radii


def _areas(p, t):
    x0, x1, x2 = p[:, t[0]], p[:, t[1]], p[:, t[2]]
    return 0.5 * ((x1[0] - x0[0]) * (x2[1] - x0[1]) - (x2[0] - x0[0]) * (x1[1] - x0[1]))


def _max_edge(m: MeshTri) -> float:
    e = m.p[:, m.facets[0]] - m.p[:, m.facets[1]]
    return float(np.sqrt((e**2).sum(0)).max())


def _refine_circle(m: MeshTri, R: float) -> MeshTri:
    """Uniform refinement with the new boundary vertices projected onto the circle."""
    m2 = m.refined()
    b = m2.boundary_nodes()
    p = m2.p.copy()
    r = np.sqrt((p[:, b] ** 2).sum(0))
    p[:, b] *= R / r
    return MeshTri(np.ascontiguousarray(p), np.ascontiguousarray(m2.t))


def triangle_areas(m: MeshTri) -> np.ndarray:
    a, b = m.p[:, m.t[1]] - m.p[:, m.t[0]], m.p[:, m.t[2]] - m.p[:, m.t[0]]
    return 0.5 * np.abs(a[0] * b[1] - a[1] * b[0])


def mesh_dofs(m: MeshTri, p: int) -> int:
    """The dofs of P_p on a mesh, counted before assembling: V + (p - 1) E + (p - 1)(p - 2)/2 T."""
    nv, nt = m.p.shape[1], m.t.shape[1]
    ne = nv + nt - 1  # Euler: V - E + T = 1 on a disk-like domain
    return nv + (p - 1) * ne + (p - 1) * (p - 2) // 2 * nt
