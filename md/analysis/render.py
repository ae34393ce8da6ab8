"""Snapshots of a frame as PNG (matplotlib, Agg): a 3D scatter and the three projections,
coloured by local density, as in the paper's Fig. steady; plus the figure helpers of the
interface analysis (profiles, VDFs and moments against theta)."""

from __future__ import annotations

import io

import numpy as np

from kramers.common import ParameterError, atomic_write_bytes
from md.analysis._common import as_frame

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


def snapshot(frame, path, title: str = "", max_points: int = 20000, seed: int = 0):
    """Write a PNG: 3D scatter (left) and the x-y, y-z, x-z projections, points coloured by the
    smoothed local density of their cell (md.analysis.phases.density_grid)."""
    from md.analysis.phases import density_grid

    f = as_frame(frame)
    plt = _plt()
    L = f.box_length
    rho, _, M, _ = density_grid(f)
    idx = np.floor((f.positions + 0.5 * L) / L * M).astype(int) % M
    c = rho[idx[:, 0], idx[:, 1], idx[:, 2]]
    r = f.positions
    if len(r) > max_points:
        sel = np.random.default_rng(seed).choice(len(r), max_points, replace=False)
        r, c = r[sel], c[sel]
    size = max(0.5, min(8.0, 3e4 / max(len(r), 1)))
    fig = plt.figure(figsize=(11, 3.4))
    ax = fig.add_subplot(1, 4, 1, projection="3d")
    ax.scatter(r[:, 0], r[:, 1], r[:, 2], c=c, s=size * 0.5, cmap="viridis", vmin=0, vmax=1.0,
               depthshade=False, linewidths=0)
    ax.set_xlabel("x")
    ax.set_ylabel("y (flow)")
    ax.set_zlabel("z (gradient)")
    for k, (i, j, name) in enumerate(((0, 1, "x-y"), (1, 2, "y-z"), (0, 2, "x-z"))):
        a = fig.add_subplot(1, 4, k + 2)
        a.scatter(r[:, i], r[:, j], c=c, s=size * 0.3, cmap="viridis", vmin=0, vmax=1.0, linewidths=0)
        a.set_xlim(-L / 2, L / 2)
        a.set_ylim(-L / 2, L / 2)
        a.set_aspect("equal")
        a.set_title(name, fontsize=9)
        a.tick_params(labelsize=7)
    fig.suptitle(title or f"N = {f.N}, L = {L:.3g}, t = {f.time:g}, delta = {f.shear_offset:.3g}",
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def montage(frames, titles, path, max_points: int = 12000, seed: int = 0, ncols: int = 3):
    """Write one PNG with a 3D view of each frame (the layout of the paper's Fig. steady):
    points coloured by the smoothed local density of their cell, box edges drawn, y the flow and
    z the gradient direction."""
    from md.analysis.phases import density_grid

    frames = [as_frame(f) for f in frames]
    if len(titles) != len(frames):
        raise ParameterError("titles", len(titles), f"one title per frame ({len(frames)})")
    plt = _plt()
    nrows = -(-len(frames) // ncols)
    fig = plt.figure(figsize=(3.4 * ncols, 3.4 * nrows))
    rng = np.random.default_rng(seed)
    for k, (f, t) in enumerate(zip(frames, titles, strict=True)):
        L = f.box_length
        rho, _, M, _ = density_grid(f)
        idx = np.floor((f.positions + 0.5 * L) / L * M).astype(int) % M
        c = rho[idx[:, 0], idx[:, 1], idx[:, 2]]
        r = f.positions
        if len(r) > max_points:
            sel = rng.choice(len(r), max_points, replace=False)
            r, c = r[sel], c[sel]
        ax = fig.add_subplot(nrows, ncols, k + 1, projection="3d")
        ax.scatter(r[:, 0], r[:, 1], r[:, 2], c=c, s=0.6, cmap="viridis", vmin=0, vmax=1.0,
                   depthshade=False, linewidths=0)
        h = 0.5 * L
        for a in (-h, h):
            for b in (-h, h):
                ax.plot([-h, h], [a, a], [b, b], "k-", lw=0.4)
                ax.plot([a, a], [-h, h], [b, b], "k-", lw=0.4)
                ax.plot([a, a], [b, b], [-h, h], "k-", lw=0.4)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
        ax.set_xlabel("x", fontsize=7, labelpad=-12)
        ax.set_ylabel("y", fontsize=7, labelpad=-12)
        ax.set_zlabel("z", fontsize=7, labelpad=-12)
        ax.set_title(t, fontsize=8)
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
