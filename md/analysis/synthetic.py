"""Synthetic configurations with known structure, for tests, docs and the classifier's checks.

Particles are placed by Poisson sampling of a prescribed density field in the Lees-Edwards box
(the shape is defined through the minimum image of the sheared lattice a = (L,0,0), b = (0,L,0),
c = (0,delta,L), so shapes that cross the z boundary continue shifted by delta in y, as in a
real sheared system). Velocities are Maxwellian at temperature T plus the streaming profile
gamma-dot z e_y, or drawn from a user function.
"""

from __future__ import annotations

import numpy as np

from md.analysis._common import tanh_plate
from md.core.frame import Frame
from powdershear import ParameterError, check_choice, check_real

__all__ = ["PATTERN_SHAPES", "min_image", "sample_frame", "pattern_frame", "plate_frame"]

#: pattern name -> (shape, dense inside?, gas outside?)
PATTERN_SHAPES = {
    "uniform": ("uniform", True, False),
    "droplet+gas": ("sphere", True, True),
    "cylinder+gas": ("cylinder-x", True, True),
    "plate+gas": ("plate-z", True, True),
    "droplet": ("sphere", True, False),
    "cylinder": ("cylinder-x", True, False),
    "plate": ("plate-z", True, False),
    "inverse-cylinder": ("cylinder-y", False, False),
    "inverse-droplet": ("sphere", False, False),
}


def min_image(d: np.ndarray, L: float, delta: float) -> np.ndarray:
    """Minimum-image displacement in the Lees-Edwards box (approximate beyond L/2)."""
    d = np.array(d, dtype=float, copy=True)
    k = np.round(d[:, 2] / L)
    d[:, 2] -= k * L
    d[:, 1] -= k * delta
    d[:, 1] -= L * np.round(d[:, 1] / L)
    d[:, 0] -= L * np.round(d[:, 0] / L)
    return d


def _inside(shape: str, d: np.ndarray, size: float) -> np.ndarray:
    if shape == "sphere":
        return np.sum(d**2, axis=1) < size**2
    if shape == "cylinder-x":
        return d[:, 1] ** 2 + d[:, 2] ** 2 < size**2
    if shape == "cylinder-y":
        return d[:, 0] ** 2 + d[:, 2] ** 2 < size**2
    if shape == "plate-z":
        return np.abs(d[:, 2]) < size
    if shape == "plate-y":
        return np.abs(d[:, 1]) < size
    if shape == "plate-x":
        return np.abs(d[:, 0]) < size
    raise ParameterError("shape", shape, "sphere, cylinder-x, cylinder-y, plate-x/y/z")


def sample_frame(L: float, density_fn, n_max: float, seed: int = 0, temperature: float = 1.0,
                 shear_rate: float = 0.0, delta: float = 0.0, time: float = 0.0) -> Frame:
    """Poisson points with density density_fn(r) <= n_max (rejection sampling)."""
    rng = np.random.default_rng(seed)
    m = rng.poisson(n_max * L**3)
    r = rng.uniform(-0.5 * L, 0.5 * L, size=(m, 3))
    keep = rng.uniform(0, n_max, size=m) < density_fn(r)
    r = r[keep]
    v = rng.normal(0.0, np.sqrt(temperature), size=r.shape)
    v[:, 1] += shear_rate * r[:, 2]
    return Frame(r, v, L, shear_offset=delta, shear_rate=shear_rate, time=time)


def pattern_frame(pattern: str, L: float = 16.0, n_dense: float = 0.8, n_gas: float = 0.04,
                  fraction: float = 0.35, delta: float = 0.0, center=(0.0, 0.0, 0.0), seed: int = 0,
                  shape: str | None = None, temperature: float = 1.0, shear_rate: float = 0.0,
                  n_vacuum: float = 0.0) -> Frame:
    """One of the nine patterns of Fig. steady with the dense phase (or, for the inverse
    patterns, the vacancy) occupying the volume ``fraction`` of the box, centred at ``center``.

    ``n_vacuum`` is the density of the dilute phase of the isolated and inverse patterns.
    ``shape`` overrides the default shape (e.g. 'plate-y' for a plate normal to y).
    """
    pattern = check_choice("pattern", pattern, tuple(PATTERN_SHAPES))
    fraction = check_real("fraction", fraction, 0.01, 0.99)
    sh, dense_inside, gas = PATTERN_SHAPES[pattern]
    sh = shape or sh
    if sh == "uniform":  # a Poisson gas at density n_dense
        return sample_frame(L, lambda r: np.full(len(r), n_dense), n_dense, seed, temperature,
                            shear_rate, delta)
    vol = fraction * L**3
    if sh == "sphere":
        size = (3 * vol / (4 * np.pi)) ** (1 / 3)
    elif sh.startswith("cylinder"):
        size = np.sqrt(vol / (np.pi * L))
    else:
        size = 0.5 * vol / L**2
    outside = n_gas if gas else n_vacuum
    inside_n, outside_n = (n_dense, outside) if dense_inside else (outside, n_dense)
    c = np.asarray(center, dtype=float)

    def dens(r):
        ins = _inside(sh, min_image(r - c, L, delta), size)
        return np.where(ins, inside_n, outside_n)

    return sample_frame(L, dens, max(inside_n, outside_n), seed, temperature, shear_rate, delta)


