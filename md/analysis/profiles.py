"""Profiles n(z), v(z), T(z) in the frame of the dense cluster (paper Fig. profile).

The dense cluster drifts along z. Each frame is recentred on it: the centre z_c is the phase of
the first Fourier mode of the density along z (:func:`md.analysis._common.cluster_center`), and
positions and velocities are shifted by -z_c and wrapped with the Lees-Edwards rule (a particle
crossing the z boundary changes y by -delta and v_y by -gamma-dot L). With ``comoving=True`` the
mean velocity of the dense cluster (particles in bins denser than the midpoint of the frame's
profile) is subtracted as well, so v_y(z) is measured in the rest frame of the plate.

Averages over frames (time and samples) are pooled ratio estimates; standard errors come from
block averages over frames (contiguous blocks, default min(frames, 20) blocks).

``reference_coordinates`` is the geometry shared with the VDF classes: the slab coordinate of
every particle in the lab frame, the cluster frame, or measured from the interfaces of the plate
(both interfaces pooled by the rotation (y, z) -> (-y, -z), a symmetry of plane shear).
"""

from __future__ import annotations

import numpy as np

from md.analysis._common import (
    Compute,
    as_frame,
    check_width,
    cluster_center,
    n_blocks_for,
    ratio_blocks,
    recentre,
)
from md.analysis.interface import InterfaceFit, fit_interface, quick_half_thickness
from powdershear import ParameterError, check_choice

__all__ = ["Profiles", "reference_coordinates", "REFERENCES"]

REFERENCES = ("lab", "cluster", "interface")


def _dense_velocity(z, v, L, bin_width=1.0):
    nb = max(int(round(L / bin_width)), 4)
    idx = np.clip(((z + 0.5 * L) / L * nb).astype(int), 0, nb - 1)
    counts = np.bincount(idx, minlength=nb)
    mid = 0.5 * (counts.min() + counts.max())
    dense = counts[idx] > mid
    if not dense.any():
        return np.zeros(3)
    return v[dense].mean(axis=0)


def _frame_half_thickness(z, L, bin_width=0.5):
    nb = max(int(round(L / bin_width)), 8)
    edges = np.linspace(-0.5 * L, 0.5 * L, nb + 1)
    counts, _ = np.histogram(z, edges)
    centers = 0.5 * (edges[1:] + edges[:-1])
    dens = counts / (L * L * (edges[1] - edges[0]))
    h = quick_half_thickness(centers, dens)
    try:
        fit = fit_interface(centers, dens, np.sqrt(np.maximum(counts, 1)) / (L * L * (edges[1] - edges[0])))
        if 0.1 < fit.half_thickness < 0.5 * L - 0.1 and fit.width < 0.25 * L:
            h = fit.half_thickness
    except ParameterError:
        pass
    return h


def reference_coordinates(frame, reference: str = "cluster", comoving: bool = True):
    """Slab coordinate s, positions and velocities of every particle, and frame info.

    Parameters
    ----------
    frame : md.core.frame.Frame
        The configuration (or anything with ``.frame()``).
    reference : {"cluster", "lab", "interface"}
        * ``lab``: s = z, velocities as stored (lab frame);
        * ``cluster``: recentred on the dense cluster (module docstring), s = z - z_c;
        * ``interface``: as ``cluster``, then s is the distance from the nearer interface of
          the plate, positive into the gas (s = z - h above the centre, s = -z - h below it,
          where the velocities are rotated by pi about x: (v_y, v_z) -> (-v_y, -v_z)); h from a
          tanh fit of this frame's profile.
    comoving : bool
        Subtract the dense cluster's velocity (not with ``lab``).

    Returns
    -------
    s : numpy.ndarray
        Slab coordinate of each particle, shape (N,).
    positions, velocities : numpy.ndarray
        Shape (N, 3), in the reference's frame.
    info : dict
        ``time``, ``step``, ``box_length`` and, but for ``lab``, ``cluster_center``,
        ``cluster_contrast`` (and ``cluster_velocity``, ``half_thickness``, ``interfaces``).

    Raises
    ------
    powdershear.ParameterError
        On an unknown reference.

    Examples
    --------
    >>> from md.analysis.synthetic import plate_frame
    >>> f = plate_frame(L=16.0, seed=1)
    >>> s, r, v, info = reference_coordinates(f)
    >>> s.shape == (f.N,), "cluster_center" in info
    (True, True)
    """
    reference = check_choice("reference", reference, REFERENCES)
    f = as_frame(frame)
    L = f.box_length
    info = {"time": f.time, "step": f.step, "box_length": L}
    if reference == "lab":
        return f.positions[:, 2].copy(), f.positions.copy(), f.velocities.copy(), info
    zc, amp = cluster_center(f.positions[:, 2], L)
    r, v = recentre(f, zc)
    info.update(cluster_center=zc, cluster_contrast=amp)
    if comoving:
        vc = _dense_velocity(r[:, 2], v, L)
        v = v - vc
        info["cluster_velocity"] = vc
    if reference == "cluster":
        return r[:, 2].copy(), r, v, info
    h = _frame_half_thickness(r[:, 2], L)
    info["half_thickness"] = h
    info["interfaces"] = ((zc - h + 0.5 * L) % L - 0.5 * L, (zc + h + 0.5 * L) % L - 0.5 * L)
    top = r[:, 2] >= 0
    s = np.where(top, r[:, 2] - h, -r[:, 2] - h)
    v = v.copy()
    v[~top, 1:] *= -1.0
    return s, r, v, info


