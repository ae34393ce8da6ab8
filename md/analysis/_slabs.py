"""What the slab accumulators (md.analysis.vdf's SlabVDF and RotatedMoments, md.analysis.joint_hist's
JointVDF) share: slabs tiled from an origin, each particle's slab and velocity in the reference
frame, and the slab means removed."""

from __future__ import annotations

import math

import numpy as np

from md.analysis._common import momenta_array
from md.analysis.profiles import reference_coordinates
from powdershear import ParameterError

__all__ = ["tile_edges", "slab_samples", "remove_slab_means", "SlabAxes"]


def tile_edges(L: float, width: float, origin: float) -> np.ndarray:
    """Edges of slabs of ``width`` that tile [-L/2, L/2) with an edge at ``origin``."""
    k0 = math.floor((-0.5 * L - origin) / width + 1e-9)
    k1 = math.ceil((0.5 * L - origin) / width - 1e-9)
    return origin + width * np.arange(k0, k1 + 1, dtype=float)


def slab_samples(acc, system) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """(slab index, velocities (n, 3), counts per slab, frame info) of the particles of one frame,
    or of one set of momentum samples (a single slab), inside the slabs of accumulator ``acc``
    (attributes ``mass``, ``reference``, ``comoving``, ``_samples_mode``, ``_edges`` and method
    ``_slab_edges(L)``; the first call fixes the mode and the slab edges)."""
    u = momenta_array(system, acc.mass)
    if u is not None:
        if acc._samples_mode is False:
            raise ParameterError("system", "momenta", "frames, like the earlier compute calls")
        acc._samples_mode = True
        acc._edges = np.array([-np.inf, np.inf])
        s = np.zeros(len(u))
        info = {}
    else:
        if acc._samples_mode:
            raise ParameterError("system", "frame", "momenta, like the earlier compute calls")
        acc._samples_mode = False
        s, _, u, info = reference_coordinates(system, acc.reference, acc.comoving)
        L = info["box_length"]
        edges = acc._slab_edges(L)
        if acc._edges is None:
            acc._edges = edges
        elif len(edges) != len(acc._edges) or np.any(np.abs(edges - acc._edges) > 1e-9):
            raise ParameterError("box_length", L, "the box length of the first frame")
    S = len(acc._edges) - 1
    idx = np.searchsorted(acc._edges, s, side="right") - 1
    keep = (idx >= 0) & (idx < S)
    idx, u = idx[keep], u[keep]
    return idx, u, np.bincount(idx, minlength=S).astype(float), info


def remove_slab_means(idx: np.ndarray, u: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """u minus the mean of its slab, column by column (a column of NaN stays NaN)."""
    means = np.zeros((len(counts), u.shape[1]))
    for a in range(u.shape[1]):
        with np.errstate(invalid="ignore", divide="ignore"):
            means[:, a] = np.bincount(idx, u[:, a], minlength=len(counts)) / np.maximum(counts, 1)
    return u - means[idx]


class SlabAxes:
    """The freud-style axes of a slab accumulator: its slabs (``_edges``, set by the first
    compute) and its velocity bins (``_hedges``)."""

    @property
    def slab_edges(self) -> np.ndarray:
        self._need()
        return self._edges.copy()

    @property
    def slab_centers(self) -> np.ndarray:
        self._need()
        return 0.5 * (self._edges[1:] + self._edges[:-1])

    @property
    def bin_edges(self) -> np.ndarray:
        return self._hedges.copy()

    @property
    def bin_centers(self) -> np.ndarray:
        return 0.5 * (self._hedges[1:] + self._hedges[:-1])
