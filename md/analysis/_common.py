"""Shared pieces of md.analysis: the compute-class base, input adapters, block statistics and the
cluster frame (Lees-Edwards aware recentring along z)."""

from __future__ import annotations

import math

import numpy as np

from md.core.frame import Frame
from powdershear import ParameterError, check_int

__all__ = ["Compute", "NotComputedError", "as_frame", "momenta_array", "ratio_blocks",
           "cluster_center", "recentre", "n_blocks_for"]


class NotComputedError(RuntimeError):
    """A result property was read before :meth:`Compute.compute` was called."""


class Compute:
    """freud-style base: parameters in the constructor, ``compute(system, reset=False)`` returns
    self and accumulates, results are read-only properties that raise until computed."""

    def __init__(self):
        self._frames = 0

    def reset(self):
        self._frames = 0
        self._reset()
        return self

    def _reset(self):  # pragma: no cover - overridden
        pass

    def _need(self):
        if self._frames == 0:
            raise NotComputedError(f"{type(self).__name__}: call compute() first")

    @property
    def frames(self) -> int:
        """Number of systems accumulated."""
        return self._frames


def as_frame(system) -> Frame:
    """A :class:`md.core.frame.Frame` from a Frame, or anything with ``.frame()`` (an engine)."""
    if isinstance(system, Frame):
        return system
    if hasattr(system, "frame") and callable(system.frame):
        f = system.frame()
        if isinstance(f, Frame):
            return f
    raise ParameterError("system", type(system).__name__,
                         "an md.core.frame.Frame, an object with .frame(), or (VDF classes) an array of "
                         "momenta of shape (N, 2) or (N, 3)")


def momenta_array(system, mass: float = 1.0) -> np.ndarray | None:
    """Langevin samples: an (N, 2) array (p_y, p_z) or (N, 3) (p_x, p_y, p_z) -> velocities
    (N, 3) with u_x = NaN for 2D samples; None if ``system`` is not an array."""
    if isinstance(system, Frame) or hasattr(system, "frame"):
        return None
    a = np.asarray(system, dtype=float)
    if a.ndim != 2 or a.shape[1] not in (2, 3) or a.shape[0] == 0:
        raise ParameterError("momenta", a.shape, "an array of shape (N, 2) = (p_y, p_z) or (N, 3)")
    if not np.all(np.isfinite(a)):
        raise ParameterError("momenta", "non-finite values", "finite numbers")
    u = np.full((a.shape[0], 3), np.nan)
    if a.shape[1] == 2:
        u[:, 1:] = a / mass
    else:
        u[:] = a / mass
    return u


def n_blocks_for(frames: int, n_blocks: int | None) -> int:
    if n_blocks is None:
        return min(frames, 20)
    return max(1, min(check_int("n_blocks", n_blocks, 1), frames))


def ratio_blocks(sums: np.ndarray, counts: np.ndarray, n_blocks: int):
    """Pooled ratio estimates sum(S)/sum(N) and their block standard errors and covariances.

    ``sums``: (frames, ...K) per-frame sums; ``counts``: (frames, ...) with the leading shape of
    ``sums`` minus its last axis. Frames are cut into ``n_blocks`` contiguous blocks; the
    standard error is the standard deviation of the block estimates over sqrt(n_blocks)
    (NaN with fewer than 2 blocks). Returns (mean, stderr, cov, block_estimates).
    """
    S = np.asarray(sums, float)
    Nn = np.asarray(counts, float)
    tot = Nn.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = S.sum(axis=0) / tot[..., None]
    F = S.shape[0]
    nb = max(1, min(n_blocks, F))
    edges = np.linspace(0, F, nb + 1).round().astype(int)
    est = []
    for i in range(nb):
        s = S[edges[i]:edges[i + 1]].sum(axis=0)
        c = Nn[edges[i]:edges[i + 1]].sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            est.append(s / c[..., None])
    est = np.array(est)
    if nb < 2:
        nan = np.full(mean.shape, np.nan)
        cov = np.full(mean.shape + (mean.shape[-1],), np.nan)
        return mean, nan, cov, est
    d = est - mean[None]
    cov = np.einsum("b...i,b...j->...ij", d, d) / (nb - 1) / nb
    stderr = np.sqrt(np.maximum(np.einsum("...ii->...i", cov), 0.0))
    return mean, stderr, cov, est


def cluster_center(z: np.ndarray, L: float) -> tuple[float, float]:
    """Centre of the dense region along a periodic axis from the first Fourier mode of the
    density, z_c = L/(2 pi) arg sum exp(2 pi i z / L), and the mode's amplitude |mean exp|
    (0 for a uniform system, near 1 for a thin plate)."""
    w = np.exp(2j * np.pi * np.asarray(z) / L)
    m = w.mean() if len(w) else 0.0
    zc = L * np.angle(m) / (2 * np.pi)
    return float(zc), float(abs(m))


def recentre(frame: Frame, zc: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities with z measured from ``zc``, wrapped back to [-L/2, L/2) with
    the Lees-Edwards rule: a particle that crosses the z boundary k times moves by -k delta in
    y and its velocity by -k gamma-dot L in y (the image at z + L is displaced by +delta and
    moves with +gamma-dot L)."""
    L = frame.box_length
    r = frame.positions.copy()
    v = frame.velocities.copy()
    r[:, 2] -= zc
    k = np.floor((r[:, 2] + 0.5 * L) / L)
    r[:, 2] -= k * L
    r[:, 1] -= k * frame.shear_offset
    v[:, 1] -= k * frame.shear_rate * L
    r[:, 1] -= L * np.floor((r[:, 1] + 0.5 * L) / L)
    return r, v


def tanh_plate(z, n_l, n_g, h, w):
    """n(z) of a plate of half-thickness h centred at z = 0 with tanh interfaces of width w."""
    return n_g + 0.5 * (n_l - n_g) * (np.tanh((z + h) / w) - np.tanh((z - h) / w))


def check_width(name, value, L=None):
    x = float(value)
    if not (math.isfinite(x) and x > 0) or (L is not None and x > L):
        raise ParameterError(name, value, "a finite number > 0" + (f" and <= L = {L:g}" if L else ""))
    return x
