"""Covariance of averages over correlated frames and independent runs, and chi^2 that uses it.

Histogram bins of one frame are correlated (a fixed number of particles), and so are frames in
time. The covariance of a pooled mean is therefore taken from **blocks**: each run's steady
window is cut into contiguous blocks of frames, each block gives one estimate (its mean), and the
blocks of all runs are the samples. With B blocks of p quantities,

    C_mean = S / B,   S = the sample covariance of the B block estimates,

valid when blocks are longer than the correlation time. With p comparable to or larger than B,
S is singular; the estimate is shrunk toward its diagonal (Schaefer and Strimmer's target "D":
the correlations are multiplied by 1 - lambda, lambda estimated from the data and clipped to
[0, 1]). Every result states B and lambda.

Blocks of one run share that run's state; when independent runs reach slightly different steady
states, S / B misses the variance between runs. :func:`between_runs` estimates it per quantity
(DerSimonian and Laird's tau^2 from the run means and their own block errors: zero when the runs
scatter no more than their errors say) and the variance it adds to the pooled mean,
tau^2 sum_r f_r^2 with f_r the run's share of the samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from powdershear import ParameterError

__all__ = ["BlockCovariance", "block_covariance", "BetweenRuns", "between_runs", "runs_of", "chi2",
           "blocks_of_runs"]


@dataclass
class BlockCovariance:
    """Mean of the block estimates, the covariance of that mean, the number of blocks and the
    shrinkage intensity used."""

    mean: np.ndarray
    cov: np.ndarray
    blocks: int
    shrinkage: float
    between: BetweenRuns | None = None

    @property
    def stderr(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))

    def to_dict(self) -> dict:
        d = {"blocks": self.blocks, "shrinkage": self.shrinkage}
        if self.between is not None:
            d["between_runs"] = self.between.to_dict()
        return d


@dataclass
class BetweenRuns:
    """The variance between runs per quantity: ``tau2``, the variance ``added`` to the pooled
    mean, Cochran's ``q`` (chi^2 of the run means about their weighted mean, ``runs`` - 1 dof)."""

    tau2: np.ndarray
    added: np.ndarray
    q: np.ndarray
    runs: int

    def to_dict(self) -> dict:
        return {"runs": self.runs, "tau2": self.tau2.tolist(), "added": self.added.tolist(),
                "q": self.q.tolist()}


def runs_of(labels, min_runs: int = 2, min_blocks: int = 2) -> list | None:
    """The run of each block label when every label is a ``(run, k)`` pair and there are at
    least ``min_runs`` runs of at least ``min_blocks`` blocks each (what :func:`between_runs`
    needs by default), else None."""
    labels = list(labels)
    if not labels or not all(isinstance(b, tuple) and len(b) == 2 for b in labels):
        return None
    runs = [b[0] for b in labels]
    counts = {r: runs.count(r) for r in runs}
    if len(counts) < min_runs or min(counts.values()) < min_blocks:
        return None
    return runs