def plate_frame(L: float = 16.0, n_l: float = 0.8, n_g: float = 0.05, h: float = 4.0, w: float = 1.0,
                z0: float = 0.0, delta: float = 0.0, seed: int = 0, temperature: float = 1.0,
                shear_rate: float = 0.0, plate_velocity=(0.0, 0.0, 0.0), velocity_fn=None) -> Frame:
    """A plate normal to z centred at z0 with the tanh profile of md.analysis.interface.

    Velocities: ``velocity_fn(rng, n)`` if given (fluctuations), else Maxwellian at T, plus the
    plate velocity for every particle and the streaming profile gamma-dot (z - z0) e_y measured
    from the plate centre (the plate is at rest in its own frame, up to plate_velocity).
    """
    rng = np.random.default_rng(seed)
    m = rng.poisson(max(n_l, n_g) * L**3)
    r = rng.uniform(-0.5 * L, 0.5 * L, size=(m, 3))
    dz = min_image(np.column_stack([np.zeros(m), np.zeros(m), r[:, 2] - z0]), L, delta)[:, 2]
    keep = rng.uniform(0, max(n_l, n_g), size=m) < tanh_plate(dz, n_l, n_g, h, w)
    r, dz = r[keep], dz[keep]
    if velocity_fn is None:
        v = rng.normal(0.0, np.sqrt(temperature), size=r.shape)
    else:
        v = np.asarray(velocity_fn(rng, len(r)), dtype=float)
    v = v + np.asarray(plate_velocity, dtype=float)
    v[:, 1] += shear_rate * dz
    # a particle whose minimum image lies across the z boundary carries the Lees-Edwards jump
    k = np.round((r[:, 2] - z0 - dz) / L)
    v[:, 1] += k * shear_rate * L
    return Frame(r, v, L, shear_offset=delta, shear_rate=shear_rate)


def sample_tracer(n: int, kappa: float, D: float, epsA: float, psi: float, shear_rate: float,
                  seed: int = 0) -> np.ndarray:
    """Exact samples (p_y, p_z) of max(f, 0) for the first-order model of kramers.analytic.

    In q = kappa p the density is f00 (1 + B), B = (a/3)(3 + q + q^2)(q_y sin psi - q_z cos psi)
    + (g/4)((q_y^2 - q_z^2) sin 2psi - 2 q_y q_z cos 2psi), |B| <= E(q) - 1 with
    E = 1 + a (3q + q^2 + q^3)/3 + g q^2/4. The radial envelope q exp(-q) E(q) is a mixture of
    Gamma(2..5) laws; a proposal is kept with probability max(1 + B, 0) / E.
    """
    rng = np.random.default_rng(seed)
    g = abs(shear_rate / (D * kappa**2))
    a = abs(epsA / kappa**4)
    w = np.array([1.0, 2.0 * a, 6.0 * (a / 3 + g / 4), 24.0 * a / 3])
    w = w / w.sum()
    out = []
    need = n
    while need > 0:
        m = int(need * 1.3) + 100
        shape = 2 + rng.choice(4, size=m, p=w)
        q = rng.gamma(shape, 1.0)
        phi = rng.uniform(0, 2 * np.pi, size=m)
        qy, qz = q * np.cos(phi), q * np.sin(phi)
        aa, gg = epsA / kappa**4, shear_rate / (D * kappa**2)
        B = (aa / 3 * (3 + q + q * q) * (qy * np.sin(psi) - qz * np.cos(psi))
             + gg / 4 * ((qy**2 - qz**2) * np.sin(2 * psi) - 2 * qy * qz * np.cos(2 * psi)))
        E = 1 + a * (3 * q + q**2 + q**3) / 3 + g * q**2 / 4
        keep = rng.uniform(size=m) * E < np.maximum(1 + B, 0)
        out.append(np.column_stack([qy[keep], qz[keep]]) / kappa)
        need -= int(keep.sum())
    return np.concatenate(out)[:n]
