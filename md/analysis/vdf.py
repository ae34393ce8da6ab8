"""Binwise velocity distributions and rotated-frame moments (paper Sec. III B, Figs. binwise,
VDF_interface, moment).

* :class:`SlabVDF` -- slabs of width Delta z = sigma spanning L in x and y (Fig. binwise);
  P(u_x), P(u_y), P(u_z) of the fluctuation velocity u = v - vbar_slab around the slab's mean
  velocity (per frame), as histograms with the freud vocabulary ``bin_edges``, ``bin_centers``,
  ``bin_counts``, and normalised ``pdf`` with standard errors.
* :class:`RotatedMoments` -- for one slab: <u_y'^n>(theta) and <u_z'^n>(theta), n = 2, 3, 4, in
  the frame (y', z') rotated counterclockwise by theta in the y-z plane::

      u_y' =  u_y cos(theta) + u_z sin(theta),   u_z' = -u_y sin(theta) + u_z cos(theta)

  They are exact linear combinations of the Cartesian moments M_ab = <u_y^a u_z^b>, a + b = n,
  which are what is accumulated (power sums up to order 2 n_max, so the i.i.d. variances and
  covariances of every moment are available). The covariance of the Cartesian moments is the
  i.i.d. one, each variance inflated by its statistical inefficiency (block variance over the
  i.i.d. variance, when there are >= 4 blocks of frames), or with labelled blocks the block
  covariance, plus the variance between runs when the labels are (run, k) pairs
  (md.analysis.covariance.between_runs); rotated moments and the model fit (md.analysis.fit)
  propagate it exactly.

Both classes take frames (md.core.frame.Frame, or anything with ``.frame()``) or Langevin samples:
an array of momenta of shape (N, 2) = (p_y, p_z) or (N, 3); samples form a single slab, each
``compute`` call one block. ``center=False`` keeps raw moments (about u = 0) instead of
fluctuations about the sample mean (use it to compare raw moments of a model density).
"""

from __future__ import annotations

import math

import numpy as np

from kramers.observables import moment_key
from md.analysis._common import (
    Compute,
    check_width,
    n_blocks_for,
    ratio_blocks,
)
from md.analysis._slabs import SlabAxes, remove_slab_means, slab_samples, tile_edges
from md.analysis.covariance import BlockCovariance, between_runs, block_covariance, runs_of
from md.analysis.profiles import REFERENCES
from powdershear import ParameterError, check_choice, check_int

__all__ = ["SlabVDF", "RotatedMoments", "rotation_weights", "moment_key"]


def _pairs(order: int) -> list[tuple[int, int]]:
    return [(a, s - a) for s in range(order + 1) for a in range(s, -1, -1)]


def rotation_weights(n: int, theta, axis: str = "y") -> np.ndarray:
    """w[..., k] with <u_axis'^n>(theta) = sum_k w_k M_(n-k, k), M_ab = <u_y^a u_z^b>."""
    th = np.asarray(theta, dtype=float)[..., None]
    k = np.arange(n + 1)
    binom = np.array([math.comb(n, j) for j in k], dtype=float)
    c, s = np.cos(th), np.sin(th)
    if axis == "y":
        return binom * c ** (n - k) * s**k
    return binom * (-s) ** (n - k) * c**k


