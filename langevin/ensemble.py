"""Tracer ensembles of the paper's stochastic model (Sec. III B, Eqs. EOM1-EOM2): one entry
point, :func:`integrate`, returning an :class:`EnsembleResult`.

Momentum-only model (dimensionless, kramers.scene; docs/units.md)::

    dq = (-q/|q| - nu q - g q_z e_y) dtau + sqrt(2) dW

Exact steady energy balance (multiply the Fokker-Planck equation by q^2 and integrate;
generator L q^2 = 2 q.b(q) + 4)::

    d<q^2>/dtau = -2 <|q|> - 2 nu <q^2> - 2 g <q_y q_z> + 4 = 0
    =>  <|q|> + nu <q^2> + g <q_y q_z> = 2

(the paper's Eq. (balance) without the viscous term, in physical units). Its residual is
reported with a standard error. The same identity gives a control-variate estimator of <q^2>
(``mean_q2_cv``): <q^2> - beta (residual), beta fitted across chunks; it has the bias of the
scheme in <q^2> minus beta times the (much smaller, for the splitting) bias of the balance.

A spatial scene (positions, z-dependent friction and diffusion) is integrated by
:func:`langevin.spatial.integrate_spatial`; :func:`integrate` dispatches to it.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kramers.scene import TracerParams, TracerScene
from langevin import _kernels
from langevin._kernels import seed_streams
from langevin.estimators import (
    Z_DRIFT,
    Histogram,
    batch_statistics,
    drift_evidence,
    tail_evidence,
)
from langevin.limits import DT_MAX, STEPS_MAX, TRACERS_MAX, check_work
from langevin.schemes import Scheme, get_scheme, linear_flow
from langevin.spatial import SpatialTracerScene, integrate_spatial
from powdershear import ParameterError, check_choice, check_int, check_real, check_seed

__all__ = ["Save", "EnsembleResult", "integrate", "model_params", "large_step_warning",
           "DEFAULT_CHUNKS"]

DEFAULT_CHUNKS = 64
_OBS = ["mean_abs_q", "mean_q2", "mean_qy_qz", "mean_qy", "mean_qz", "mean_qy2", "mean_qz2",
        "mean_qy4", "mean_qz4", "mean_q4", "mean_qy2_qz2"]


@dataclass(frozen=True)
class Save:
    """What to record besides the moments (diffrax ``SaveAt`` style).

    Parameters
    ----------
    histograms : bool
        Record histograms of (q_y, q_z) on [-q_max, q_max]^2, the marginals on the same edges and
        |q| on [0, q_max].
    bins : int
        Bins per axis.
    q_max : float, optional
        Range of the histograms (default 12 + 40 |g|, at most 200).
    every : int, optional
        Sample every ``every`` steps of the averaging window (default every 0.5 tau, i.e.
        round(0.5 / dt) steps, at least 1: the samples are correlated over ~5 tau anyway, and
        binning four histograms costs about half a step).
    batches : int
        Even number of batches of the stationarity test.

    Raises
    ------
    powdershear.ParameterError
        On a value out of range.

    Examples
    --------
    >>> Save(bins=20).bins
    20
    """

    histograms: bool = True
    bins: int = 60
    q_max: float | None = None
    every: int | None = None
    batches: int = 32

    def __post_init__(self):
        check_int("bins", self.bins, 1, 2000)
        if self.every is not None:
            check_int("every", self.every, 1)
        check_int("batches", self.batches, 2, 4096)
        if self.batches % 2:
            raise ParameterError("batches", self.batches, "an even integer >= 2")
        if self.q_max is not None:
            check_real("q_max", self.q_max, 0.0, 1e4, lo_open=True)


@dataclass
class EnsembleResult:
    """Moments with standard errors, autocorrelation times, histograms, energy balance and
    stationarity evidence of one ensemble run (all in the dimensionless units of kramers.scene:
    q = kappa p, tau = D kappa^2 t), as :func:`integrate` returns it.

    ``moments`` maps ``mean_abs_q``, ``mean_q2``, ``mean_qy_qz``, ... to their values, each with
    its ``*_stderr``; ``statistics`` holds, per moment, the chunk and blocking standard errors
    and the integrated autocorrelation time; :meth:`summary` is the JSON-able digest that
    ``python -m langevin run --json`` prints.
    """

    scheme: str
    weak_order: float
    model: str
    g: float
    nu: float
    dt: float
    tracers: int
    steps: int
    burn_in: int
    seed: int
    chunks: int
    moments: dict[str, float]
    statistics: dict[str, dict]
    autocorrelation_times: dict[str, float]
    energy_balance: dict[str, float]
    stationary: bool
    steady_state_exists: bool
    drift: dict[str, Any]
    tail: dict[str, Any]
    tracer_steps_per_s: float
    seconds: float
    warnings: list[str]
    histograms: dict[str, Histogram] = field(default_factory=dict, repr=False)
    final_q: np.ndarray | None = field(default=None, repr=False)
    units: str = "dimensionless: q = kappa p, tau = D kappa^2 t"
    resolution: dict[str, Any] = field(default_factory=dict)

    @property
    def hist2d(self) -> Histogram:
        return self.histograms["qy_qz"]

    def marginal(self, axis: str) -> Histogram:
        """Marginal histogram along ``axis`` = 'y' or 'z' (or 'r' for |q|)."""
        key = {"y": "qy", "z": "qz", "r": "abs_q"}.get(axis)
        if key is None:
            raise ParameterError("axis", axis, "one of y, z, r")
        return self.histograms[key]

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (no histograms)."""
        keys = ["scheme", "weak_order", "model", "g", "nu", "dt", "tracers", "steps", "burn_in",
                "chunks", "moments", "autocorrelation_times", "energy_balance", "stationary",
                "steady_state_exists", "resolution", "drift", "tail", "tracer_steps_per_s",
                "seconds", "warnings", "units"]
        return {k: getattr(self, k) for k in keys}

    def histogram_arrays(self) -> dict[str, np.ndarray]:
        """Flat arrays for ``atomic_savez``: <name>_bin_edges[_axis], <name>_bin_counts."""
        out = {}
        for name, h in self.histograms.items():
            for i, e in enumerate(h.bin_edges):
                out[f"{name}_bin_edges_{i}"] = e
            out[f"{name}_bin_counts"] = h.bin_counts
        return out