def between_runs(estimates, weights, runs) -> BetweenRuns:
    """The DerSimonian-Laird variance between runs (module docstring).

    Parameters
    ----------
    estimates : array (B, p)
        One row per block.
    weights : array (B,)
        The samples behind each block (a run's mean is the sample-weighted mean of its blocks,
        and f_r its share of all samples).
    runs : sequence (B,)
        The run of each block; every run needs >= 2 blocks, and there must be >= 2 runs.

    Returns
    -------
    BetweenRuns
    """
    X = np.asarray(estimates, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    w = np.asarray(weights, dtype=float)
    ids = list(dict.fromkeys(list(runs)))
    r = np.array([ids.index(x) for x in runs])
    if len(ids) < 2 or len(w) != len(X) or len(r) != len(X):
        raise ParameterError("runs", len(ids), ">= 2 runs with one weight and one run per block")
    R, p = len(ids), X.shape[1]
    m, e2, N = np.empty((R, p)), np.empty((R, p)), np.empty(R)
    for i in range(R):
        sel = r == i
        if sel.sum() < 2:
            raise ParameterError("runs", ids[i], "runs of >= 2 blocks each")
        N[i] = w[sel].sum()
        m[i] = (w[sel, None] * X[sel]).sum(axis=0) / N[i]
        e2[i] = X[sel].var(axis=0, ddof=1) / sel.sum()
    f = N / N.sum()
    tau2, q = np.zeros(p), np.zeros(p)
    for j in range(p):
        if not np.all(e2[:, j] > 0):
            continue
        wr = 1.0 / e2[:, j]
        mw = (wr * m[:, j]).sum() / wr.sum()
        q[j] = (wr * (m[:, j] - mw) ** 2).sum()
        den = wr.sum() - (wr**2).sum() / wr.sum()
        tau2[j] = max(0.0, (q[j] - (R - 1)) / den)
    return BetweenRuns(tau2, tau2 * float((f**2).sum()), q, R)


def block_covariance(estimates, shrink: bool = True) -> BlockCovariance:
    """The covariance of the mean of ``estimates`` (B x p: one row per block), shrunk toward its
    diagonal (module docstring).

    Parameters
    ----------
    estimates : array (B, p)
        One row per block (B >= 2). Columns without scatter keep zero variance.
    shrink : bool
        Shrink the correlations toward 0 (Schaefer-Strimmer); False gives S / B.

    Returns
    -------
    BlockCovariance
        ``mean``, ``cov`` (of the mean), ``blocks``, ``shrinkage``.

    Raises
    ------
    ParameterError
        With fewer than 2 blocks or non-finite estimates.

    Examples
    --------
    >>> import numpy as np
    >>> bc = block_covariance(np.random.default_rng(0).normal(size=(400, 3)))
    >>> bc.blocks, [round(float(e) * 20, 1) for e in bc.stderr]
    (400, [1.0, 1.0, 1.0])
    """
    X = np.asarray(estimates, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    B, p = X.shape
    if B < 2:
        raise ParameterError("blocks", B, ">= 2 block estimates")
    if not np.all(np.isfinite(X)):
        raise ParameterError("estimates", "non-finite values", "finite block estimates")
    mean = X.mean(axis=0)
    D = X - mean
    S = D.T @ D / (B - 1)
    lam = 0.0
    if shrink and p > 1:
        sd = np.sqrt(np.diag(S))
        ok = sd > 0
        Z = np.zeros_like(D)
        Z[:, ok] = D[:, ok] / sd[ok]
        # the correlation matrix and the variance of each of its entries (Schaefer-Strimmer)
        # (B x p x p products are never formed: sums of z_i z_j and of z_i^2 z_j^2 suffice)
        Wm = Z.T @ Z / B
        W2 = (Z * Z).T @ (Z * Z) / B
        R = Wm * B / (B - 1)
        varR = (W2 - Wm * Wm) * B * B / (B - 1) ** 3
        off = ~np.eye(p, dtype=bool) & np.outer(ok, ok)
        num = float(varR[off].sum())
        den = float((R[off] ** 2).sum())
        lam = 1.0 if den <= 0 else min(max(num / den, 0.0), 1.0)
        Rs = R * (1.0 - lam)
        np.fill_diagonal(Rs, 1.0)
        S = Rs * np.outer(sd, sd)
    return BlockCovariance(mean, S / B, B, float(lam))


def blocks_of_runs(per_run: Sequence[np.ndarray], blocks_per_run: int) -> np.ndarray:
    """Block estimates from each run's per-frame values (frames x p, in time order): each run's
    frames are cut into ``blocks_per_run`` contiguous blocks (as equal as the count allows) and
    each block is averaged. Returns (runs * blocks_per_run) x p."""
    out = []
    for v in per_run:
        v = np.asarray(v, dtype=float)
        if v.ndim == 1:
            v = v[:, None]
        if v.shape[0] < blocks_per_run:
            raise ParameterError("blocks_per_run", blocks_per_run,
                                 f"<= the frames of each run ({v.shape[0]})")
        edges = np.linspace(0, v.shape[0], blocks_per_run + 1).astype(int)
        out.extend(v[a:b].mean(axis=0) for a, b in zip(edges[:-1], edges[1:], strict=True))
    return np.array(out)


def chi2(measured, predicted, cov, use=None) -> tuple[float, int]:
    """(chi^2, number of points) of a prediction against a measurement with covariance ``cov``,
    on the points ``use`` (boolean mask; default all finite). Returns (nan, n) with fewer than
    two points."""
    m, p = np.asarray(measured, float), np.asarray(predicted, float)
    C = np.asarray(cov, float)
    ok = np.isfinite(m) & np.isfinite(p) & (np.diag(C) > 0)
    if use is not None:
        ok &= np.asarray(use, bool)
    n = int(ok.sum())
    if n < 2:
        return math.nan, n
    r = (m - p)[ok]
    Cs = C[np.ix_(ok, ok)]
    try:
        L = np.linalg.cholesky(Cs)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(Cs)
        w = np.maximum(w, w.max() * 1e-12)
        return float(r @ (V @ ((V.T @ r) / w))), n
    y = np.linalg.solve(L, r)
    return float(y @ y), n
