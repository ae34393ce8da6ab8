"""The joint distribution P(u_y, u_z) of a slab: the histogram the fits of md.analysis.joint read.

:class:`JointVDF` -- freud-style compute class: 2D histograms of the fluctuation velocity
u = v - (per-frame slab mean) in slabs of the reference coordinate (default 'interface', as in
md.analysis.vdf.SlabVDF), square bins over ``range``; per-block counts (``block=(seed, k)``) for a
block covariance. Also takes (N, 2) momentum samples (one slab, one block per call).
:class:`JointHistogram` is one slab's histogram; :func:`block_dispersion` the over-dispersion of
its blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from md.analysis._common import Compute, check_width
from md.analysis._slabs import SlabAxes, remove_slab_means, slab_samples, tile_edges
from md.analysis.covariance import runs_of
from md.analysis.profiles import REFERENCES
from powdershear import ParameterError, atomic_savez, check_choice, check_int

__all__ = ["JointVDF", "JointHistogram", "block_dispersion", "dispersions", "save_histograms",
           "load_histograms"]


# ------------------------------------------------------------------------------------------
# the histogram
# ------------------------------------------------------------------------------------------
@dataclass
class JointHistogram:
    """Counts of one slab: ``counts[i, j]`` in bin (u_y in [e_i, e_i+1), u_z in [e_j, e_j+1)),
    ``total`` samples in the slab (inside the histogram or not), and per block the counts
    (K, B, B) and totals (K,); ``block_groups`` (K,) the independent run each block belongs to
    (the seed of a ``(seed, k)`` label), or None."""

    counts: np.ndarray
    edges: np.ndarray
    total: int
    block_counts: np.ndarray | None = None
    block_totals: np.ndarray | None = None
    labelled: bool = False
    block_groups: np.ndarray | None = None

    @property
    def outside(self) -> int:
        return int(round(self.total - self.counts.sum()))

    def marginal(self, axis: str) -> np.ndarray:
        """Counts of the u_y ('y') or u_z ('z') bins, summed over the other axis within range."""
        a = check_choice("axis", axis, ("y", "z"))
        return self.counts.sum(axis=1 if a == "y" else 0)

    def moments(self) -> dict:
        """Central Cartesian moments M_ab, 2 <= a + b <= 4, from the bin centres (a starting
        point for fits; biased by the binning)."""
        c = 0.5 * (self.edges[1:] + self.edges[:-1])
        n = self.counts.sum()
        if n <= 0:
            return {}
        Y, Z = np.meshgrid(c, c, indexing="ij")
        my, mz = (self.counts * Y).sum() / n, (self.counts * Z).sum() / n
        Y, Z = Y - my, Z - mz
        return {f"M_{a}{k - a}": float((self.counts * Y**a * Z ** (k - a)).sum() / n)
                for k in (2, 3, 4) for a in range(k, -1, -1)}


class JointVDF(SlabAxes, Compute):
    """2D histograms P(u_y, u_z) of the fluctuation velocity per slab.

    Parameters: ``width``, ``origin`` (slabs tile [-L/2, L/2) from an edge at s = origin, as in
    SlabVDF), ``bins`` (per axis) and ``range`` of the square bins, ``reference`` (default
    'interface'), ``comoving``, ``center`` (subtract the slab's per-frame mean velocity; for
    samples the mean of each compute call), ``mass``."""

    def __init__(self, width: float = 1.0, bins: int = 40, range=(-6.0, 6.0), reference: str = "interface",
                 comoving: bool = True, center: bool = True, mass: float = 1.0, origin: float = 0.0):
        super().__init__()
        self.width = check_width("width", width)
        self.origin = float(origin)
        self.bins = check_int("bins", bins, 2, 2000)
        lo, hi = (float(x) for x in range)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ParameterError("range", range, "(lo, hi) with lo < hi")
        self.range = (lo, hi)
        self.reference = check_choice("reference", reference, REFERENCES)
        self.comoving = bool(comoving)
        self.center = bool(center)
        self.mass = check_width("mass", mass)
        self._hedges = np.linspace(lo, hi, self.bins + 1)
        self._reset()

    def _reset(self):
        self._edges = None
        self._samples_mode = None
        self._blocks = {}  # label -> [hist (S, B, B), counts (S,)], in the order first seen
        self._infos = []
        self._labels = []

    def _slab_edges(self, L: float) -> np.ndarray:
        return tile_edges(L, self.width, self.origin)

    def compute(self, system, reset: bool = False, block=None):
        """Add one frame (or one set of samples) to the block labelled ``block`` (e.g.
        ``(seed, k)``; None: the unlabelled block)."""
        if reset:
            self.reset()
        idx, u, counts, info = slab_samples(self, system)
        S = len(self._edges) - 1
        if self.center:
            u = remove_slab_means(idx, u, counts)
        uyz = u[:, 1:]
        B = self.bins
        hb = np.searchsorted(self._hedges, uyz, side="right") - 1
        ok = np.all((hb >= 0) & (hb < B), axis=1)
        flat = (idx[ok] * B + hb[ok, 0]) * B + hb[ok, 1]
        hist = np.bincount(flat, minlength=S * B * B).reshape(S, B, B).astype(float)
        acc = self._blocks.setdefault(block, [np.zeros((S, B, B)), np.zeros(S)])
        acc[0] += hist
        acc[1] += counts
        self._infos.append(info)
        self._labels.append(block)
        self._frames += 1
        return self

    # ---- results ----------------------------------------------------------------------------
    @property
    def bin_counts(self) -> np.ndarray:
        """(slabs, bins, bins) counts; the second index is u_y, the third u_z."""
        self._need()
        return np.sum([v[0] for v in self._blocks.values()], axis=0)

    @property
    def slab_counts(self) -> np.ndarray:
        """Samples in each slab (inside the histogram range or not), summed over frames."""
        self._need()
        return np.sum([v[1] for v in self._blocks.values()], axis=0)

    @property
    def block_labels(self) -> list:
        self._need()
        return list(self._blocks)

    @property
    def block_counts(self) -> np.ndarray:
        """(blocks, slabs, bins, bins) counts per block label (order of ``block_labels``)."""
        self._need()
        return np.array([v[0] for v in self._blocks.values()])

    @property
    def block_totals(self) -> np.ndarray:
        """(blocks, slabs) samples per block and slab."""
        self._need()
        return np.array([v[1] for v in self._blocks.values()])

    @property
    def labelled_blocks(self) -> bool:
        """True when every frame carries a block label and there are >= 2 blocks."""
        return bool(self._labels) and None not in self._blocks and len(self._blocks) >= 2

    @property
    def frame_info(self) -> list[dict]:
        self._need()
        return list(self._infos)

    def slab_of(self, s: float) -> int:
        """Index of the slab containing reference coordinate s."""
        self._need()
        i = int(np.searchsorted(self._edges, s, side="right") - 1)
        if not 0 <= i < len(self._edges) - 1:
            raise ParameterError("s", s, f"within [{self._edges[0]:g}, {self._edges[-1]:g})")
        return i

    def histogram(self, slab: int = 0) -> JointHistogram:
        """The :class:`JointHistogram` of one slab (the input of :func:`fit_joint`)."""
        self._need()
        slab = check_int("slab", slab, 0, len(self._edges) - 2)
        return JointHistogram(counts=self.bin_counts[slab], edges=self.bin_edges,
                              total=int(round(self.slab_counts[slab])),
                              block_counts=self.block_counts[:, slab],
                              block_totals=self.block_totals[:, slab],
                              labelled=self.labelled_blocks, block_groups=self.block_groups)

    @property
    def block_groups(self) -> np.ndarray | None:
        """The run (seed) of each block when every label is a ``(seed, k)`` pair, else None."""
        runs = runs_of(self.block_labels, min_runs=1, min_blocks=1) if self.labelled_blocks else None
        if runs is None:
            return None
        seeds = sorted(set(runs))
        return np.array([seeds.index(r) for r in runs], dtype=np.int64)


def block_dispersion(h: JointHistogram, min_expected: float = 5.0, by: str = "blocks") -> dict:
    """Variance inflation of the bin counts from the scatter between blocks, model-free.

    The multinomial likelihood treats samples as independent; MD samples are not (the same
    particles in successive frames). With blocks k of N_k samples, the homogeneity statistic
    X^2 = sum_k sum_cells (n_k - N_k n / N)^2 / (N_k n / N) over the cells with expectation >=
    ``min_expected`` in every block has expectation (K - 1)(cells - 1) for independent samples;
    phi = X^2 / dof estimates the factor by which every variance is too small (quasi-likelihood:
    errors times sqrt(phi)). ``by='groups'`` first sums the blocks of each independent run
    (``h.block_groups``): the scatter between seeds, which also holds what wanders on times
    longer than a block. Returns {"phi", "dof", "blocks", "cells"}; needs >= 2 blocks (groups)."""
    by = check_choice("by", by, ("blocks", "groups"))
    if h.block_counts is None or len(h.block_counts) < 2:
        raise ParameterError("blocks", 0 if h.block_counts is None else len(h.block_counts), ">= 2 blocks")
    bc, bt = np.asarray(h.block_counts, float), np.asarray(h.block_totals, float)
    if by == "groups":
        g = h.block_groups
        if g is None or len(np.unique(g)) < 2:
            raise ParameterError("by", by, "'blocks' for a histogram without >= 2 labelled runs")
        ids = np.unique(g)
        bc = np.array([bc[g == i].sum(axis=0) for i in ids])
        bt = np.array([bt[g == i].sum() for i in ids])
    K = len(bc)
    nk = np.concatenate([bc.reshape(K, -1), (bt - bc.reshape(K, -1).sum(axis=1))[:, None]], axis=1)
    Nk = nk.sum(axis=1)
    n = nk.sum(axis=0)
    mu = Nk[:, None] * n[None, :] / n.sum()
    ok = np.all(mu >= min_expected, axis=0)
    cells = int(ok.sum())
    if cells < 2:
        raise ParameterError("min_expected", min_expected, "a value that leaves >= 2 cells in every block")
    x2 = float(np.sum((nk[:, ok] - mu[:, ok]) ** 2 / mu[:, ok]))
    dof = (K - 1) * (cells - 1)
    return {"phi": x2 / dof, "dof": dof, "blocks": K, "cells": cells}


def dispersions(h: JointHistogram) -> dict:
    """Both estimates of :func:`block_dispersion` with the 1-sigma spread of phi under
    independence (sqrt(2 / dof)): ``blocks``, and ``groups`` (between runs) when the histogram
    has >= 2 labelled runs; ``phi``: the larger of them and 1, the inflation the fits use. When
    too few cells have the expected counts in every block (a small slab), neighbouring blocks of
    a run are summed in pairs until enough do (``merged``: blocks per merged block); an estimate
    that stays impossible is left out."""
    out = {}
    hb = h
    while True:  # small slabs: pairs of neighbouring blocks (of one run) until cells qualify
        try:
            out["blocks"] = block_dispersion(hb)
            break
        except ParameterError:
            if hb.block_counts is None or len(hb.block_counts) < 4:
                break
            hb = _merge_pairs(hb)
    if "blocks" in out:
        out["blocks"]["merged"] = int(round(len(h.block_counts) / len(hb.block_counts)))
    g = h.block_groups
    if g is not None and len(np.unique(g)) >= 2:
        try:
            out["groups"] = block_dispersion(h, by="groups")
        except ParameterError:
            pass
    for v in list(out.values()):
        v["sigma"] = math.sqrt(2.0 / v["dof"])
    out["phi"] = max([1.0] + [v["phi"] for v in out.values() if isinstance(v, dict)])
    return out


def _merge_pairs(h: JointHistogram) -> JointHistogram:
    """The histogram with each run's neighbouring blocks summed in pairs (an odd last one kept)."""
    g = h.block_groups if h.block_groups is not None else np.zeros(len(h.block_counts), np.int64)
    bc, bt, ng = [], [], []
    for run in dict.fromkeys(g.tolist()):
        idx = np.flatnonzero(g == run)
        for a in range(0, len(idx), 2):
            sel = idx[a:a + 2]
            bc.append(h.block_counts[sel].sum(axis=0))
            bt.append(h.block_totals[sel].sum())
            ng.append(run)
    return JointHistogram(counts=h.counts, edges=h.edges, total=h.total, block_counts=np.array(bc),
                          block_totals=np.array(bt), labelled=h.labelled,
                          block_groups=None if h.block_groups is None else np.array(ng))