def model_params(scene_or_params: Any) -> TracerParams:
    """Reduce a TracerScene (or accept TracerParams, or a dict with g/nu) to TracerParams."""
    if isinstance(scene_or_params, TracerScene):
        return scene_or_params.dimensionless()
    if isinstance(scene_or_params, TracerParams):
        return scene_or_params
    if isinstance(scene_or_params, dict):
        return TracerParams(**scene_or_params)
    raise ParameterError("scene", type(scene_or_params).__name__,
                         "a TracerScene, TracerParams, a dict of g/nu, or a SpatialTracerScene")


def large_step_warning(dt: float, nu: float = 0.0) -> str | None:
    """The friction kick dtau against the noise kick of one step: sqrt(2 dtau), or with drag
    the Ornstein-Uhlenbeck spread sqrt((1 - exp(-2 nu dtau)) / nu) (ratio sqrt(dtau/2) at nu = 0)."""
    noise = math.sqrt(-math.expm1(-2.0 * nu * dt) / nu) if nu > 0 else math.sqrt(2.0 * dt)
    ratio = dt / noise
    if ratio > 0.5:
        limit = 0.5 if nu * 0.5 < 1 else 0.5 / math.sqrt(nu)  # ratio 0.5 (approximately)
        return (f"dt = {dt:g} is large for the Coulomb friction: the friction kick dtau = {dt:g} "
                f"exceeds half the noise kick {noise:.3g} (ratio {ratio:.2f} > 0.5"
                + (f" at nu = {nu:g}" if nu > 0 else ", i.e. dtau > 0.5") + "); the jump of the drift "
                "at q = 0 is resolved poorly and the bias grows quickly (docs/langevin.md); use "
                f"dtau <= {limit:.2g}")
    return None


