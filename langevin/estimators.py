"""Estimators of tracer ensembles: batch means over time x independent tracers, autocorrelation
times, histograms, stationarity evidence (docs/langevin.md, "Estimators").

The kernels accumulate, for each fixed chunk c of n_c independent tracers and each time batch b
of L steps, the sums S[c, b, k] of the observables k. Everything here works on these sums.

* Means: m = sum S / (N L B).
* Standard errors, two estimates, the larger one reported (conservative):
  - across chunks: each chunk's mean over the whole window is an independent sample (tracers are
    independent), whatever the autocorrelation in time;
  - blocking (batch means; Flyvbjerg & Petersen 1989): cells (chunk, block of 2^j batches), at
    the coarsest level that still has >= 8 blocks per chunk.
* Integrated autocorrelation time tau_int (in units of tau) from SE^2 = 2 tau_int sigma^2 / (N T)
  with sigma^2 the one-sample variance and T the averaging time per tracer.
* Stationarity: the mean over the second half of the window minus the first half, per chunk,
  z = mean difference / its standard error across chunks; tail: the fraction of tracers at the
  end above the mid-window quantile of |q| (binomial z). |z| > 5 anywhere means "drifting".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Histogram", "batch_statistics", "drift_evidence", "tail_evidence", "histogram_fit"]

Z_DRIFT = 5.0  # |z| above which a difference is called a drift


@dataclass(frozen=True)
class Histogram:
    """A time- and ensemble-averaged histogram (freud-style names).

    ``bin_counts`` are the summed counts; ``chunk_counts`` the counts of each independent chunk
    of tracers (first axis) and ``chunk_samples`` the samples each chunk offered (in range or
    not), from which :meth:`density_stderr` is computed.
    """

    bin_edges: tuple[np.ndarray, ...]
    bin_counts: np.ndarray
    chunk_counts: np.ndarray = field(repr=False)
    chunk_samples: np.ndarray = field(repr=False)
    chunk_effective: np.ndarray | None = field(default=None, repr=False)

    # ``chunk_effective``: roughly independent samples per chunk (tracers x window / 10 tau),
    # used only to decide which bins are populated enough for a goodness-of-fit test

    @property
    def samples(self) -> int:
        """All samples offered, in range or not."""
        return int(self.chunk_samples.sum())

    @property
    def bin_centers(self) -> tuple[np.ndarray, ...]:
        return tuple(0.5 * (e[1:] + e[:-1]) for e in self.bin_edges)

    @property
    def bin_volumes(self) -> np.ndarray:
        w = [np.diff(e) for e in self.bin_edges]
        if len(w) == 1:
            return w[0]
        return np.multiply.outer(w[0], w[1])

    @property
    def density(self) -> np.ndarray:
        """Probability density (normalised by all samples, in range or not)."""
        return self.bin_counts / (self.samples * self.bin_volumes)

    def density_stderr(self) -> np.ndarray:
        """Standard error of :attr:`density` from the spread between independent chunks."""
        c = self.chunk_counts.astype(float)
        w = self.chunk_samples.astype(float)
        n = c.shape[0]
        if n < 2:
            return np.full(self.bin_counts.shape, np.nan)
        shape = (n,) + (1,) * (c.ndim - 1)
        frac = c / w.reshape(shape)
        m = (c.sum(axis=0) / w.sum())
        var = ((w.reshape(shape) ** 2) * (frac - m) ** 2).sum(axis=0) / w.sum() ** 2 * n / (n - 1)
        return np.sqrt(var) / self.bin_volumes


def _weighted_mean_se(x: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Ratio estimator: mean of x with weights w (1D) and its standard error."""
    W = w.sum()
    m = float((w * x).sum() / W)
    n = x.size
    if n < 2:
        return m, float("nan")
    var = float((w**2 * (x - m) ** 2).sum() / W**2 * n / (n - 1))
    return m, math.sqrt(var)


