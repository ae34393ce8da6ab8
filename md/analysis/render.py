"""Snapshots of a frame as PNG (matplotlib, Agg): a 3D scatter and the three projections,
coloured by local density, as in the paper's Fig. steady; plus the figure helpers of the
interface analysis (profiles, VDFs and moments against theta)."""

from __future__ import annotations

import io

import numpy as np

from md.analysis._common import as_frame
from md.analysis.phases import density_grid, otsu_threshold
from powdershear import ParameterError, atomic_write_bytes

__all__ = ["snapshot", "plot_interface"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _plt().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def minority_center(frame) -> np.ndarray:
    """Centre (circular mean per axis) of the minority phase of the density grid: the cluster in
    a dilute box, the vacancy in a dense one (Otsu split, md.analysis.phases)."""
    f = as_frame(frame)
    rho, _, M, _ = density_grid(f)
    return _minority_center(rho, M, f.box_length)


def _minority_center(rho, M, L):
    dense = rho > otsu_threshold(rho)
    mask = dense if dense.mean() <= 0.5 else ~dense
    if not mask.any():
        return np.zeros(3)
    ang = (np.argwhere(mask) + 0.5) / M * 2.0 * np.pi
    c = np.arctan2(np.sin(ang).mean(axis=0), np.cos(ang).mean(axis=0))
    return (c / (2.0 * np.pi) % 1.0) * L - 0.5 * L


def snapshot(frame, path, title: str = "", max_points: int = 20000, seed: int = 0,
             slab: float | None = 1.0 / 3.0):
    """Write a PNG: 3D scatter (left) and the x-y, y-z, x-z views, points coloured by the
    smoothed local density of their cell (md.analysis.phases.density_grid). With ``slab`` (a
    fraction of L) each 2D view shows only the slab of that thickness through the centre of the
    minority phase (:func:`minority_center`), so that a hole inside a dense box shows; ``None``
    projects the whole box."""
    f = as_frame(frame)
    plt = _plt()
    L = f.box_length
    # with a slab, the views are centred on the minority phase (wrapped the Lees-Edwards way)
    r, c, centre = _points(f, max_points, np.random.default_rng(seed), slab is not None)
    size = max(0.5, min(8.0, 3e4 / max(len(r), 1)))
    fig = plt.figure(figsize=(11, 3.4))
    ax = fig.add_subplot(1, 4, 1, projection="3d")
    ax.scatter(r[:, 0], r[:, 1], r[:, 2], c=c, s=size * 0.5, cmap="viridis", vmin=0, vmax=1.0,
               depthshade=False, linewidths=0)
    ax.set_xlabel("x")
    ax.set_ylabel("y (flow)")
    ax.set_zlabel("z (gradient)")
    names = "xyz"
    for k, (i, j) in enumerate(((0, 1), (1, 2), (0, 2))):
        a = fig.add_subplot(1, 4, k + 2)
        name = f"{names[i]}-{names[j]}"
        keep = slice(None)
        if centre is not None:
            n = 3 - i - j
            keep = np.abs(r[:, n]) < 0.5 * slab * L
            name += f", slab |{names[n]}| < {0.5 * slab * L:.1f}"
        a.scatter(r[keep, i], r[keep, j], c=c[keep], s=size * 0.3, cmap="viridis", vmin=0, vmax=1.0,
                  linewidths=0)
        a.set_xlim(-L / 2, L / 2)
        a.set_ylim(-L / 2, L / 2)
        a.set_aspect("equal")
        a.set_title(name, fontsize=8)
        a.tick_params(labelsize=7)
    sub = "" if centre is None else (" (coordinates from the centre of the minority phase, "
                                     f"({centre[0]:.1f}, {centre[1]:.1f}, {centre[2]:.1f}))")
    fig.suptitle((title or f"N = {f.N}, L = {L:.3g}, t = {f.time:g}, "
                  f"delta = {f.shear_offset:.3g}") + sub, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _points(f, max_points, rng, centred: bool = True):
    """(positions, the smoothed local density of each particle's cell, centre) from one density
    grid; with ``centred`` the positions are taken from the centre of the minority phase
    (Lees-Edwards wrap), else centre is None; subsampled to ``max_points``."""
    L = f.box_length
    rho, _, M, _ = density_grid(f)
    idx = np.floor((f.positions + 0.5 * L) / L * M).astype(int) % M
    c = rho[idx[:, 0], idx[:, 1], idx[:, 2]]
    r, centre = f.positions, None
    if centred:
        centre = _minority_center(rho, M, L)
        r = r - centre
        kz = np.round(r[:, 2] / L)
        r[:, 2] -= kz * L
        r[:, 1] -= kz * f.shear_offset
        r[:, :2] -= L * np.round(r[:, :2] / L)
    if len(r) > max_points:
        sel = rng.choice(len(r), max_points, replace=False)
        r, c = r[sel], c[sel]
    return r, c, centre


def montage(frames, titles, path, max_points: int = 12000, seed: int = 0, ncols: int = 3,
            slab: float = 1.0 / 3.0):
    """Write one PNG with two views of each frame (the paper's Fig. steady): a 3D view and the
    x-z slab of thickness ``slab`` L through the centre of the minority phase, which shows
    plates as bands, cylinders along y and droplets as disks and the holes of the inverse
    patterns. Points are coloured by the smoothed local density of their cell; y is the flow and
    z the gradient direction."""
    frames = [as_frame(f) for f in frames]
    if len(titles) != len(frames):
        raise ParameterError("titles", len(titles), f"one title per frame ({len(frames)})")
    plt = _plt()
    nrows = -(-len(frames) // ncols)
    fig = plt.figure(figsize=(5.2 * ncols, 2.8 * nrows))
    rng = np.random.default_rng(seed)
    for k, (f, t) in enumerate(zip(frames, titles, strict=True)):
        L = f.box_length
        h = 0.5 * L
        r, c, _ = _points(f, max_points, rng)
        ax = fig.add_subplot(nrows, 2 * ncols, 2 * k + 1, projection="3d")
        ax.scatter(r[:, 0], r[:, 1], r[:, 2], c=c, s=0.5, cmap="viridis", vmin=0, vmax=1.0,
                   depthshade=False, linewidths=0)
        for a in (-h, h):
            for b in (-h, h):
                ax.plot([-h, h], [a, a], [b, b], "k-", lw=0.4)
                ax.plot([a, a], [-h, h], [b, b], "k-", lw=0.4)
                ax.plot([a, a], [b, b], [-h, h], "k-", lw=0.4)
        for setter in (ax.set_xticks, ax.set_yticks, ax.set_zticks):
            setter([])
        ax.set_xlabel("x", fontsize=7, labelpad=-12)
        ax.set_ylabel("y", fontsize=7, labelpad=-12)
        ax.set_zlabel("z", fontsize=7, labelpad=-12)
        ax.set_title(t, fontsize=7)
        a2 = fig.add_subplot(nrows, 2 * ncols, 2 * k + 2)
        keep = np.abs(r[:, 1]) < 0.5 * slab * L
        a2.scatter(r[keep, 0], r[keep, 2], c=c[keep], s=0.8, cmap="viridis", vmin=0, vmax=1.0,
                   linewidths=0)
        a2.set_xlim(-h, h)
        a2.set_ylim(-h, h)
        a2.set_aspect("equal")
        a2.set_title(f"x-z slab |y| < {0.5 * slab * L:.1f}", fontsize=7)
        a2.tick_params(labelsize=6)
    fig.tight_layout()
    return _save(fig, path)


def plot_interface(path, profiles=None, moments=None, fit=None, vdf_pred=None, paper=None):
    """A summary figure of the interface analysis: n(z), v_y(z), T(z) (Fig. profile); moments
    against theta with the fitted model (Fig. moment); measured and predicted P(u_y), P(u_z)
    (Fig. prob)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(12, 7))
    if profiles is not None:
        z = profiles.bin_centers
        a = axes[0, 0]
        a.errorbar(z, profiles.density, profiles.density_stderr, fmt=".", ms=3, label="n(z)")
        a.errorbar(z, profiles.velocity[:, 1], profiles.velocity_stderr[:, 1], fmt=".", ms=3,
                   label="v_y(z)")
        a.errorbar(z, profiles.temperature, profiles.temperature_stderr, fmt=".", ms=3, label="T(z)")
        a.set_xlabel("z - z_c")
        a.legend(fontsize=7)
    if moments is not None:
        th = moments.thetas
        for n in (2, 3, 4):
            a = axes[0, 1] if n == 2 else axes[0, 2] if n == 3 else axes[1, 0]
            for ax, mk in (("y", "o"), ("z", "^")):
                key = f"{ax}{n}"
                a.errorbar(th, moments.moments[key], moments.stderr[key], fmt=mk, ms=3,
                           label=f"MD <u_{ax}'^{n}>")
                if fit is not None:
                    a.plot(th, fit.rotated(n, th, ax), "-" if ax == "y" else "--", label=f"fit {ax}'")
                if paper is not None:
                    a.plot(th, paper.rotated(n, th, ax), ":", lw=1, label=f"paper {ax}'")
            a.set_xlabel("theta")
            a.legend(fontsize=6)
    if vdf_pred is not None:
        for a, ax in ((axes[1, 1], "y"), (axes[1, 2], "z")):
            u = vdf_pred["u"]
            if "measured" in vdf_pred:
                m = vdf_pred["measured"][ax]
                a.errorbar(u, m["pdf"], m["stderr"], fmt="x", ms=3, label="MD")
            a.plot(u, vdf_pred["analytic"][ax], "-", label="analytic")
            if "fem" in vdf_pred:
                a.plot(u, vdf_pred["fem"][ax], "--", label="FEM")
            a.set_yscale("log")
            a.set_ylim(1e-5, None)
            a.set_xlabel(f"u_{ax}")
            a.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)