#: The ensemble resolves the state when the r.m.s. momentum sqrt(<q^2>) is at least this many
#: friction kicks dtau (Coulomb friction moves |q| by dtau per step: a state narrower than one
#: kick is the step's artefact, e.g. every tracer pinned at q = 0 at large nu dtau) ...
RESOLVE_KICKS = 1.0
#: ... and the relative standard errors of <|q|> and <q^2> are finite and at most this
#: (exactly 0 +- 0 has none)
RELATIVE_STDERR_MAX = 0.5


def resolution(moments: dict[str, float], dt: float) -> dict[str, Any]:
    """Whether the ensemble resolved the state (docs/langevin.md, "What stationary means"):
    ``resolved``, the r.m.s. momentum against the friction kick, the relative standard errors,
    and ``reason`` (empty when resolved)."""
    q2 = float(moments.get("mean_q2", float("nan")))
    rms = math.sqrt(q2) if math.isfinite(q2) and q2 > 0 else 0.0
    rel = {}
    for k in ("mean_abs_q", "mean_q2"):
        m, se = float(moments.get(k, float("nan"))), float(moments.get(k + "_stderr", float("nan")))
        rel[k] = abs(se / m) if (m != 0 and math.isfinite(m) and math.isfinite(se)) else float("nan")
    reasons = []
    bad = [k for k, r in rel.items() if not (math.isfinite(r) and r <= RELATIVE_STDERR_MAX)]
    if bad:
        reasons.append("no usable standard error of " + ", ".join(
            f"{k} = {moments.get(k, float('nan')):.3g} +- {moments.get(k + '_stderr', float('nan')):.2g}"
            for k in bad))
    if rms < RESOLVE_KICKS * dt:
        reasons.append(f"the r.m.s. momentum sqrt(<q^2>) = {rms:.3g} is below the friction kick "
                       f"dtau = {dt:g} of one step: the step does not resolve the state; use "
                       "a smaller dt")
    return {"resolved": not reasons, "rms_q": rms, "friction_kick": float(dt),
            "kicks_needed": RESOLVE_KICKS, "relative_stderr": rel,
            "relative_stderr_max": RELATIVE_STDERR_MAX, "reason": "; ".join(reasons)}


def _n_batches(steps: int, wanted: int) -> int:
    """The largest even number of batches <= wanted (and >= 8) that divides ``steps``; else
    ``wanted`` (or fewer) batches with the remainder of the steps added to the burn-in."""
    for b in range(wanted, 7, -2):
        if steps % b == 0:
            return b
    return max(2, min(wanted, steps - steps % 2))


def _chunk_bounds(n: int, chunks: int) -> np.ndarray:
    c = min(chunks, n)
    return np.round(np.linspace(0, n, c + 1)).astype(np.int64)


def default_burn_in(dt: float) -> int:
    """ceil(20 / dt) steps (20 time units), refused when that is more than STEPS_MAX."""
    burn = math.ceil(20.0 / dt)
    if burn > STEPS_MAX:
        raise ParameterError("dt", dt, f">= {20.0 / STEPS_MAX:g} (or give burn_in)",
                             f"the default burn-in ceil(20/dt) = {burn:.3g} steps")
    return burn


