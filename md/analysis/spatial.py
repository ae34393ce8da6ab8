"""The spatially resolved interface model against the MD, slab by slab (issue: spatial mixing).

* :func:`interface_profiles` -- n(s), V_y(s), T_yy(s), T_zz(s) in the interface coordinate s
  (distance from the nearer interface, positive into the gas; both interfaces pooled), the
  coordinate of :class:`md.analysis.SlabVDF` with ``reference='interface'``.
* :func:`spatial_prediction` -- tracers of :mod:`langevin.profile` moving through these profiles
  under the closure of :func:`langevin.profile.closure_tables`; per slab the marginals P(u_y),
  P(u_z) and the central Cartesian moments of u = v - vbar_slab (the MD's definition), with
  standard errors from independent groups of tracers.
* :func:`slab_chi2` -- chi^2/dof of a prediction against the MD's slab statistics.
"""

from __future__ import annotations

import math

import numpy as np

from langevin.profile import closure_tables, run_tracers
from md.analysis.fit import vdf_data
from md.analysis.profiles import reference_coordinates
from powdershear import ParameterError

__all__ = ["interface_profiles", "sample_slab_statistics", "spatial_prediction", "slab_chi2",
           "md_slab_statistics"]


def interface_profiles(frames, bin_width: float = 0.25) -> dict:
    """Profiles in the interface coordinate s, pooled over both interfaces and all frames."""
    rows, hs, L = [], [], None
    for f in frames:
        s, _, v, info = reference_coordinates(f, "interface")
        L = info["box_length"]
        hs.append(info["half_thickness"])
        rows.append((s, v))
    h = float(np.mean(hs))
    lo, hi = -h, 0.5 * L - h
    nb = max(int(round((hi - lo) / bin_width)), 4)
    edges = np.linspace(lo, hi, nb + 1)
    S = np.zeros((nb, 6))
    for s, v in rows:
        idx = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, nb - 1)
        S[:, 0] += np.bincount(idx, minlength=nb)
        for j, col in enumerate((v[:, 1], v[:, 2], v[:, 1] ** 2, v[:, 2] ** 2, v[:, 0] ** 2)):
            S[:, 1 + j] += np.bincount(idx, col, minlength=nb)
    c = np.maximum(S[:, 0], 1)
    vy, vz = S[:, 1] / c, S[:, 2] / c
    out = {"s": 0.5 * (edges[1:] + edges[:-1]), "edges": edges, "counts": S[:, 0],
           "density": S[:, 0] / (len(frames) * 2 * L * L * (edges[1] - edges[0])),
           "v_y": vy, "v_z": vz, "T_yy": S[:, 3] / c - vy**2, "T_zz": S[:, 4] / c - vz**2,
           "T_xx": S[:, 5] / c, "half_thickness": h, "box_length": L, "frames": len(frames)}
    return out


def _pairs(nmax):
    return [(n - k, k) for n in range(nmax + 1) for k in range(n + 1)]


def sample_slab_statistics(samples: np.ndarray, slab_edges, hist_edges, groups: int = 16,
                           orders=(2, 3, 4)) -> list[dict]:
    """Per slab: P(u_y), P(u_z) (bin averages over ``hist_edges``) and the central Cartesian
    moments M_(n-k,k) of u = v - vbar_slab (vbar per sample time, as the MD's per frame), with
    errors from ``groups`` independent groups of tracers."""
    samples = np.asarray(samples, float)
    K, N, _ = samples.shape
    slab_edges = np.asarray(slab_edges, float)
    hist_edges = np.asarray(hist_edges, float)
    S, B = len(slab_edges) - 1, len(hist_edges) - 1
    du = hist_edges[1] - hist_edges[0]
    groups = max(2, min(groups, N))
    gid = np.arange(N) % groups
    labels = [(n, k) for n in orders for k in range(n + 1)]
    nmax = 2 * max(orders)
    pairs = _pairs(nmax)
    pidx = {p: i for i, p in enumerate(pairs)}
    cnt = np.zeros((groups, S))
    hist = np.zeros((groups, S, 2, B))
    pw = np.zeros((groups, S, len(pairs)))
    for k in range(K):
        z, vy, vz = samples[k, :, 0], samples[k, :, 1], samples[k, :, 2]
        sl = np.searchsorted(slab_edges, z, side="right") - 1
        ok = (sl >= 0) & (sl < S)
        sl, g = sl[ok], gid[ok]
        uy, uz = vy[ok], vz[ok]
        c = np.bincount(sl, minlength=S).astype(float)
        my = np.bincount(sl, uy, minlength=S) / np.maximum(c, 1)
        mz = np.bincount(sl, uz, minlength=S) / np.maximum(c, 1)
        uy, uz = uy - my[sl], uz - mz[sl]
        flat = g * S + sl
        cnt += np.bincount(flat, minlength=groups * S).reshape(groups, S)
        for a, u in ((0, uy), (1, uz)):
            hb = np.searchsorted(hist_edges, u, side="right") - 1
            h_ok = (hb >= 0) & (hb < B)
            hist[:, :, a, :] += np.bincount((flat[h_ok] * B + hb[h_ok]),
                                            minlength=groups * S * B).reshape(groups, S, B)
        py = [np.ones_like(uy)]
        pz = [np.ones_like(uz)]
        for _ in range(nmax):
            py.append(py[-1] * uy)
            pz.append(pz[-1] * uz)
        for i, (a, b) in enumerate(pairs):
            pw[:, :, i] += np.bincount(flat, py[a] * pz[b], minlength=groups * S).reshape(groups, S)
    out = []
    for j in range(S):
        n_tot = cnt[:, j].sum()
        if n_tot < 2:
            out.append({"samples": 0})
            continue
        pdf = hist[:, j].sum(axis=0) / (n_tot * du)
        with np.errstate(invalid="ignore", divide="ignore"):
            gp = hist[:, j] / (cnt[:, j, None, None] * du)
            gm = pw[:, j] / cnt[:, j, None]
        w = cnt[:, j] / n_tot
        good = cnt[:, j] > 0
        ge = np.sqrt(np.sum(w[good, None, None] ** 2 * (gp[good] - pdf) ** 2, axis=0) * good.sum()
                     / max(good.sum() - 1, 1))
        m = pw[:, j].sum(axis=0) / n_tot
        vec = np.array([m[pidx[(n - k, k)]] for n, k in labels])
        gv = np.array([[gm[i, pidx[(n - k, k)]] for n, k in labels] for i in np.flatnonzero(good)])
        wg = w[good]
        d = gv - vec
        cov = (d * wg[:, None]).T @ (d * wg[:, None]) * good.sum() / max(good.sum() - 1, 1)
        out.append({"samples": int(n_tot), "groups": int(good.sum()), "pdf": pdf, "stderr": ge,
                    "moments": vec, "covariance": cov, "labels": labels})
    return out


