"""The per-frame series the steady-window rule watches (md.analysis.steady).

For a coexistence state four numbers say whether the run has stopped drifting: the density of the
dense phase and of the gas (from the pattern classifier's dense and far-dilute cells), the gas
temperature, and the potential energy per particle (the run driver records it with each
segment). The gas temperature is T_yy of the gas: the variance of v_y about the mean v_y of its
z layer (1 sigma layers in the frame of the dense cluster, so the shear profile is removed),
over the layers whose density is in the lowest quarter of the frame's range.
"""

from __future__ import annotations

import math

import numpy as np

from md.analysis._common import as_frame
from md.analysis.profiles import reference_coordinates

__all__ = ["SERIES", "gas_temperature", "frame_series"]

#: names of the series, in the order the report plots them
SERIES = ("dense_density", "gas_density", "gas_temperature", "potential_energy_per_particle")


def gas_temperature(frame, layer: float = 1.0) -> float:
    """T_yy of the gas layers of one frame (module docstring); nan without a gas (fewer than 20
    gas particles)."""
    f = as_frame(frame)
    L = f.box_length
    s, _, v, _ = reference_coordinates(f, "cluster", comoving=True)
    nb = max(int(round(L / layer)), 4)
    idx = np.clip(((s + 0.5 * L) / L * nb).astype(int), 0, nb - 1)
    counts = np.bincount(idx, minlength=nb).astype(float)
    lo, hi = counts.min(), counts.max()
    gas_layers = counts <= lo + 0.25 * (hi - lo)
    sel = gas_layers[idx]
    if sel.sum() < 20:
        return math.nan
    vy = v[sel, 1]
    ids = idx[sel]
    mean = np.bincount(ids, weights=vy, minlength=nb) / np.maximum(np.bincount(ids, minlength=nb), 1)
    return float(np.mean((vy - mean[ids]) ** 2))


def frame_series(frame, classification) -> dict:
    """dense_density, gas_density (from ``classification``, a PhaseResult of this frame; nan
    where it has no dense/dilute split) and gas_temperature of one frame."""
    d = classification.details
    return {"dense_density": float(d.get("dense_density", math.nan)),
            "gas_density": float(d.get("gas_density", math.nan)),
            "gas_temperature": gas_temperature(frame)}