def integrate(scene_or_params: Any, scheme: Scheme | str = "strang", tracers: int = 10000,
              steps: int = 1000, dt: float = 0.1, seed: int = 0, burn_in: int | None = None,
              save: Save | None = None, init: str = "exponential", chunks: int = DEFAULT_CHUNKS,
              q0: np.ndarray | None = None, warn: bool = True) -> EnsembleResult:
    """Run ``tracers`` independent tracers for ``burn_in + steps`` steps of size ``dt``.

    The same ``seed`` gives bitwise the same result whatever the number of numba threads
    (per-tracer streams, fixed chunks of tracers).

    Parameters
    ----------
    scene_or_params : kramers.scene.TracerScene or kramers.scene.TracerParams or SpatialTracerScene
        The model; a :class:`~langevin.spatial.SpatialTracerScene` is handed to
        :func:`langevin.spatial.integrate_spatial`.
    scheme : Scheme or str
        ``"strang"`` (:class:`~langevin.schemes.ExactSplitting`, default), ``"lie"`` or ``"em"``.
    tracers : int
        Number of independent tracers.
    steps : int
        Steps of the averaging window.
    dt : float
        Step in dimensionless time tau = D kappa^2 t.
    seed : int
        Seed of the per-tracer random streams.
    burn_in : int, optional
        Steps discarded first (default ceil(20 / dt)).
    save : Save, optional
        What to record besides the moments (default :class:`Save`).
    init : {"exponential", "zero"}
        Initial law: exp(-|q|)/(2 pi), or q = 0.
    chunks : int
        Tracers are split into this many chunks (the standard errors' batches).
    q0 : numpy.ndarray, optional
        Initial momenta, shape (tracers, 2); overrides ``init``.
    warn : bool
        Emit the run's warnings (step too large, not stationary) as ``RuntimeWarning``.

    Returns
    -------
    EnsembleResult
        Moments with standard errors, histograms, energy balance and stationarity.

    Raises
    ------
    powdershear.ParameterError
        On a value out of range (``dt``, ``tracers``, ``steps``, too much work in total).

    Examples
    --------
    The free tracer (g = nu = 0) has <q^2> = 6:

    >>> from kramers.scene import TracerScene
    >>> r = integrate(TracerScene.preset("free"), tracers=2000, steps=200, dt=0.1, seed=1)
    >>> abs(r.moments["mean_q2"] - 6.0) < 5 * r.moments["mean_q2_stderr"]
    True
    >>> r.stationary
    True
    """

    if isinstance(scene_or_params, SpatialTracerScene):
        return integrate_spatial(scene_or_params, tracers=tracers, steps=steps, dt=dt, seed=seed,
                                 burn_in=burn_in, chunks=chunks, warn=warn)
    sch = get_scheme(scheme)
    p = model_params(scene_or_params)
    g, nu = p.g, p.nu
    dt = check_real("dt", dt, 0.0, DT_MAX, lo_open=True)
    n = check_int("tracers", tracers, 1, TRACERS_MAX)
    steps = check_int("steps", steps, 2, STEPS_MAX)
    seed = check_seed("seed", seed)
    chunks = check_int("chunks", chunks, 1, 65536)
    burn = default_burn_in(dt) if burn_in is None else check_int("burn_in", burn_in, 0, STEPS_MAX)
    check_work(n, burn + steps)
    save = save or Save()
    init = check_choice("init", init, ["exponential", "zero"])
    notes = []
    w = large_step_warning(dt, nu)
    if w:
        notes.append(w)
    steady = bool(nu > 0 or g == 0)
    if not steady:
        notes.append("nu = 0 and g != 0: the model has no steady state (docs/langevin.md 'Shear without "
                     "viscous drag'); averages are at best quasi-steady and stationary is false")
    if p.a != 0:
        notes.append(f"gradient term a = {p.a:g} ignored: it needs positions "
                     "(use langevin.spatial.SpatialTracerScene)")
    if warn:
        for m in notes:
            warnings.warn(m, UserWarning, stacklevel=2)

    n_batches = _n_batches(steps, save.batches)
    batch_len = steps // n_batches
    burn += steps - n_batches * batch_len  # remainder goes to the burn-in
    window = n_batches * batch_len
    q_max = save.q_max if save.q_max is not None else min(12.0 + 40.0 * abs(g), 200.0)
    nbins = save.bins if save.histograms else 1
    every = save.every if save.every is not None else max(1, round(0.5 / dt))
    if not save.histograms:
        every = window + 1
    bounds = _chunk_bounds(n, chunks)
    C = bounds.size - 1
    sizes = np.diff(bounds)

    rng = np.empty((n, 2), dtype=np.uint64)
    seed_streams(seed, 0, rng)
    if q0 is not None:
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (n, 2) or not np.all(np.isfinite(q0)):
            raise ParameterError("q0", f"array of shape {q0.shape}", f"finite, shape ({n}, 2)")
        qy, qz = q0[:, 0].copy(), q0[:, 1].copy()
    elif init == "exponential":
        qy, qz = np.empty(n), np.empty(n)
        _kernels.init_exponential(qy, qz, rng)
    else:
        qy, qz = np.zeros(n), np.zeros(n)

    lin = linear_flow(dt, g, nu) if sch.code != 0 else np.zeros(5)
    sums = np.zeros((C, n_batches, _kernels.N_OBS))
    h2 = np.zeros((C, nbins, nbins), dtype=np.int64)
    hy = np.zeros((C, nbins), dtype=np.int64)
    hz = np.zeros((C, nbins), dtype=np.int64)
    hr = np.zeros((C, nbins), dtype=np.int64)
    r_mid = np.zeros(n)
    r_end = np.zeros(n)
    _warm_up(sch.code)
    t0 = time.perf_counter()
    _kernels.run_momentum((qy, qz, rng), bounds, (sch.code, float(dt), float(g), float(nu), lin),
                          (int(burn), int(n_batches), int(batch_len), int(every)),
                          (float(q_max), float(q_max)), (sums, h2, hy, hz, hr, r_mid, r_end))
    seconds = time.perf_counter() - t0
    rate = n * (burn + window) / seconds if seconds > 0 else float("inf")

    # ---- estimators ---------------------------------------------------------------------
    counts = sizes * batch_len  # samples per cell
    total = sums.sum(axis=(0, 1)) / (n * window)
    one_var = {
        "mean_abs_q": total[1] - total[0] ** 2,
        "mean_q2": total[9] - total[1] ** 2,
        "mean_qy_qz": total[10] - total[2] ** 2,
        "mean_qy2": total[7] - total[5] ** 2,
        "mean_qz2": total[8] - total[6] ** 2,
        "mean_qy": total[5] - total[3] ** 2,
        "mean_qz": total[6] - total[4] ** 2,
    }
    stats = {}
    for k, name in enumerate(_OBS):
        stats[name] = batch_statistics(sums[:, :, k], sizes, batch_len, dt, one_var.get(name))
    resid_cells = sums[:, :, 0] + nu * sums[:, :, 1] + g * sums[:, :, 2] - 2.0 * counts[:, None]
    stats["energy_balance_residual"] = batch_statistics(resid_cells, sizes, batch_len, dt)
    # control variate of <q^2> through the energy balance
    chunk_q2 = sums[:, :, 1].sum(axis=1) / (sizes * window)
    chunk_res = resid_cells.sum(axis=1) / (sizes * window)
    beta = 0.0
    if C >= 4 and np.var(chunk_res) > 0:
        cov = np.cov(chunk_q2, chunk_res, aweights=sizes)
        beta = float(cov[0, 1] / cov[1, 1])
    stats["mean_q2_cv"] = batch_statistics(sums[:, :, 1] - beta * resid_cells, sizes, batch_len, dt)
    stats["mean_q2_cv"]["beta"] = beta

    moments = {}
    for name in _OBS + ["mean_q2_cv"]:
        moments[name] = stats[name]["mean"]
        moments[name + "_stderr"] = stats[name]["stderr"]
    eb = stats["energy_balance_residual"]
    energy = {"residual": eb["mean"], "stderr": eb["stderr"],
              "z": eb["mean"] / eb["stderr"] if eb["stderr"] > 0 else float("nan"),
              "identity": "<|q|> + nu <q^2> + g <q_y q_z> = 2"}
    taus = {k: stats[k]["tau_int"] for k in ("mean_abs_q", "mean_q2", "mean_qy_qz", "mean_qy2",
                                             "mean_qz2")}

    drift = {}
    for k, name in ((0, "mean_abs_q"), (1, "mean_q2"), (2, "mean_qy_qz")):
        drift[name] = drift_evidence(sums[:, :, k], sizes)
    tail = tail_evidence(r_mid, r_end)
    zs = [d["z"] for d in drift.values()] + [t["z"] for t in tail.values() if t["tested"]]
    finite = [abs(z) for z in zs if not math.isnan(z)]
    no_drift = bool(all(z <= Z_DRIFT for z in finite)) and bool(np.all(np.isfinite(total)))
    drift["max_abs_z"] = max(finite) if finite else float("nan")
    drift["threshold"] = Z_DRIFT
    drift["no_drift_seen"] = no_drift
    if not no_drift:
        notes.append(f"drift seen between the halves of the averaging window (max |z| = "
                     f"{drift['max_abs_z']:.3g} > {Z_DRIFT:g}): the averages are not steady")
        if warn:
            warnings.warn(notes[-1], UserWarning, stacklevel=2)
    resolved = resolution(moments, dt)
    if not resolved["resolved"]:
        notes.append(f"not resolved, so stationary is false: {resolved['reason']}")
        if warn:
            warnings.warn(notes[-1], UserWarning, stacklevel=2)
    stationary = bool(no_drift and steady and resolved["resolved"])

    hists = {}
    if save.histograms:
        e2 = np.linspace(-q_max, q_max, nbins + 1)
        er = np.linspace(0.0, q_max, nbins + 1)
        n_hist = len(range(0, window, every))
        csamp = sizes * n_hist
        ceff = sizes * max(1.0, window * dt / 10.0)  # ~independent samples (tau_int ~ 5)
        hists["qy_qz"] = Histogram((e2, e2), h2.sum(axis=0), h2, csamp, ceff)
        hists["qy"] = Histogram((e2,), hy.sum(axis=0), hy, csamp, ceff)
        hists["qz"] = Histogram((e2,), hz.sum(axis=0), hz, csamp, ceff)
        hists["abs_q"] = Histogram((er,), hr.sum(axis=0), hr, csamp, ceff)

    return EnsembleResult(
        scheme=sch.name, weak_order=sch.weak_order, model=f"momentum only ({p.model})",
        g=g, nu=nu, dt=dt, tracers=n, steps=window, burn_in=burn, seed=seed, chunks=C,
        moments=moments, statistics=stats, autocorrelation_times=taus, energy_balance=energy,
        stationary=stationary, steady_state_exists=steady, drift=drift, tail=tail,
        tracer_steps_per_s=rate, seconds=seconds, warnings=notes, histograms=hists,
        final_q=np.stack([qy, qz], axis=1), resolution=resolved)


_WARM: set[int] = set()


def _warm_up(code: int) -> None:
    """Compile (or load from the cache) the kernel before timing it."""
    if code in _WARM:
        return
    n = 2
    rng = np.zeros((n, 2), dtype=np.uint64)
    seed_streams(0, 0, rng)
    qy, qz = np.zeros(n), np.zeros(n)
    _kernels.init_exponential(qy, qz, rng)
    _kernels.run_momentum((qy, qz, rng), np.array([0, 1, 2], dtype=np.int64),
                          (int(code), 0.1, 0.0, 0.0, linear_flow(0.1, 0.0, 0.0)), (1, 2, 1, 1),
                          (1.0, 1.0), (np.zeros((2, 2, _kernels.N_OBS)),
                                       np.zeros((2, 1, 1), dtype=np.int64),
                                       np.zeros((2, 1), dtype=np.int64),
                                       np.zeros((2, 1), dtype=np.int64),
                                       np.zeros((2, 1), dtype=np.int64), np.zeros(n), np.zeros(n)))
    _WARM.add(code)
