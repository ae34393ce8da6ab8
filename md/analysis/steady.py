"""Where a run is steady: the measurement window of a time series, found by a rule fixed in advance.

A pattern's label says nothing about whether its densities and temperatures have stopped
drifting. Every measurement of the toolkit (VDFs, moments, profiles, a pattern's verdict) starts
after the window that :func:`steady_window` returns for the run's series, by this rule
(:data:`RULE`, fixed before any run was looked at):

1. **Start of each series** (automated equilibration detection): the start ``t_s`` that
   maximises the number of uncorrelated samples after it, ``N_eff(t_s) = (T - t_s) / g(t_s)``,
   with ``g`` the statistical inefficiency of the rest of the series
   (:func:`statistical_inefficiency`; the method of pymbar's ``detect_equilibration``),
   searched in the first half of the series (a short tail's inefficiency is biased low).
2. **Start of the window**: the latest of the series' starts (all series must have settled).
3. **No drift inside the window**: for each series the slope of its block means (``blocks``
   equal blocks) against time, divided by its standard error, must be below ``max_trend_t`` in
   magnitude; the error is the larger of the one from the scatter of the block means and the
   one of the whole series' slope with its residuals' statistical inefficiency. If a
   series drifts (a slow tail the detection left in), the start moves on by one block (of the
   samples after the detected start) at a time, at most half of them and never below
   ``min_length``, until none drifts. Without ``min_length`` the rule can accept the last part
   of a slow ramp (the detection puts the start late on a ramp and a short window hides a
   slope): every job sets it.
4. **Long enough**: at least ``min_length`` (in the series' time unit, the caller's choice).

A window that fails 3 or 4 is returned with ``steady = False`` and the reason; callers then run
longer or report the state as unsettled (never as a measurement).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from powdershear import ParameterError, check_int, check_real

__all__ = ["SteadyRule", "RULE", "SteadyWindow", "statistical_inefficiency", "detect_equilibration",
           "block_means", "trend_t", "steady_window"]


@dataclass(frozen=True)
class SteadyRule:
    """The constants of the rule (module docstring). ``min_length`` is in the time unit of the
    series handed to :func:`steady_window`."""

    min_samples: int = 8
    blocks: int = 8
    max_trend_t: float = 3.0
    min_length: float = 0.0

    def __post_init__(self):
        check_int("min_samples", self.min_samples, 4)
        check_int("blocks", self.blocks, 3)
        check_real("max_trend_t", self.max_trend_t, 0.0, lo_open=True)
        check_real("min_length", self.min_length, 0.0)

    def to_dict(self) -> dict:
        return asdict(self)


#: the rule every job uses unless it states another one
RULE = SteadyRule()


def statistical_inefficiency(x, mintime: int = 3) -> float:
    """g = 1 + 2 sum_t (1 - t/T) C(t) of a series, the sum stopped at the first C(t) <= 0 past
    ``mintime`` lags; g >= 1 (the variance of the mean is g var(x) / T). A constant series has
    g = 1."""
    x = np.asarray(x, dtype=float)
    T = x.size
    if T < 2:
        return 1.0
    dx = x - x.mean()
    var = float(np.dot(dx, dx)) / T
    if var <= 0.0:
        return 1.0
    g, t = 1.0, 1
    while t < T - 1:
        C = float(np.dot(dx[:-t], dx[t:])) / ((T - t) * var)
        if C <= 0.0 and t > mintime:
            break
        g += 2.0 * C * (1.0 - t / T)
        t += 1
    return max(g, 1.0)


def detect_equilibration(x, min_samples: int = 8, max_candidates: int = 200) -> tuple[int, float, float]:
    """(start index, g, N_eff) maximising the uncorrelated samples after the start (rule step 1),
    over at most ``max_candidates`` evenly spaced candidate starts. A series shorter than
    ``min_samples`` starts at 0."""
    x = np.asarray(x, dtype=float)
    T = x.size
    if T < min_samples:
        return 0, statistical_inefficiency(x), T / statistical_inefficiency(x)
    best = (0, 1.0, -1.0)
    # at most ~max_candidates starts, evenly spaced (pymbar's nskip)
    stride = max(1, (T - min_samples + 1) // max_candidates)
    for s in range(0, T - min_samples + 1, stride):
        g = statistical_inefficiency(x[s:])
        n = (T - s) / g
        if n > best[2]:
            best = (s, g, n)
    return best


def block_means(t, x, blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """(block centre times, block means) of ``blocks`` contiguous blocks of equal count (the
    last points beyond a multiple of ``blocks`` go to the last block)."""
    t, x = np.asarray(t, float), np.asarray(x, float)
    edges = np.linspace(0, t.size, blocks + 1).astype(int)
    tc = np.array([t[a:b].mean() for a, b in zip(edges[:-1], edges[1:], strict=True)])
    xm = np.array([x[a:b].mean() for a, b in zip(edges[:-1], edges[1:], strict=True)])
    return tc, xm


def trend_t(t, x, blocks: int) -> tuple[float, float, float]:
    """(slope, its standard error, slope / error) of the series against time (rule step 3).

    The slope is that of the least-squares line through the block means; its error is the
    larger of the error from the scatter of the block means about the line and the error of
    the slope of the whole series with its residuals' statistical inefficiency (so that block
    means correlated over times longer than a block do not pass for independent ones). A
    series without scatter about its line gives t = 0 if the slope is 0, else infinity."""
    t, x = np.asarray(t, float), np.asarray(x, float)
    tc, xm = block_means(t, x, blocks)
    A = np.vstack([np.ones_like(tc), tc - tc.mean()]).T
    coef, *_ = np.linalg.lstsq(A, xm, rcond=None)
    resid = xm - A @ coef
    dof = max(blocks - 2, 1)
    s2 = float(resid @ resid) / dof
    sxx = float(((tc - tc.mean()) ** 2).sum())
    slope = float(coef[1])
    if sxx <= 0.0:
        return slope, math.inf, 0.0
    se = math.sqrt(s2 / sxx)
    # the whole series: residuals about its own line, inflated by their inefficiency
    dt = t - t.mean()
    Sxx = float(dt @ dt)
    if Sxx > 0 and t.size > 3:
        b = float(dt @ (x - x.mean())) / Sxx
        r = x - x.mean() - b * dt
        g = statistical_inefficiency(r)
        se = max(se, math.sqrt(g * float(r @ r) / (t.size - 2) / Sxx))
    if se == 0.0:
        return slope, 0.0, 0.0 if slope == 0.0 else math.inf
    return slope, se, slope / se


@dataclass
class SteadyWindow:
    """The result of :func:`steady_window`: the window [start, end] (times), whether it passes
    the rule, why, and per series its own start, g, N_eff and the trend test."""

    start: float
    end: float
    steady: bool
    reason: str
    start_index: int
    samples: int
    series: dict = field(default_factory=dict)
    rule: dict = field(default_factory=dict)

    @property
    def length(self) -> float:
        return self.end - self.start

    def to_dict(self) -> dict:
        return {"start": self.start, "end": self.end, "length": self.length, "steady": self.steady,
                "reason": self.reason, "start_index": self.start_index, "samples": self.samples,
                "series": self.series, "rule": self.rule}


def steady_window(times: Sequence[float], series: Mapping[str, Sequence[float]],
                  rule: SteadyRule = RULE) -> SteadyWindow:
    """The steady window of series sampled at ``times`` (module docstring).

    Parameters
    ----------
    times : sequence of float
        Strictly increasing sample times.
    series : mapping of name to sequence of float
        One value per time each; non-finite values are refused (a series undefined in some
        frames, e.g. no gas, is not steady there and the caller must say so).
    rule : SteadyRule
        The constants of the rule (default :data:`RULE`).

    Returns
    -------
    SteadyWindow
        ``start``, ``end``, ``steady``, ``reason`` and per series its start, g, N_eff and trend.

    Raises
    ------
    ParameterError
        On bad times or series.

    Examples
    --------
    A relaxation e^{-t/10} on top of white noise: the window starts after it.

    >>> import numpy as np
    >>> t = np.arange(400.0)
    >>> x = 5 * np.exp(-t / 10) + np.random.default_rng(0).normal(0, 0.1, 400)
    >>> w = steady_window(t, {"x": x}, SteadyRule(min_length=100))
    >>> w.steady, 40 < w.start < 150
    (True, True)
    """
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ParameterError("times", f"shape {t.shape}", "a non-empty 1-D sequence")
    if np.any(np.diff(t) <= 0):
        raise ParameterError("times", "not increasing", "strictly increasing sample times")
    if not series:
        raise ParameterError("series", "{}", "at least one named series")
    data = {}
    for name, x in series.items():
        x = np.asarray(x, dtype=float)
        if x.shape != t.shape:
            raise ParameterError(f"series {name!r}", f"shape {x.shape}",
                                 f"shape {t.shape} (one value per time)")
        if not np.all(np.isfinite(x)):
            raise ParameterError(f"series {name!r}", "non-finite values", "finite values at every time")
        data[name] = x
    per = {}
    start = 0
    for name, x in data.items():
        # starts in the first half only: the inefficiency of a short tail is biased low, which
        # would make a late start look best on a series correlated over long times
        head = x[: max(t.size // 2 + rule.min_samples, rule.min_samples)]
        s, _, _ = detect_equilibration(head, rule.min_samples)
        g = statistical_inefficiency(x[s:])
        n = (t.size - s) / g
        per[name] = {"start_index": int(s), "start": float(t[s]), "g": float(g), "n_eff": float(n)}
        start = max(start, int(s))
    first = start
    need = max(rule.min_samples, 2 * rule.blocks)
    reasons = []
    steady = False
    if t.size - start < need:
        reasons.append(f"only {t.size - start} samples after the start (the trend test needs {need})")
    else:
        # a slow tail that the detection left in: move the start on by one block at a time, at
        # most half the samples after the detected start, until no series drifts
        step = max((t.size - first) // rule.blocks, 1)
        for s0 in range(first, first + (t.size - first) // 2 + 1, step):
            if t.size - s0 < need or (s0 > first and t[-1] - t[s0] < rule.min_length):
                break
            tests = {name: trend_t(t[s0:], x[s0:], rule.blocks) for name, x in data.items()}
            start = s0
            reasons = [f"{n} drifts (slope / error = {tt:.2g})" for n, (_, _, tt) in tests.items()
                       if not abs(tt) < rule.max_trend_t]
            if not reasons:
                steady = True
                break
        for name, x in data.items():
            slope, se, tt = tests[name]
            per[name].update(slope=slope, slope_err=se, trend_t=tt, mean=float(x[start:].mean()))
    samples = t.size - start
    length = float(t[-1] - t[start])
    if length < rule.min_length:
        steady = False
        reasons.append(f"window {length:g} shorter than {rule.min_length:g}")
    drivers = [n for n, p in per.items() if p["start_index"] == first]
    moved = "" if start == first else f", moved on from t = {t[first]:g} past a residual drift"
    reason = (f"steady from t = {t[start]:g} (detection set by {', '.join(drivers)}{moved})"
              if steady else "; ".join(reasons))
    return SteadyWindow(float(t[start]), float(t[-1]), steady, reason, start, samples, per,
                        rule.to_dict())