class Profiles(Compute):
    """n(z), v(z) and T(z) (paper Fig. profile), accumulated over frames.

    Parameters
    ----------
    bin_width : float
        Bin width [sigma]; the actual width is L / round(L / bin_width).
    reference : {"cluster", "lab"}
        Bin in the frame of the dense cluster (default) or the lab's.
    comoving : bool
        Subtract the cluster's velocity.
    mass : float
        For T = m <|u|^2> / 3, u the velocity around the bin mean.
    n_blocks : int, optional
        Blocks of frames for the standard errors.

    Raises
    ------
    powdershear.ParameterError
        On a bad width, reference or mass; :class:`md.analysis.NotComputedError` when a result
        is read before :meth:`compute`.

    Examples
    --------
    A synthetic plate of density 0.8 and half-thickness 4 in a gas of 0.05:

    >>> from md.analysis.synthetic import plate_frame
    >>> p = Profiles(bin_width=1.0).compute(plate_frame(L=16.0, n_l=0.8, n_g=0.05, h=4.0, seed=1))
    >>> p.frames, p.bin_centers.shape
    (1, (16,))
    >>> fit = p.interface()
    >>> round(fit.half_thickness, 1), round(fit.n_liquid, 2)
    (3.9, 0.82)
    """

    def __init__(self, bin_width: float = 1.0, reference: str = "cluster", comoving: bool = True,
                 mass: float = 1.0, n_blocks: int | None = None):
        super().__init__()
        self.bin_width = check_width("bin_width", bin_width)
        self.reference = check_choice("reference", reference, ("lab", "cluster"))
        self.comoving = bool(comoving)
        self.mass = check_width("mass", mass)
        self.n_blocks = n_blocks
        self._reset()

    def _reset(self):
        self._L = None
        self._sums = []  # per frame (nbins, 7): count, v(3), v^2(3)
        self._centers = []
        self._cluster_velocity = []
        self._times = []

    def compute(self, system, reset: bool = False):
        if reset:
            self.reset()
        f = as_frame(system)
        L = f.box_length
        if self._L is None:
            self._L = L
            self._nb = max(int(round(L / self.bin_width)), 2)
            self._edges = np.linspace(-0.5 * L, 0.5 * L, self._nb + 1)
        elif abs(L - self._L) > 1e-9 * L:
            raise ParameterError("box_length", L, f"the box length of the first frame, {self._L:g}")
        s, _, v, info = reference_coordinates(f, self.reference, self.comoving)
        idx = np.clip(((s + 0.5 * L) / L * self._nb).astype(int), 0, self._nb - 1)
        rows = np.zeros((self._nb, 7))
        rows[:, 0] = np.bincount(idx, minlength=self._nb)
        for a in range(3):
            rows[:, 1 + a] = np.bincount(idx, v[:, a], minlength=self._nb)
            rows[:, 4 + a] = np.bincount(idx, v[:, a] ** 2, minlength=self._nb)
        self._sums.append(rows)
        self._centers.append(info.get("cluster_center", 0.0))
        self._cluster_velocity.append(info.get("cluster_velocity", np.zeros(3)))
        self._times.append(f.time)
        self._frames += 1
        return self

    # ---- results --------------------------------------------------------------------------
    @property
    def bin_edges(self) -> np.ndarray:
        self._need()
        return self._edges.copy()

    @property
    def bin_centers(self) -> np.ndarray:
        self._need()
        return 0.5 * (self._edges[1:] + self._edges[:-1])

    def _stats(self):
        S = np.array(self._sums)  # (F, nb, 7)
        nb = n_blocks_for(self._frames, self.n_blocks)
        vol = self._L**2 * (self._edges[1] - self._edges[0])
        # density: mean count per frame
        cnt = S[:, :, 0]
        dmean, derr, _, _ = ratio_blocks(cnt, np.ones(self._frames), nb)
        dens, dens_err = dmean / vol, derr / vol
        mean, err, _, est = ratio_blocks(S[:, :, 1:], cnt, nb)
        vel, vel_err = mean[:, :3], err[:, :3]
        T = self.mass * np.sum(mean[:, 3:] - mean[:, :3] ** 2, axis=1) / 3.0
        if est.shape[0] >= 2:
            Tb = self.mass * np.sum(est[:, :, 3:] - est[:, :, :3] ** 2, axis=2) / 3.0
            T_err = Tb.std(axis=0, ddof=1) / np.sqrt(Tb.shape[0])
        else:
            T_err = np.full_like(T, np.nan)
        return dens, dens_err, vel, vel_err, T, T_err

    @property
    def density(self) -> np.ndarray:
        """n(z), number per sigma^3."""
        self._need()
        return self._stats()[0]

    @property
    def density_stderr(self) -> np.ndarray:
        self._need()
        return self._stats()[1]

    @property
    def velocity(self) -> np.ndarray:
        """Mean velocity (nbins, 3) in the chosen frame; v_y(z) is ``velocity[:, 1]``."""
        self._need()
        return self._stats()[2]

    @property
    def velocity_stderr(self) -> np.ndarray:
        self._need()
        return self._stats()[3]

    @property
    def temperature(self) -> np.ndarray:
        """T(z) = m <|v - vbar(z)|^2> / 3 (granular temperature of the bin)."""
        self._need()
        return self._stats()[4]

    @property
    def temperature_stderr(self) -> np.ndarray:
        self._need()
        return self._stats()[5]

    @property
    def cluster_centers(self) -> np.ndarray:
        """z_c of each frame (lab frame)."""
        self._need()
        return np.array(self._centers)

    @property
    def cluster_velocities(self) -> np.ndarray:
        self._need()
        return np.array(self._cluster_velocity)

    @property
    def times(self) -> np.ndarray:
        self._need()
        return np.array(self._times)

    def local_shear_rate(self, z_range: tuple[float, float]) -> tuple[float, float]:
        """Slope of v_y(z) (and its standard error) by weighted least squares over bins with
        centres in ``z_range`` (e.g. the gas side of an interface)."""
        self._need()
        zc = self.bin_centers
        m = (zc >= z_range[0]) & (zc <= z_range[1])
        if m.sum() < 3:
            raise ParameterError("z_range", z_range, "a range covering >= 3 bins")
        y = self.velocity[m, 1]
        e = self.velocity_stderr[m, 1]
        w = 1.0 / e**2 if np.all(np.isfinite(e) & (e > 0)) else np.ones_like(y)
        X = np.column_stack([np.ones(m.sum()), zc[m]])
        cov = np.linalg.inv(X.T @ (w[:, None] * X))
        beta = cov @ X.T @ (w * y)
        return float(beta[1]), float(np.sqrt(cov[1, 1]))

    def interface(self, definition: str = "slope") -> InterfaceFit:
        """tanh fit of n(z) (see :mod:`md.analysis.interface`)."""
        self._need()
        if self.reference != "cluster":
            raise ParameterError("reference", self.reference, "'cluster' for an interface fit")
        err = self.density_stderr
        return fit_interface(self.bin_centers, self.density,
                             err if np.all(np.isfinite(err)) else None, definition)

    def as_dict(self) -> dict:
        self._need()
        dens, dens_err, vel, vel_err, T, T_err = self._stats()
        return {"z": self.bin_centers, "density": dens, "density_stderr": dens_err,
                "v_y": vel[:, 1], "v_y_stderr": vel_err[:, 1], "temperature": T,
                "temperature_stderr": T_err, "frames": self._frames,
                "cluster_centers": self.cluster_centers}