def md_slab_statistics(vdf, slabs, orders=(2, 3, 4), min_counts: int = 5) -> list[dict]:
    """The same statistics from a :class:`md.analysis.SlabVDF` for the slab indices ``slabs``."""

    out = []
    for j in slabs:
        d = vdf_data(vdf, j, min_counts)
        try:
            vec, cov, labels = vdf.cartesian_moments(orders, j)
        except ParameterError:
            vec = cov = labels = None
        d.update(moments=vec, covariance=cov, labels=labels, slab=int(j),
                 lo=float(vdf.slab_edges[j]), hi=float(vdf.slab_edges[j + 1]))
        out.append(d)
    return out


def slab_chi2(md: dict, pred: dict) -> dict:
    """chi^2/dof of a slab prediction against the MD: marginals (per used bin, errors of both
    added in quadrature) and the moment tensor of each order (covariances added)."""
    out = {}
    for a, ax in ((0, "y"), (1, "z")):
        d = md[ax]
        u = d["used"]
        pe = pred.get("stderr")
        pv = np.asarray(pred["pdf"][a] if np.ndim(pred["pdf"]) == 2 else pred["pdf"][ax])
        e2 = d["stderr"][u] ** 2 + (0.0 if pe is None else np.asarray(pe[a] if np.ndim(pe) == 2
                                                                          else pe[ax])[u] ** 2)
        r2 = (d["pdf"][u] - pv[u]) ** 2 / e2
        out[f"P(u_{ax})"] = float(np.sum(r2) / max(u.sum(), 1))
    if md.get("moments") is not None and pred.get("moments") is not None:
        labels = md["labels"]
        for n in sorted({n for n, _ in labels}):
            sel = [i for i, (m, _) in enumerate(labels) if m == n]
            r = md["moments"][sel] - np.asarray(pred["moments"])[sel]
            C = md["covariance"][np.ix_(sel, sel)]
            if pred.get("covariance") is not None:
                C = C + np.asarray(pred["covariance"])[np.ix_(sel, sel)]
            try:
                out[f"moments{n}"] = float(r @ np.linalg.solve(C, r)) / len(sel)
            except np.linalg.LinAlgError:
                out[f"moments{n}"] = math.nan
    return out


def spatial_prediction(frames, vdf, slabs, relaxation: float = 5.0, tracers: int = 20000,
                       time_units: float = 40.0, burn_time: float = 10.0, seed: int = 0,
                       profiles: dict | None = None, exponent: float = 1.0,
                       drag_share: float = 0.0) -> dict:
    """Run the spatial model on the MD's own profiles and return its per-slab statistics at the
    bins of ``vdf`` (a SlabVDF with reference 'interface'), with the tables and timings."""

    prof = profiles if profiles is not None else interface_profiles(frames)
    ok = prof["counts"] > 0
    tabs = closure_tables(prof["s"][ok], prof["density"][ok], prof["v_y"][ok], prof["T_yy"][ok],
                          prof["T_zz"][ok], relaxation, exponent=exponent,
                          drag_share=drag_share)
    run = run_tracers(tabs, tracers=tracers, time_units=time_units, burn_time=burn_time, seed=seed)
    edges = vdf.slab_edges
    slab_edges = np.array([edges[j] for j in slabs] + [edges[slabs[-1] + 1]])
    stats = sample_slab_statistics(run["samples"], slab_edges, vdf.bin_edges)
    zs = run["samples"][:, :, 0].ravel()
    dens, _ = np.histogram(zs, bins=prof["edges"])
    return {"slabs": stats, "tables": tabs, "run": {k: v for k, v in run.items() if k != "samples"},
            "tracer_density": dens / max(dens.sum(), 1), "profiles": prof}