def batch_statistics(cells: np.ndarray, chunk_sizes: np.ndarray, batch_len: int, dt: float,
                     one_sample_var: float | None = None) -> dict:
    """Mean, standard error and tau_int of one observable from its cell sums ``cells[c, b]``.

    ``cells[c, b]`` = sum over the n_c tracers of chunk c and the L steps of batch b.
    Returns ``{"mean", "stderr", "stderr_chunks", "stderr_blocking", "tau_int", "blocking"}``
    where ``blocking`` lists (block length in tau, stderr) per level.
    """
    cells = np.asarray(cells, dtype=float)
    nc = np.asarray(chunk_sizes, dtype=float)
    C, B = cells.shape
    per_chunk = cells.sum(axis=1) / (nc * B * batch_len)
    mean, se_chunks = _weighted_mean_se(per_chunk, nc)
    levels = []
    nb = B
    cur = cells
    se_block = float("nan")
    while nb >= 1:
        x = cur / (nc[:, None] * batch_len * (B // nb))
        w = np.repeat(nc[:, None], nb, axis=1)
        _, se = _weighted_mean_se(x.ravel(), w.ravel())
        levels.append((float(batch_len * (B // nb) * dt), se))
        if nb >= 8:
            se_block = se
        if nb % 2 or nb == 1:
            break
        cur = cur[:, 0::2] + cur[:, 1::2]
        nb //= 2
    cand = [s for s in (se_chunks, se_block) if math.isfinite(s)]
    se = max(cand) if cand else float("nan")
    tau = float("nan")
    if one_sample_var is not None and one_sample_var > 0 and math.isfinite(se):
        T = B * batch_len * dt
        tau = se**2 * nc.sum() * T / (2.0 * one_sample_var)
    return {"mean": mean, "stderr": se, "stderr_chunks": se_chunks, "stderr_blocking": se_block,
            "tau_int": tau, "blocking": levels}


def drift_evidence(cells: np.ndarray, chunk_sizes: np.ndarray) -> dict:
    """Second half minus first half of the averaging window, per chunk, and its z value."""
    cells = np.asarray(cells, dtype=float)
    nc = np.asarray(chunk_sizes, dtype=float)
    C, B = cells.shape
    if B < 2:
        return {"first_half": float("nan"), "second_half": float("nan"), "z": float("nan")}
    h = B // 2
    first = cells[:, :h].sum(axis=1) / (nc * h)
    second = cells[:, h:2 * h].sum(axis=1) / (nc * h)
    m1 = float((nc * first).sum() / nc.sum())
    m2 = float((nc * second).sum() / nc.sum())
    _, se = _weighted_mean_se(second - first, nc)
    z = (m2 - m1) / se if se > 0 else (0.0 if m2 == m1 else math.inf)
    return {"first_half": m1, "second_half": m2, "z": float(z)}


def tail_evidence(r_mid: np.ndarray, r_end: np.ndarray, probs=(0.99, 0.999)) -> dict:
    """Tail quantiles of |q| at mid-window and at the end; z of the exceedance fraction.

    Under stationarity the fraction of tracers whose final |q| exceeds the mid-window
    p-quantile is 1 - p; the difference is tested with the conservative binomial standard error
    sqrt(2 p (1 - p) / N) (the two snapshots are positively correlated or independent). A
    quantile is tested only when N (1 - p) >= 20.
    """
    N = r_mid.size
    out = {}
    for p in probs:
        qm = float(np.quantile(r_mid, p))
        qe = float(np.quantile(r_end, p))
        tested = N * (1 - p) >= 20
        frac = float(np.mean(r_end > qm))
        z = (frac - (1 - p)) / math.sqrt(2 * p * (1 - p) / N) if tested else float("nan")
        out[f"q{p:g}"] = {"mid": qm, "end": qe, "fraction_above_mid_quantile": frac,
                          "z": float(z), "tested": bool(tested)}
    return out


def _rebin(a: np.ndarray, f: int, axes: tuple[int, ...]) -> np.ndarray:
    """Sum groups of ``f`` adjacent bins along ``axes`` (trailing partial groups dropped)."""
    for ax in axes:
        n = a.shape[ax] // f * f
        a = np.take(a, np.arange(n), axis=ax)
        shape = a.shape[:ax] + (n // f, f) + a.shape[ax + 1:]
        a = a.reshape(shape).sum(axis=ax + 1)
    return a


def histogram_fit(hist: Histogram, expected_density: np.ndarray, max_bins: int | None = None
                  ) -> dict:
    """Goodness of fit of a time- and ensemble-averaged histogram against a density.

    The bins of a time average are correlated (a chunk whose tracers sit high in one bin for a
    while is low elsewhere), so the test is Hotelling's T^2 on the per-chunk bin fractions minus
    the expected probabilities, with the covariance estimated across the C independent chunks:
    (C - p) / (p (C - 1)) T^2 ~ F(p, C - p) for p bins. Bins expecting fewer than 5 roughly
    independent samples per chunk (``chunk_effective``; else all samples) are left out;
    adjacent bins are merged (in every axis, factor 1..16) to get the most usable bins with
    p <= min(max_bins, (C - 1) / 3). Returns the statistic, p, C, the p-value and the largest per-bin |z|.
    """
    from scipy import stats

    C = hist.chunk_counts.shape[0]
    exp = np.asarray(expected_density, dtype=float) * hist.bin_volumes
    counts = hist.chunk_counts.astype(float)
    nd = exp.ndim
    limit = max(1, (C - 1) // 3)
    if max_bins is not None:
        limit = min(limit, max_bins)
    samples = hist.chunk_samples.astype(float)
    eff = samples if hist.chunk_effective is None else hist.chunk_effective.astype(float)
    best = None
    for f in range(1, 17):  # the merge factor with the most usable bins, at most ``limit``
        e = _rebin(exp, f, tuple(range(nd))) if f > 1 else exp
        use = e * eff.min() >= 5
        k = int(use.sum())
        if 0 < k <= limit and (best is None or k > best[0]):
            best = (k, f)
    f = best[1] if best else 16
    e = _rebin(exp, f, tuple(range(nd))) if f > 1 else exp
    c = _rebin(counts, f, tuple(range(1, nd + 1))) if f > 1 else counts
    use = e * eff.min() >= 5
    frac = c.reshape(C, -1)[:, use.ravel()] / samples[:, None]
    d = frac - e.ravel()[use.ravel()][None, :]
    p = d.shape[1]
    dbar = d.mean(axis=0)
    S = np.atleast_2d(np.cov(d, rowvar=False))
    t2 = float(C * dbar @ np.linalg.solve(S, dbar))
    F = (C - p) / (p * (C - 1)) * t2
    zs = dbar / np.sqrt(np.diag(S) / C)
    return {"t2": t2, "bins": p, "chunks": C, "merge": f,
            "p_value": float(stats.f.sf(F, p, C - p)), "max_abs_z": float(np.abs(zs).max())}
