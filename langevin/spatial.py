"""Tracers with positions: the paper's Eqs. EOM1-EOM2 with parameters that depend on z.

    dr = (p/m + gamma-dot z e_y) dt
    dp = (-mu F0(z) p/|p| - gamma_v p - gamma-dot p_z e_y) dt + sqrt(2 D(z)) dW

in physical (LJ reduced) units. The Coulomb friction acts only on the dense side z < z0
(``friction_force``; ``friction_force_gas`` on the other side, default 0), and D(z) is a tanh
profile of width ``interface_width`` between ``diffusion`` (dense) and ``diffusion_gas``. A
tracer that crosses the interface is followed; the run reports per-side moments, the time
fraction on each side, crossings and the histogram of z. Scheme: X(h/2) M(h) X(h/2) with X the
exact free flight and M the Strang step of :class:`langevin.schemes.ExactSplitting` with the
parameters (friction, drag, D) at the mid-step position (docs/langevin.md, "Positions").

With uniform parameters (same friction and D on both sides) the momentum statistics are those of
the momentum-only model at g = gamma-dot / (D kappa^2), nu = gamma_v / (D kappa^2) (tested).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from langevin import _kernels
from langevin._kernels import seed_streams
from langevin.limits import STEPS_MAX, TRACERS_MAX, check_work
from langevin.schemes import linear_flow
from powdershear import ParameterError, Scene, check_int, check_real, check_seed, param

__all__ = ["SpatialTracerScene", "SpatialResult", "integrate_spatial"]


@dataclass(frozen=True)
class SpatialTracerScene(Scene):
    """A tracer that may cross a dense/gas interface at z = z0 (physical units): Coulomb
    friction, diffusion and viscous drag that change across the interface over
    ``interface_width``, in the shear flow ``shear_rate``. Fields and presets as every
    :class:`powdershear.Scene` (``SpatialTracerScene.preset(name)``, ``.replace(...)``,
    ``python -m langevin scene``)."""

    KIND = "tracer-spatial"
    PRESETS = {
        "interface-crossing": (
            "Coulomb friction only on the dense side z < 0 (mu F0 = kappa D with the fitted "
            "kappa = 1.3, D = 5.2 of the interface tracer), D(z) dropping to 2.6 in the gas over "
            "a width of 1 sigma, gamma-dot* = 10^-0.2, viscous drag 0.5 in the gas; start at z = 0",
            dict(friction_force=1.3 * 5.2, friction_force_gas=0.0, diffusion=5.2,
                 diffusion_gas=2.6, interface_width=1.0, shear_rate=10**-0.2, drag_gas=0.5),
        ),
        "uniform": ("friction and D the same everywhere: reduces to the momentum-only model",
                    dict(friction_force=1.3 * 5.2, friction_force_gas=1.3 * 5.2, diffusion=5.2,
                         diffusion_gas=5.2, interface_width=0.0, shear_rate=0.0)),
    }

    friction_force: float = param(6.76, lo=0.0, hi=1e6, doc="mu F0 on the dense side z < z0",
                                  unit="force")
    friction_force_gas: float = param(0.0, lo=0.0, hi=1e6, doc="mu F0 on the gas side z >= z0",
                                      unit="force")
    diffusion: float = param(5.2, lo=1e-6, hi=1e6, doc="D on the dense side",
                             unit="momentum^2/time")
    diffusion_gas: float = param(5.2, lo=1e-6, hi=1e6, doc="D far on the gas side",
                                 unit="momentum^2/time")
    interface_z: float = param(0.0, lo=-1e6, hi=1e6, doc="interface position z0", unit="sigma")
    interface_width: float = param(1.0, lo=0.0, hi=1e6, doc="width of the tanh profile of D(z); 0: step",
                                   unit="sigma")
    shear_rate: float = param(0.0, lo=-1e6, hi=1e6, doc="gamma-dot", unit="1/time")
    viscous_drag: float = param(0.0, lo=0.0, hi=1e6, doc="gamma_v on the dense side", unit="1/time")
    drag_gas: float = param(0.0, lo=0.0, hi=1e6, doc="gamma_v on the gas side", unit="1/time")
    mass: float = param(1.0, lo=1e-6, hi=1e6, doc="tracer mass m", unit="mass")
    z_start: float = param(0.0, lo=-1e6, hi=1e6, doc="initial z of every tracer", unit="sigma")

    @property
    def uniform(self) -> bool:
        return (self.friction_force == self.friction_force_gas
                and self.diffusion == self.diffusion_gas and self.viscous_drag == self.drag_gas)


@dataclass
class SpatialResult:
    """What :func:`integrate_spatial` returns: per-side (``sides["dense"]``, ``sides["gas"]``)
    momentum moments with chunk standard errors and time fractions, the crossings per tracer,
    the z histogram (``z_bin_centers``, ``z_bin_counts``); :meth:`summary` is its JSON-able
    digest."""

    scheme: str
    model: str
    dt: float
    tracers: int
    steps: int
    burn_in: int
    seed: int
    sides: dict[str, dict[str, float]]
    crossings_per_tracer: float
    crossings_per_tracer_stderr: float
    tracer_steps_per_s: float
    seconds: float
    warnings: list[str]
    z_bin_edges: np.ndarray = field(repr=False, default=None)
    z_bin_counts: np.ndarray = field(repr=False, default=None)
    final_state: np.ndarray | None = field(default=None, repr=False)
    units: str = "physical (LJ reduced): p, t, z as in the scene"

    @property
    def z_bin_centers(self) -> np.ndarray:
        return 0.5 * (self.z_bin_edges[1:] + self.z_bin_edges[:-1])

    def summary(self) -> dict[str, Any]:
        keys = ["scheme", "model", "dt", "tracers", "steps", "burn_in", "sides",
                "crossings_per_tracer", "crossings_per_tracer_stderr", "tracer_steps_per_s",
                "seconds", "warnings", "units"]
        return {k: getattr(self, k) for k in keys}


def _ratio_se(num: np.ndarray, den: np.ndarray) -> tuple[float, float]:
    """Ratio estimator sum(num)/sum(den) over independent chunks and its standard error."""
    D = den.sum()
    if D <= 0:
        return float("nan"), float("nan")
    m = num.sum() / D
    n = num.size
    if n < 2:
        return float(m), float("nan")
    var = ((num - m * den) ** 2).sum() / D**2 * n / (n - 1)
    return float(m), float(math.sqrt(var))


def integrate_spatial(scene: SpatialTracerScene, tracers: int = 10000, steps: int = 1000,
                      dt: float = 0.01, seed: int = 0, burn_in: int | None = None,
                      chunks: int = 64, z_range: tuple[float, float] | None = None,
                      z_bins: int = 80, warn: bool = True) -> SpatialResult:
    """Integrate positions and momenta of tracers that may cross the interface.

    Tracers start at ``scene.z_start`` with p drawn from the local exponential law
    (kappa = friction / D) when the friction there is > 0, else from a Maxwellian of the
    dense-side temperature.

    Parameters
    ----------
    scene : SpatialTracerScene
        The z-dependent friction, diffusion and drag (physical units).
    tracers : int
        Number of independent tracers.
    steps : int
        Steps recorded.
    dt : float
        Time step (physical units).
    seed : int
        Seed of the per-tracer random streams.
    burn_in : int, optional
        Steps discarded first (default 0).
    chunks : int
        Tracers are split into this many chunks (the standard errors' batches).
    z_range : tuple of float, optional
        Range of the z histogram (default: the scene's).
    z_bins : int
        Bins of the z histogram.
    warn : bool
        Emit the run's warnings as ``RuntimeWarning``.

    Returns
    -------
    SpatialResult
        Per-side momentum moments, time fractions, crossings and the z histogram.

    Raises
    ------
    powdershear.ParameterError
        If ``scene`` is not a SpatialTracerScene, or on a value out of range.

    Examples
    --------
    >>> r = integrate_spatial(SpatialTracerScene.preset("interface-crossing"), tracers=200,
    ...                       steps=200, dt=0.002, seed=0)
    >>> sorted(r.sides)
    ['dense', 'gas']
    >>> r.crossings_per_tracer > 0
    True
    """
    if not isinstance(scene, SpatialTracerScene):
        raise ParameterError("scene", type(scene).__name__, "a SpatialTracerScene")
    dt = check_real("dt", dt, 0.0, 1e3, lo_open=True)
    n = check_int("tracers", tracers, 1, TRACERS_MAX)
    steps = check_int("steps", steps, 1, STEPS_MAX)
    seed = check_seed("seed", seed)
    burn = 0 if burn_in is None else check_int("burn_in", burn_in, 0, STEPS_MAX)
    check_work(n, burn + steps)
    notes = []
    for f, d, side in ((scene.friction_force, scene.diffusion, "dense"),
                       (scene.friction_force_gas, scene.diffusion_gas, "gas")):
        kick, noise = f * dt, math.sqrt(2 * d * dt)
        if kick > 0.5 * noise:
            notes.append(f"dt = {dt:g} is large for the friction on the {side} side: the friction "
                         f"kick {kick:.3g} exceeds half the noise kick {noise:.3g}")
    if warn:
        for m in notes:
            warnings.warn(m, UserWarning, stacklevel=2)
    bounds = np.round(np.linspace(0, n, min(chunks, n) + 1)).astype(np.int64)
    C = bounds.size - 1
    rng = np.empty((n, 2), dtype=np.uint64)
    seed_streams(seed, 0, rng)
    py, pz = np.empty(n), np.empty(n)
    _kernels.init_exponential(py, pz, rng)  # exp(-|q|), q = kappa p
    z0 = scene.z_start
    f0 = scene.friction_force if z0 < scene.interface_z else scene.friction_force_gas
    d0 = scene.diffusion if z0 < scene.interface_z else scene.diffusion_gas
    if f0 > 0:
        kappa = f0 / d0
        py /= kappa
        pz /= kappa
    else:  # Maxwellian at the dense-side temperature T = 3/(m kappa^2): Gamma(2) -> Rayleigh
        kappa = max(scene.friction_force, 1e-12) / scene.diffusion
        t = 3.0 / (scene.mass * kappa**2)
        r = np.sqrt(py**2 + pz**2)
        u = np.where(r > 0, 1 - np.exp(-r) * (1 + r), 0.0)  # Gamma(2) CDF -> uniform
        rad = np.sqrt(-2.0 * np.log1p(-np.clip(u, 0, 1 - 1e-16)) * scene.mass * t)
        ang = np.arctan2(pz, py)
        py, pz = rad * np.cos(ang), rad * np.sin(ang)
    y = np.zeros(n)
    z = np.full(n, z0)
    lin = linear_flow(dt, scene.shear_rate, scene.viscous_drag, diffusion=1.0)
    lin_gas = linear_flow(dt, scene.shear_rate, scene.drag_gas, diffusion=1.0)
    if z_range is None:
        z_range = (scene.interface_z - 20.0, scene.interface_z + 20.0)
    zlo, zhi = float(z_range[0]), float(z_range[1])
    if not zhi > zlo:
        raise ParameterError("z_range", z_range, "(lo, hi) with hi > lo")
    sums = np.zeros((C, 2, 7))
    cross = np.zeros(C, dtype=np.int64)
    hzh = np.zeros((C, check_int("z_bins", z_bins, 1)), dtype=np.int64)
    args = (scene.shear_rate, scene.mass, scene.friction_force, scene.friction_force_gas,
            scene.interface_z, scene.diffusion, scene.diffusion_gas, scene.interface_width, lin,
            lin_gas)
    _kernels.run_spatial(py[:1].copy(), pz[:1].copy(), y[:1].copy(), z[:1].copy(), rng[:1].copy(),
                         np.array([0, 1], dtype=np.int64), dt, *args, 0, 1, zlo, zhi,
                         np.zeros((1, 2, 7)), np.zeros(1, dtype=np.int64),
                         np.zeros((1, 1), dtype=np.int64))
    t0 = time.perf_counter()
    _kernels.run_spatial(py, pz, y, z, rng, bounds, dt, *args, burn, steps, zlo, zhi, sums, cross,
                         hzh)
    seconds = time.perf_counter() - t0
    sides = {}
    total_count = sums[:, :, 0].sum()
    for s, name in ((0, "dense"), (1, "gas")):
        cnt = sums[:, s, 0]
        frac, frac_se = _ratio_se(cnt, np.diff(bounds).astype(float) * steps)
        d = {"time_fraction": frac, "time_fraction_stderr": frac_se}
        for k, key in ((1, "mean_abs_p"), (2, "mean_p2"), (3, "mean_py_pz"), (4, "mean_py2"),
                       (5, "mean_pz2"), (6, "mean_z")):
            m, se = _ratio_se(sums[:, s, k], cnt)
            d[key], d[key + "_stderr"] = m, se
        sides[name] = d
    del total_count
    cpt, cpt_se = _ratio_se(cross.astype(float), np.diff(bounds).astype(float))
    model = ("momentum + positions, " + ("uniform parameters" if scene.uniform else
             f"Coulomb friction {scene.friction_force:g} for z < {scene.interface_z:g}, "
             f"{scene.friction_force_gas:g} beyond; D(z) from {scene.diffusion:g} to "
             f"{scene.diffusion_gas:g} over width {scene.interface_width:g}"))
    return SpatialResult(
        scheme="ExactSplitting+free flight (X M X)", model=model, dt=dt, tracers=n, steps=steps,
        burn_in=burn, seed=seed, sides=sides, crossings_per_tracer=cpt,
        crossings_per_tracer_stderr=cpt_se,
        tracer_steps_per_s=n * (burn + steps) / seconds if seconds > 0 else float("inf"),
        seconds=seconds, warnings=notes, z_bin_edges=np.linspace(zlo, zhi, hzh.shape[1] + 1),
        z_bin_counts=hzh.sum(axis=0), final_state=np.stack([y, z, py, pz], axis=1))