# ------------------------------------------------------------------------------------------
# fits


def save_histograms(path, hists: dict) -> None:
    """Write ``{slab lower edge: JointHistogram}`` (one bin grid) atomically to an ``.npz`` that
    :func:`load_histograms` reads back, so fits can be redone without the MD."""
    keys = sorted(hists)
    if not keys:
        raise ParameterError("hists", 0, "at least one slab")
    edges = hists[keys[0]].edges
    arrays = {"edges": np.asarray(edges, float), "slabs": np.asarray(keys, float)}
    for i, k in enumerate(keys):
        h = hists[k]
        if not np.array_equal(h.edges, edges):
            raise ParameterError("hists", k, "histograms on one bin grid")
        arrays[f"counts_{i}"] = np.asarray(h.counts, float)
        arrays[f"total_{i}"] = np.asarray(h.total)
        arrays[f"labelled_{i}"] = np.asarray(bool(h.labelled))
        if h.block_counts is not None:
            arrays[f"block_counts_{i}"] = np.asarray(h.block_counts, float)
            arrays[f"block_totals_{i}"] = np.asarray(h.block_totals, float)
        if h.block_groups is not None:
            arrays[f"block_groups_{i}"] = np.asarray(h.block_groups, np.int64)
    atomic_savez(path, **arrays)


def load_histograms(path) -> dict:
    """``{slab lower edge: JointHistogram}`` from :func:`save_histograms`'s file."""
    with np.load(path, allow_pickle=False) as z:
        edges = z["edges"]
        out = {}
        for i, k in enumerate(z["slabs"]):
            bc = z[f"block_counts_{i}"] if f"block_counts_{i}" in z else None
            bt = z[f"block_totals_{i}"] if f"block_totals_{i}" in z else None
            bg = z[f"block_groups_{i}"] if f"block_groups_{i}" in z else None
            out[float(k)] = JointHistogram(counts=z[f"counts_{i}"], edges=edges, total=int(z[f"total_{i}"]),
                                           block_counts=bc, block_totals=bt,
                                           labelled=bool(z[f"labelled_{i}"]), block_groups=bg)
    return out