def _block_stderr(est: np.ndarray) -> np.ndarray:
    """Standard error of the mean of block estimates (axis 0); NaN where fewer than two blocks
    have samples (an empty slab or bin in most blocks), without numpy's warning."""
    n = np.sum(np.isfinite(est), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.nansum(est, axis=0) / n
        v = np.nansum((est - m) ** 2, axis=0) / (n - 1)
        return np.where(n >= 2, np.sqrt(v / est.shape[0]), np.nan)


class _SlabAccumulator(SlabAxes, Compute):
    def __init__(self, reference="cluster", comoving=True, center=True, mass=1.0, bins=80,
                 range=(-6.0, 6.0), order=8, n_blocks=None, min_blocks=4):
        super().__init__()
        self.reference = check_choice("reference", reference, REFERENCES)
        self.comoving = bool(comoving)
        self.center = bool(center)
        self.mass = check_width("mass", mass)
        self.bins = check_int("bins", bins, 2, 10000)
        lo, hi = (float(x) for x in range)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ParameterError("range", range, "(lo, hi) with lo < hi")
        self.range = (lo, hi)
        self.order = check_int("order", order, 2, 12)
        self.n_blocks = n_blocks
        self.min_blocks = min_blocks
        self._pairs = _pairs(self.order)
        self._pair_index = {p: i for i, p in enumerate(self._pairs)}
        self._hedges = np.linspace(lo, hi, self.bins + 1)
        self._reset()

    def _reset(self):
        self._edges = None
        self._samples_mode = None
        self._rows = []  # per frame: counts (S,), pair sums (S, P), ux sums (S, K), hist (S, 3, B)
        self._infos = []
        self._labels = []  # per frame: the block it belongs to (None: contiguous blocks)

    def _slab_edges(self, L: float) -> np.ndarray:  # pragma: no cover - overridden
        raise NotImplementedError

    def compute(self, system, reset: bool = False, block=None):
        """Add one frame (or one set of samples). ``block`` labels the block of frames it belongs
        to (e.g. ``(seed, k)``): when every frame has a label and there are >= 2 blocks, errors
        and covariances come from these blocks (md.analysis.covariance), not from contiguous
        blocks of the frame sequence."""
        if reset:
            self.reset()
        idx, u, counts, info = slab_samples(self, system)
        S = len(self._edges) - 1
        if self.center:
            u = remove_slab_means(idx, u, counts)
        uy, uz = u[:, 1], u[:, 2]
        pair = np.zeros((S, len(self._pairs)))
        py = [np.ones_like(uy)]
        pz = [np.ones_like(uz)]
        for _ in range(self.order):
            py.append(py[-1] * uy)
            pz.append(pz[-1] * uz)
        for i, (a, b) in enumerate(self._pairs):
            pair[:, i] = np.bincount(idx, py[a] * pz[b], minlength=S)
        ux = u[:, 0]
        uxs = np.zeros((S, self.order + 1))
        if np.all(np.isfinite(ux)):
            p = np.ones_like(ux)
            for k in range(self.order + 1):
                uxs[:, k] = np.bincount(idx, p, minlength=S)
                p = p * ux
        else:
            uxs[:] = np.nan
        hist = np.zeros((S, 3, self.bins))
        hb = np.searchsorted(self._hedges, u, side="right") - 1
        for a in range(3):
            ok = (hb[:, a] >= 0) & (hb[:, a] < self.bins) & np.isfinite(u[:, a])
            flat = idx[ok] * self.bins + hb[ok, a]
            hist[:, a, :] = np.bincount(flat, minlength=S * self.bins).reshape(S, self.bins)
        self._rows.append((counts, pair, uxs, hist))
        self._infos.append(info)
        self._labels.append(block)
        self._frames += 1
        return self

    # ---- slabs and histograms -------------------------------------------------------------
    @property
    def slab_counts(self) -> np.ndarray:
        """Number of particle samples in each slab, summed over frames."""
        self._need()
        return np.sum([r[0] for r in self._rows], axis=0)

    @property
    def bin_counts(self) -> np.ndarray:
        """(slabs, 3, bins) histogram counts of (u_x, u_y, u_z)."""
        self._need()
        return np.sum([r[3] for r in self._rows], axis=0)

    @property
    def frame_info(self) -> list[dict]:
        self._need()
        return list(self._infos)

    def _blocks(self) -> int:
        if self.labelled_blocks:
            return len(self._block_groups())
        return n_blocks_for(self._frames, self.n_blocks)

    @property
    def labelled_blocks(self) -> bool:
        """True when every frame carries a block label and there are >= 2 blocks."""
        return bool(self._labels) and all(b is not None for b in self._labels) and \
            len(set(self._labels)) >= 2

    def _block_groups(self) -> list[np.ndarray]:
        order = {}
        for i, b in enumerate(self._labels):
            order.setdefault(b, []).append(i)
        return [np.array(v) for v in order.values()]

    def _block_estimates(self, sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """Per labelled block: sum of ``sums`` over its frames / sum of ``counts``."""
        out = []
        for g in self._block_groups():
            c = counts[g].sum(axis=0)
            with np.errstate(invalid="ignore", divide="ignore"):
                out.append(sums[g].sum(axis=0) / c[..., None])
        return np.array(out)

    @property
    def blocks_used(self) -> int:
        """Number of blocks behind the errors."""
        return self._blocks()

    def pdf_covariance(self, slab: int, axis: str) -> BlockCovariance:
        """The block covariance (shrunk, md.analysis.covariance) of the pdf bins of one slab and
        axis ('x', 'y', 'z'); needs labelled blocks (``compute(..., block=...)``) or >= 2
        contiguous blocks. Bins without counts in some block keep their own variance."""
        self._need()
        a = check_choice("axis", axis, ("x", "y", "z"))
        ai = "xyz".index(a)
        H = np.array([r[3][slab, ai] for r in self._rows])  # (F, bins)
        C = np.array([r[0][slab] for r in self._rows])  # (F,)
        du = self._hedges[1] - self._hedges[0]
        if self.labelled_blocks:
            est = self._block_estimates(H, C) / du
        else:
            _, _, _, est = ratio_blocks(H, C, self._blocks())
            est = est / du
        est = np.nan_to_num(est, nan=0.0)
        return block_covariance(est)

    def pdf(self) -> tuple[np.ndarray, np.ndarray]:
        """(pdf, stderr), each (slabs, 3, bins): counts / (N_slab du); errors from blocks of
        frames when there are >= 4 blocks, else Poisson sqrt(counts) / (N du)."""
        self._need()
        H = np.array([r[3] for r in self._rows])  # (F, S, 3, B)
        C = np.array([r[0] for r in self._rows])  # (F, S)
        du = self._hedges[1] - self._hedges[0]
        F, S = C.shape
        nb = self._blocks()
        flat = H.reshape(F, S, -1)
        mean, err, _, _ = ratio_blocks(flat, C, nb)
        if self.labelled_blocks:
            est = self._block_estimates(flat, C)
            err = _block_stderr(est)
        pdf = mean.reshape(S, 3, self.bins) / du
        if nb >= self.min_blocks:
            perr = err.reshape(S, 3, self.bins) / du
        else:
            tot = C.sum(axis=0)
            with np.errstate(invalid="ignore", divide="ignore"):
                perr = np.sqrt(H.sum(axis=0)) / (tot[:, None, None] * du)
        return pdf, perr

    # ---- moments --------------------------------------------------------------------------
    def _moment_stats(self):
        C = np.array([r[0] for r in self._rows])  # (F, S)
        P = np.array([r[1] for r in self._rows])  # (F, S, pairs)
        mean, err, _, _ = ratio_blocks(P, C, self._blocks())
        if self.labelled_blocks:
            est = self._block_estimates(P, C)
            err = _block_stderr(est)
        return mean, err, C.sum(axis=0)

    def frame_moment_sums(self, pairs, slab: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Per frame, in the order computed: the samples of ``slab`` (F,) and the sums of
        u_y^a u_z^b over them for each (a, b) of ``pairs`` (F, len(pairs)). Block estimates of
        any grouping of frames are sums over the group divided by its samples."""
        self._need()
        S = len(self._edges) - 1
        slab = check_int("slab", slab, 0, S - 1)
        bad = [pq for pq in pairs if tuple(pq) not in self._pair_index]
        if bad:
            raise ParameterError("pairs", bad, f"(a, b) with a + b <= {self.order}")
        idx = [self._pair_index[tuple(pq)] for pq in pairs]
        C = np.array([r[0][slab] for r in self._rows], dtype=float)
        P = np.array([r[1][slab][idx] for r in self._rows], dtype=float)
        return C, P

    def moment_block_covariance(self, orders=(2, 3, 4), slab: int = 0) -> tuple:
        """(BlockCovariance of the Cartesian moments of ``orders`` from labelled blocks, labels);
        None without labelled blocks."""
        if not self.labelled_blocks:
            return None
        C = np.array([r[0] for r in self._rows])[:, slab]
        P = np.array([r[1] for r in self._rows])[:, slab]
        labels = [(n, k) for n in orders for k in range(n + 1)]
        idx = [self._pair_index[(n - k, k)] for n, k in labels]
        est = self._block_estimates(P[:, idx], C)
        bc = block_covariance(est)
        runs = runs_of(dict.fromkeys(self._labels))
        if runs is not None:
            # independent runs whose states differ: their variance is not in S / B
            w = np.array([C[g].sum() for g in self._block_groups()])
            bc.between = between_runs(est, w, runs)
            bc.cov = bc.cov + np.diag(bc.between.added)
        return bc, labels

    def cartesian_moments(self, orders=(2, 3, 4), slab: int = 0):
        """Stacked M_(n-k, k) = <u_y^(n-k) u_z^k> for n in ``orders`` (k = 0..n), their
        covariance (module docstring) and labels [(n, k), ...]."""
        self._need()
        orders = [check_int("order", n, 1, self.order // 2) for n in orders]
        S = len(self._edges) - 1
        slab = check_int("slab", slab, 0, S - 1)
        mean, err, N = self._moment_stats()
        m, e, n_tot = mean[slab], err[slab], N[slab]
        if n_tot < 2:
            raise ParameterError("slab", slab, "a slab with samples", f"{int(n_tot)} samples")
        labels = [(n, k) for n in orders for k in range(n + 1)]
        idx = [self._pair_index[(n - k, k)] for n, k in labels]
        vec = m[idx]
        cov = np.empty((len(idx), len(idx)))
        for i, (ni, ki) in enumerate(labels):
            for j, (nj, kj) in enumerate(labels):
                a = (ni - ki) + (nj - kj)
                b = ki + kj
                cov[i, j] = (m[self._pair_index[(a, b)]] - vec[i] * vec[j]) / n_tot
        if self.labelled_blocks:
            cov = self.moment_block_covariance(orders, slab)[0].cov
        elif self._blocks() >= self.min_blocks:
            var_b = e[idx] ** 2
            var_i = np.diag(cov).copy()
            with np.errstate(invalid="ignore", divide="ignore"):
                g = np.where(var_i > 0, var_b / var_i, 1.0)
            g = np.maximum(np.nan_to_num(g, nan=1.0), 1.0)
            cov = cov * np.sqrt(np.outer(g, g))
        return vec, cov, labels

    def moments_ux(self, slab: int = 0) -> np.ndarray:
        """<u_x^k>, k = 0..order (NaN for 2D samples)."""
        self._need()
        U = np.array([r[2] for r in self._rows])
        C = np.array([r[0] for r in self._rows])
        with np.errstate(invalid="ignore", divide="ignore"):
            return U.sum(axis=0)[slab] / C.sum(axis=0)[slab]

    def rotated(self, n: int, theta, axis: str = "y", slab: int = 0):
        """(<u_axis'^n>(theta), standard error) for one slab."""
        axis = check_choice("axis", axis, ("y", "z"))
        vec, cov, _ = self.cartesian_moments((n,), slab)
        w = rotation_weights(n, theta, axis)
        val = w @ vec
        err = np.sqrt(np.maximum(np.einsum("...i,ij,...j->...", w, cov, w), 0.0))
        return val, err


class SlabVDF(_SlabAccumulator):
    """Binwise VDFs in slabs of ``width`` (sigma) spanning L in x and y (Fig. binwise).

    Parameters
    ----------
    width : float
        Slab width; slabs tile [-L/2, L/2) from an edge at s = ``origin`` in the reference
        coordinate (with ``reference='interface'`` and origin 0 the slab [0, width) lies just
        outside the interface on the gas side).
    bins, range : int, (float, float)
        The velocity histograms.
    reference : {'lab', 'cluster', 'interface'}
        See :func:`md.analysis.profiles.reference_coordinates`.
    comoving, center, mass, n_blocks, origin
        As the names say; ``n_blocks`` contiguous blocks of frames give the errors unless the
        frames carry block labels (``compute(frame, block=...)``).

    Raises
    ------
    ParameterError
        On a bad parameter, or a frame of another box length than the first.

    Examples
    --------
    Langevin-like samples form one slab; the pdf of u_y integrates to the share inside the range:

    >>> import numpy as np
    >>> v = SlabVDF(bins=40, range=(-6, 6)).compute(np.random.default_rng(0).normal(size=(20000, 2)))
    >>> pdf, err = v.pdf()
    >>> round(float(pdf[0, 1].sum() * (v.bin_edges[1] - v.bin_edges[0])), 3)
    1.0
    """

    def __init__(self, width: float = 1.0, bins: int = 80, range=(-6.0, 6.0),
                 reference: str = "cluster", comoving: bool = True, center: bool = True,
                 mass: float = 1.0, n_blocks: int | None = None, origin: float = 0.0):
        self.width = check_width("width", width)
        self.origin = float(origin)
        super().__init__(reference, comoving, center, mass, bins, range, 8, n_blocks)

    def _slab_edges(self, L: float) -> np.ndarray:
        return tile_edges(L, self.width, self.origin)

    def slab_of(self, s: float) -> int:
        """Index of the slab containing reference coordinate s."""
        self._need()
        i = int(np.searchsorted(self._edges, s, side="right") - 1)
        if not 0 <= i < len(self._edges) - 1:
            raise ParameterError("s", s, f"within [{self._edges[0]:g}, {self._edges[-1]:g})")
        return i


class RotatedMoments(_SlabAccumulator):
    """<u_y'^n>(theta), <u_z'^n>(theta) for n in ``orders`` in one slab (Fig. moment).

    Parameters
    ----------
    slab : (float, float)
        (lo, hi) in the reference coordinate (default (-0.5, 0.5): the slab of width sigma
        centred on the interface, where n = n0, the point the perturbative solution of App. D
        expands about). Langevin samples (momenta arrays) ignore it.
    thetas : array
        Rotation angles (default 0..2 pi in 5 degree steps).
    orders : tuple of int
        Moment orders (default (2, 3, 4)).
    reference, comoving, center, mass, n_blocks
        As for :class:`SlabVDF` (default reference 'interface').

    Raises
    ------
    ParameterError
        On a bad parameter.

    Examples
    --------
    An isotropic Gaussian of unit variance: <u_y'^2> = 1 and <u_y'^4> = 3 at every angle:

    >>> import numpy as np
    >>> rm = RotatedMoments().compute(np.random.default_rng(1).normal(size=(200000, 2)))
    >>> [round(float(x), 1) for x in (rm.moments["y2"][0], rm.moments["y2"][9], rm.moments["y4"][0])]
    [1.0, 1.0, 3.0]
    """

    def __init__(self, slab=(-0.5, 0.5), thetas=None, orders=(2, 3, 4), reference: str = "interface",
                 comoving: bool = True, center: bool = True, mass: float = 1.0,
                 n_blocks: int | None = None, bins: int = 80, range=(-6.0, 6.0)):
        lo, hi = (float(x) for x in slab)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ParameterError("slab", slab, "(lo, hi) with lo < hi")
        self.slab = (lo, hi)
        self.orders = tuple(check_int("orders", n, 1, 6) for n in orders)
        self.thetas = (np.linspace(0, 2 * np.pi, 73) if thetas is None
                       else np.asarray(thetas, dtype=float))
        super().__init__(reference, comoving, center, mass, bins, range, 2 * max(self.orders), n_blocks)

    def _slab_edges(self, L: float) -> np.ndarray:
        return np.array(self.slab)

    @property
    def count(self) -> int:
        return int(self.slab_counts[0])

    @property
    def moments(self) -> dict[str, np.ndarray]:
        """{"y2": <u_y'^2>(thetas), "z2": ..., "y3", ...}."""
        self._need()
        return {moment_key(ax, n): self.rotated(n, self.thetas, ax)[0]
                for n in self.orders for ax in ("y", "z")}

    @property
    def stderr(self) -> dict[str, np.ndarray]:
        self._need()
        return {moment_key(ax, n): self.rotated(n, self.thetas, ax)[1]
                for n in self.orders for ax in ("y", "z")}

    def tensor(self):
        """The Cartesian moments of all ``orders`` with covariance (input of the model fit)."""
        return self.cartesian_moments(self.orders, 0)
