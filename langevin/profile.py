"""Tracers that move in z through tabulated profiles (the spatially resolved interface model).

Physical units (m = 1). A tracer has a position z (the distance from the interface, positive
into the gas) and a velocity (v_y, v_z) in the rest frame of the plate::

    dz   = v_z dt
    dv   = [-mu F0(z) w/|w| - gamma(z) w + F(z) e_z] dt + sqrt(2 D(z)) dW,     w = v - V(z) e_y

so the friction acts on the velocity relative to the local mean flow V(z). A tracer that moves
through the flow gradient sees its relative velocity change by -V'(z) v_z dt: this is the shear
term of the paper's model, with the local shear rate, and the transport through the density and
temperature profiles is what the paper's gradient term approximates. The walls at ``lo`` and ``hi``
reflect a tracer (z -> mirror image, w -> -w: the image rotated by pi about x, the symmetry that
pools the two interfaces of a plate; ``hi`` is the middle of the gas, ``lo`` the middle of the
plate).

The coefficients are tables on a uniform grid (linear interpolation). :func:`closure_tables`
builds them from measured profiles with a stated closure (docs/analysis.md).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from langevin._profile_kernels import run_profile_tracers
from powdershear import ParameterError, check_int, check_real

__all__ = ["ProfileTables", "closure_tables", "run_tracers"]


@dataclass
class ProfileTables:
    """Coefficient tables on the grid s0 + ds * arange(n): friction mu F0, diffusion D, mean
    force F, flow V; walls lo, hi; and the density n used to place the tracers."""

    s0: float
    ds: float
    friction: np.ndarray
    drag: np.ndarray
    diffusion: np.ndarray
    force: np.ndarray
    flow: np.ndarray
    density: np.ndarray
    lo: float
    hi: float
    info: dict = field(default_factory=dict)

    @property
    def s(self) -> np.ndarray:
        return self.s0 + self.ds * np.arange(len(self.friction))


def _smooth(y, width_bins: float):
    if width_bins <= 0:
        return np.asarray(y, float)
    k = np.arange(-int(3 * width_bins) - 1, int(3 * width_bins) + 2)
    w = np.exp(-0.5 * (k / width_bins) ** 2)
    w /= w.sum()
    yp = np.pad(np.asarray(y, float), len(k) // 2, mode="edge")
    return np.convolve(yp, w, mode="valid")


def closure_tables(s, density, flow, t_yy, t_zz, relaxation: float, smooth: float = 0.5,
                   exponent: float = 1.0, drag_share: float = 0.0) -> ProfileTables:
    """Tables from measured profiles n(s), V(s), T_yy(s), T_zz(s) on a uniform grid s.

    Closure: the local tracer temperature T = (T_yy + T_zz)/2 fixes kappa^2 = 3/(m T) (the 2D
    exponential exp(-kappa |p|) has <p_y^2> = 3/kappa^2); the relaxation rate is
    Gamma(s) = ``relaxation`` (n T^(1/2) / (n T^(1/2))_plate)^exponent (collision frequency ~
    density times thermal speed; ``relaxation`` is its value in the middle of the plate), so
    D = 2 Gamma / kappa^2 (the relaxation time of the Coulomb model is <|p|>/(mu F0) =
    2/(kappa^2 D)) and mu F0 = kappa D; the mean force F = (1/n) d(n T_zz)/ds holds the
    measured density profile (the z-momentum balance of a steady profile). Profiles are smoothed
    with a Gaussian of ``smooth`` sigma before the derivative.

    ``drag_share`` = beta in [0, 1] moves a share of the relaxation into a viscous drag:
    gamma = beta Gamma, D = Gamma T (beta + (1 - beta) 2/3), mu F0 = (1 - beta) kappa D. Both ends
    are exact (beta = 0: the Coulomb law exp(-kappa |w|) with per-component variance T; beta = 1:
    the Ornstein-Uhlenbeck law, a Maxwellian of temperature T); in between it interpolates.
    """
    s = np.asarray(s, float)
    if s.ndim != 1 or len(s) < 4 or not np.allclose(np.diff(s), s[1] - s[0], rtol=1e-6):
        raise ParameterError("s", "grid", "a uniform grid of >= 4 points")
    relaxation = check_real("relaxation", relaxation, 0.0, lo_open=True)
    ds = float(s[1] - s[0])
    wb = smooth / ds
    n = np.maximum(_smooth(density, wb), 1e-12)
    V = _smooth(flow, wb)
    tyy, tzz = (np.maximum(_smooth(t, wb), 1e-6) for t in (t_yy, t_zz))
    T = 0.5 * (tyy + tzz)
    kappa2 = 3.0 / T
    rate = n * np.sqrt(T)
    beta = check_real("drag_share", drag_share, 0.0, 1.0)
    gam = relaxation * (rate / rate[0]) ** exponent
    D = gam * T * (beta + (1.0 - beta) * 2.0 / 3.0)
    mu = (1.0 - beta) * np.sqrt(kappa2) * D
    drag = beta * gam
    F = np.gradient(n * tzz, ds) / n
    return ProfileTables(float(s[0]), ds, mu, drag, D, F, V, n, float(s[0]), float(s[-1]),
                         info={"closure": "kappa^2 = 3/T, Gamma ~ n T^(1/2), F = (n T_zz)'/n",
                               "relaxation": relaxation, "exponent": exponent, "smooth": smooth,
                               "drag_share": beta, "temperature": T})


def run_tracers(tables: ProfileTables, tracers: int = 20000, time_units: float = 40.0,
                burn_time: float = 10.0, dt: float | None = None, sample_every: float = 0.2,
                seed: int = 0) -> dict:
    """Run the tracers; return {"samples": (K, N, 3) float array of (z, v_y, v_z), "dt", ...}.

    Tracers start at positions drawn from the density table, with velocities from the local
    Maxwellian of the closure temperature around the flow. ``dt`` default: 0.1 over the
    largest relaxation rate (mu F0)^2 / (2 D) + gamma of the tables, at most 0.01.
    """

    tracers = check_int("tracers", tracers, 1, 10**8)
    time_units = check_real("time_units", time_units, 0.0, lo_open=True)
    burn_time = check_real("burn_time", burn_time, 0.0)
    t = tables
    rate = t.friction**2 / (2.0 * t.diffusion) + t.drag
    if dt is None:
        dt = min(0.01, 0.1 / float(rate.max()))
    dt = check_real("dt", dt, 0.0, lo_open=True)
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(t.density)
    cdf /= cdf[-1]
    z = np.interp(rng.uniform(size=tracers), cdf, t.s)
    z = np.clip(z, t.lo, t.hi)
    Tloc = np.interp(z, t.s, t.info["temperature"])
    vy = np.interp(z, t.s, t.flow) + rng.normal(size=tracers) * np.sqrt(Tloc)
    vz = rng.normal(size=tracers) * np.sqrt(Tloc)
    steps = int(math.ceil((time_units + burn_time) / dt))
    burn = int(round(burn_time / dt))
    every = max(int(round(sample_every / dt)), 1)
    k = (steps - burn + every - 1) // every
    out = np.zeros((k, tracers, 3))
    t0 = time.perf_counter()
    got = run_profile_tracers(z, vy, vz, t.s0, t.ds, t.friction, t.drag, t.diffusion, t.force, t.flow,
                              t.lo, t.hi, steps, dt, burn, every, seed, out)
    sec = time.perf_counter() - t0
    return {"samples": out[:got], "dt": dt, "steps": steps, "seconds": sec, "tracers": tracers,
            "tracer_steps_per_s": tracers * steps / max(sec, 1e-9), "seed": seed,
            "time_units": time_units, "burn_time": burn_time}
