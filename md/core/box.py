"""The simulation box as a value type (paper Sec. II: Lees-Edwards; App. A: flat moving walls).

A :class:`Box` is (L, shear rate, current Lees-Edwards offset delta in [-L/2, L/2), boundary).
Positions live in [-L/2, L/2)^3; flow along y, gradient along z. Lees-Edwards: the periodic
image at z + L is displaced by delta along y and moves with +gamma-dot L along y, and delta
advances as gamma-dot L t (wrapped). As a triclinic cell: a = (L,0,0), b = (0,L,0),
c = (0, delta, L) (LAMMPS's yz tilt). The njit kernels behind :meth:`minimum_image` and
:meth:`wrap` are the ones the force and integrator kernels inline (md/core/_kernels.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from md.core import _kernels as K
from powdershear import ParameterError, check_choice, check_real

__all__ = ["Box", "BOUNDARIES"]

BOUNDARIES = ("periodic", "lees-edwards", "walls")
_MODES = {"periodic": K.MODE_PERIODIC, "lees-edwards": K.MODE_LEES_EDWARDS, "walls": K.MODE_WALLS}


def wrap_offset(delta: float, L: float) -> float:
    """delta reduced to [-L/2, L/2)."""
    d = delta - L * math.floor(delta / L + 0.5)
    return d - L if d >= 0.5 * L else d


@dataclass(frozen=True)
class Box:
    """Cubic box of side ``L`` with ``boundary`` in ("periodic", "lees-edwards", "walls").

    ``interaction_range`` (cutoff + skin) is checked against the minimum-image limit
    L >= 2 (r_c + skin) on construction (ParameterError otherwise).
    """

    L: float
    shear_rate: float = 0.0
    offset: float = 0.0
    boundary: str = "lees-edwards"
    interaction_range: float = 0.0

    def __post_init__(self):
        L = check_real("box_length", self.L, 0.0, lo_open=True)
        check_real("shear_rate", self.shear_rate)
        check_choice("boundary", self.boundary, BOUNDARIES)
        rng = check_real("interaction_range", self.interaction_range, 0.0)
        if L < 2.0 * rng:
            raise ParameterError("box_length", L, f">= 2 (cutoff + skin) = {2 * rng:g}",
                                 "box smaller than the minimum-image limit")
        off = check_real("offset", self.offset)
        if self.boundary != "lees-edwards":
            off = 0.0
        object.__setattr__(self, "L", L)
        object.__setattr__(self, "offset", wrap_offset(off, L))

    @property
    def mode(self) -> int:
        return _MODES[self.boundary]

    @property
    def volume(self) -> float:
        return self.L**3

    @property
    def wall_velocity(self) -> float:
        """Speed +-gamma-dot L/2 of the walls at z = +-L/2 (App. A)."""
        return 0.5 * self.shear_rate * self.L

    def advanced(self, dt: float) -> Box:
        """The box after a time dt: delta -> delta + gamma-dot L dt (Lees-Edwards only)."""
        if self.boundary != "lees-edwards":
            return self
        return replace(self, offset=self.offset + self.shear_rate * self.L * dt)

    def minimum_image(self, dr) -> tuple[np.ndarray, np.ndarray]:
        """Minimum images of separations r_i - r_j (shape (..., 3)), and the z-image index n
        (the image's velocity differs by n gamma-dot L e_y)."""
        a = np.ascontiguousarray(np.asarray(dr, dtype=np.float64).reshape(-1, 3))
        out = np.empty_like(a)
        n = np.empty(len(a))
        K.minimum_image_array(a, self.L, self.offset, self.mode, out, n)
        shape = np.shape(dr)
        return out.reshape(shape), n.reshape(shape[:-1])

    def wrap(self, positions, velocities) -> tuple[np.ndarray, np.ndarray, int]:
        """Copies of positions and velocities mapped into [-L/2, L/2)^3: crossing z = +-L/2
        shifts y by -+delta and v_y by -+gamma-dot L (Lees-Edwards), or reflects at the walls.
        Returns (positions, velocities, number of crossings)."""
        r = np.array(positions, dtype=np.float64).reshape(-1, 3)
        v = np.array(velocities, dtype=np.float64).reshape(-1, 3)
        if r.shape != v.shape:
            raise ParameterError("velocities", v.shape, f"the shape of positions {r.shape}")
        n = K.wrap_array(r, v, self.L, self.offset, self.shear_rate * self.L, self.mode)
        return r, v, int(n)

    def to_dict(self) -> dict:
        return dict(L=self.L, shear_rate=self.shear_rate, offset=self.offset,
                    boundary=self.boundary, interaction_range=self.interaction_range)
