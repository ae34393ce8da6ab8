"""One configuration of the sheared system: what analysis, writers and readers exchange.

Conventions (the paper's): cubic box of side L with positions in [-L/2, L/2)^3; flow along y,
gradient along z, vorticity along x; the streaming velocity is gamma-dot z e_y (zero at z = 0,
+-gamma-dot L/2 at the boundaries). Lees-Edwards: the periodic image at z + L is displaced by
``shear_offset`` (delta, kept in [-L/2, L/2)) along y and moves with +gamma-dot L along y. As a
triclinic cell this is a = (L, 0, 0), b = (0, L, 0), c = (0, delta, L), i.e. LAMMPS's yz tilt.
Velocities are lab-frame (Newtonian dynamics, no SLLOD).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from powdershear import ParameterError

__all__ = ["Frame"]


@dataclass
class Frame:
    positions: np.ndarray
    velocities: np.ndarray
    box_length: float
    shear_offset: float = 0.0
    shear_rate: float = 0.0
    time: float = 0.0
    step: int = 0
    ids: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float64)
        self.velocities = np.ascontiguousarray(self.velocities, dtype=np.float64)
        if self.positions.ndim != 2 or self.positions.shape[1] != 3:
            raise ParameterError("positions", self.positions.shape, "an array of shape (N, 3)")
        if self.velocities.shape != self.positions.shape:
            raise ParameterError("velocities", self.velocities.shape,
                                 f"the shape of positions {self.positions.shape}")
        if not (np.isfinite(self.box_length) and self.box_length > 0):
            raise ParameterError("box_length", self.box_length, "a finite number > 0")

    @property
    def N(self) -> int:
        return len(self.positions)

    @property
    def density(self) -> float:
        return self.N / self.box_length**3

    def peculiar_velocities(self) -> np.ndarray:
        """Velocities minus the imposed streaming profile gamma-dot z e_y."""
        u = self.velocities.copy()
        u[:, 1] -= self.shear_rate * self.positions[:, 2]
        return u
