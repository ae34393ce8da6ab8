"""The joint distribution P(u_y, u_z) of a slab and likelihood fits of named models to it (issue 28).

The marginals P(u_y), P(u_z) fix only the pure moments <u_y^n>, <u_z^n>; at first order the
shear enters them as g sin 2psi and the shear stress (-g cos 2psi, odd in u_z at fixed u_y) drops
out. The 2D histogram keeps it.

* :class:`JointVDF` (md.analysis.joint_hist, re-exported here) -- the 2D histograms of the
  fluctuation velocity per slab and block that the fits read.
* :func:`fit_joint` -- binned multinomial likelihood on all 2D bins plus the cell outside the
  histogram, minimised with iminuit (Migrad, then Hesse); log mu is continued smoothly below
  :data:`FLOOR_COUNTS` expected counts, where a truncated density can be negative in a cell
  with data (:func:`_log_floored`). The result (:class:`JointFit`) says
  whether it converged and why not, the evaluations, the parameters at their bounds, the
  correlation matrix, degenerate directions by name, -2 log L, the deviance and its dof.
* :func:`fit_marginals` -- the same models fitted to the two marginals of the same histogram
  (a pseudo-likelihood treating them as independent), to show what the marginals cannot fix.
* :func:`rank_models` -- AIC, BIC and likelihood ratios of nested pairs.

The models (md.analysis._joint_models): ``first-order``, ``first-order-2psi``, ``fem``,
``fem-2psi``, ``fem-even``, ``fem+drag`` (:func:`joint_model`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from md.analysis._joint_models import (
    JOINT_MODELS,
    FEMJoint,
    FirstOrderJoint,
    JointModel,
    bin_integrals,
    joint_model,
    sample_first_order,
)
from md.analysis.joint_hist import JointHistogram, JointVDF, block_dispersion, dispersions
from md.analysis.models import FEMModel
from powdershear import ParameterError, check_int, check_real

__all__ = ["JointVDF", "JointHistogram", "JointFit", "fit_joint", "joint_cost", "fit_marginals",
           "rank_models", "fit_models", "block_dispersion", "dispersions", "moment_chi2",
           "JointModel", "FirstOrderJoint", "FEMJoint", "joint_model", "JOINT_MODELS", "bin_integrals",
           "sample_first_order", "NEGATIVE_MASS_FLAG", "CORRELATION_DEGENERATE", "EIGEN_DEGENERATE",
           "FLOOR_COUNTS"]

#: a prediction whose negative mass exceeds this is flagged
NEGATIVE_MASS_FLAG = 1e-3
#: |corr| above this names the pair as degenerate
CORRELATION_DEGENERATE = 0.99
#: an eigenvalue of the correlation matrix below this names its direction as degenerate
EIGEN_DEGENERATE = 1e-3
#: expected counts below which log mu in the likelihood is continued smoothly (_log_floored)
FLOOR_COUNTS = 0.01


# ------------------------------------------------------------------------------------------
@dataclass
class JointFit:
    """One likelihood fit of a named model (module docstring). ``minus2logL`` is -2 log L of the
    multinomial (cells: the bins and the outside); ``deviance`` is 2 sum n log(n / mu) over the
    same cells (saturated model subtracted; log mu floored as in the fit), with ``dof`` = cells
    - 1 - free parameters; with many nearly empty cells its expectation is not dof, hence also
    ``pearson`` over cells with expectation >= 5 (``pearson_dof``); ``floor_cells``: cells
    holding data whose expected count is below the floor (FLOOR_COUNTS), where the continuation
    of the log (:func:`_log_floored`) rather than the model sets the likelihood: the model has no
    room for those counts."""

    model: str
    kind: str
    names: list
    values: dict
    errors: dict
    fixed: dict
    converged: bool
    reason: str
    evaluations: int
    at_bounds: list
    correlation: np.ndarray
    covariance: np.ndarray
    degenerate: list
    minus2logL: float
    deviance: float
    dof: int
    pearson: float
    pearson_dof: int
    n_params: int
    n_samples: int
    seconds: float
    negative_mass: float
    flagged: bool
    covariance_status: str = ""
    floor_cells: int = 0
    description: str = ""
    nests: dict = field(default_factory=dict)
    dispersion: float = 1.0
    predictions: dict = field(default_factory=dict, repr=False)

    @property
    def free(self) -> list:
        return [n for n in self.names if n not in self.fixed]

    def error_of(self, fn, step: float = 1e-6) -> tuple[float, float]:
        """(value, standard error) of fn(values dict) by the delta method with the Hesse
        covariance of the free parameters."""
        v0 = float(fn(dict(self.values)))
        free = self.free
        J = np.zeros(len(free))
        for i, n in enumerate(free):
            h = step * (1.0 + abs(self.values[n]))
            vp, vm = dict(self.values), dict(self.values)
            vp[n] += h
            vm[n] -= h
            J[i] = (fn(vp) - fn(vm)) / (2 * h)
        return v0, float(math.sqrt(max(J @ self.covariance @ J, 0.0)))

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("model", "kind", "names", "values", "errors", "fixed", "converged",
                                           "reason", "evaluations", "at_bounds", "degenerate", "minus2logL",
                                           "deviance", "dof", "pearson", "pearson_dof", "n_params",
                                           "n_samples", "seconds", "negative_mass", "flagged",
                                           "covariance_status", "floor_cells", "description", "dispersion")}
        d["correlation"] = np.asarray(self.correlation).tolist()
        d["covariance"] = np.asarray(self.covariance).tolist()
        d["predictions"] = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
                            for k, v in self.predictions.items()}
        return d


def _as_histogram(data) -> JointHistogram:
    if isinstance(data, JointHistogram):
        return data
    if isinstance(data, JointVDF):
        if len(data.slab_edges) != 2:
            raise ParameterError("data", "JointVDF with several slabs",
                                 "a JointHistogram (JointVDF.histogram(slab))")
        return data.histogram(0)
    raise ParameterError("data", type(data).__name__, "a JointHistogram or a one-slab JointVDF")


def _degenerate(names, corr) -> list:
    out = []
    k = len(names)
    for i in range(k):
        for j in range(i + 1, k):
            if abs(corr[i, j]) > CORRELATION_DEGENERATE:
                out.append(f"{names[i]} ~ {names[j]} (corr {corr[i, j]:+.3f})")
    if k >= 2 and np.all(np.isfinite(corr)):
        lam, vec = np.linalg.eigh(corr)
        for li, v in zip(lam, vec.T, strict=True):
            if li < EIGEN_DEGENERATE:
                lead = [names[i] for i in np.argsort(-np.abs(v))[:3] if abs(v[i]) > 0.2]
                text = " ~ ".join(lead) + f" (eigenvalue {li:.1e} of the correlation matrix)"
                if not any(" ~ ".join(lead[:2]) in o for o in out):
                    out.append(text)
    return out


def _log_floored(mu: np.ndarray, s: float = FLOOR_COUNTS) -> np.ndarray:
    """log mu (mu: expected counts), continued below the floor s by its second-order Taylor
    polynomial about s: log s + d - d^2 / 2, d = (mu - s) / s.

    A truncated density (the first order, a coarse FEM) can predict mu <= 0 in a tail cell that
    holds data, where log L = -inf. Clamping log there makes the cost jump by ~2 n log(1/tiny)
    each time such a cell's mu changes sign, and a gradient minimiser cannot converge on a cost
    with jumps. The continuation is exact for mu >= s and has two continuous derivatives, so the
    cost is smooth, and each such cell pulls its prediction up with a finite force."""
    mu = np.asarray(mu, float)
    d = (mu - s) / s
    return np.where(mu >= s, np.log(np.maximum(mu, s)), math.log(s) + d - 0.5 * d * d)


def _deviance(cells, n: np.ndarray, floor: float):
    """The cost Migrad minimises: p (dict) -> -2 sum n log(mu_floored(p) / n) over the cells with
    data, mu = N cells(p). It is -2 log L plus a constant, the saturated 2 sum n log(n / N):
    O(cells) rather than O(N), so Migrad's edm goal (about 1e-4) is not lost in the rounding
    of a large constant."""
    pos = n > 0
    npos = n[pos]
    N = float(n.sum())
    lognpos = np.log(npos)

    def cost(p):
        return float(-2.0 * np.sum(npos * (_log_floored(N * cells(p)[pos], floor) - lognpos)))

    return cost


def _joint_cells(model, edges, points: int):
    def cells(p):
        P = model.density_bins(p, edges, points).ravel()
        return np.append(P, 1.0 - P.sum())

    return cells


def joint_cost(model, data, floor: float | None = None, points: int = 4):
    """The function fit_joint minimises: params (dict) -> deviance of ``model`` against the
    2D histogram ``data`` (-2 log L plus a constant; the floor as in fit_joint)."""
    model = joint_model(model)
    h = _as_histogram(data)
    counts = np.append(h.counts.ravel(), h.outside).astype(float)
    cost = _deviance(_joint_cells(model, h.edges, points), counts, _floor(floor))
    return lambda p: cost(model.params(p))


def _fit(model: JointModel, kind: str, nll_cells, counts_all: np.ndarray, n_samples: int, start, fixed,
         max_calls: int, strategy: int, edges, steps=None, floor: float = FLOOR_COUNTS) -> JointFit:
    """Minimise -2 log L(p) = -2 sum n log mu(p)/N with iminuit (as the deviance,
    :func:`_deviance`); nll_cells(p) -> expected probabilities of the cells in ``counts_all``
    (flattened); ``steps``: Migrad's initial step
    per parameter (about its error; default iminuit's); ``floor``: s of :func:`_log_floored`."""
    from iminuit import Minuit

    t0 = time.perf_counter()
    names = list(model.names)
    fixed = {k: float(v) for k, v in (fixed or {}).items()}
    for k in fixed:
        if k not in names:
            raise ParameterError("fixed", k, f"one of {', '.join(names)}")
    n = counts_all.astype(float)
    N = n.sum()
    pos = n > 0
    deviance = _deviance(nll_cells, n, floor)
    sat = float(2 * np.sum(n[pos] * np.log(n[pos] / N)))

    def probs(*v):
        return nll_cells(dict(zip(names, v, strict=True)))

    def cost(*v):
        return deviance(dict(zip(names, v, strict=True)))

    s = {**start, **fixed}
    m = Minuit(cost, *[float(s[k]) for k in names], name=names)
    m.errordef = Minuit.LEAST_SQUARES  # cost is -2 log L: a unit rise is one standard deviation
    for k in names:
        lo, hi = model.bounds.get(k, (None, None))
        if lo is not None or hi is not None:
            m.limits[k] = (-np.inf if lo is None else lo, np.inf if hi is None else hi)
        if k in fixed:
            m.fixed[k] = True
        st = (steps or {}).get(k)
        if st is not None and math.isfinite(st) and st > 0:
            m.errors[k] = st
    m.strategy = strategy
    m.migrad(ncall=max_calls)
    fmin = m.fmin
    reasons = []
    if fmin.has_reached_call_limit:
        reasons.append(f"call limit {max_calls} reached")
    if fmin.is_above_max_edm:
        reasons.append(f"edm {fmin.edm:.2g} above {fmin.edm_goal:.2g}")
    if not fmin.is_valid and not reasons:
        reasons.append("migrad: minimum not valid")
    converged = bool(fmin.is_valid) and not reasons
    m.hesse()
    fmin = m.fmin
    if fmin.hesse_failed:
        cstat = "hesse failed"
    elif fmin.has_made_posdef_covar:
        cstat = "hessian not positive definite (made positive definite): a flat direction"
    elif not fmin.has_accurate_covar:
        cstat = "covariance not accurate"
    else:
        cstat = "accurate"
    free = [k for k in names if k not in fixed]
    vals = {k: float(m.values[k]) for k in names}
    errs = {k: (float(m.errors[k]) if k in free else 0.0) for k in names}
    C = np.array([[m.covariance[a, b] for b in free] for a in free]) if m.covariance is not None \
        else np.full((len(free), len(free)), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.sqrt(np.diag(C))
        corr = C / np.outer(sd, sd)
    degenerate = _degenerate(free, corr)
    if cstat.startswith("hessian not positive") and not degenerate:
        degenerate.append("flat direction (hessian not positive definite)")
    at_bounds = []
    for k in free:
        lo, hi = model.bounds.get(k, (None, None))
        e = errs[k] if math.isfinite(errs[k]) else 0.0
        for b in (lo, hi):
            # a bound that cuts the one-sigma interval makes the error non-Gaussian
            if b is not None and abs(vals[k] - b) <= max(0.1 * e, 1e-9 * (1 + abs(b))):
                at_bounds.append(k)
    for k, per in model.periods.items():
        half = 0.5 * per
        vals[k] = (vals[k] + half) % per - half
    p = probs(*[m.values[k] for k in names])
    mu = N * p
    dev = float(m.fval)
    ok5 = mu >= 5
    floor_cells = int(np.sum(pos & (mu < floor)))
    if floor_cells:
        cstat += (f"; {floor_cells} cells with data below the floor (the model has no room for their "
                  "counts; values and errors depend on the floor)")
    pearson = float(np.sum((n[ok5] - mu[ok5]) ** 2 / mu[ok5]))
    k_free = len(free)
    preds = model.predictions(vals, edges)
    neg = float(preds["negative_mass"])
    return JointFit(model=model.name, kind=kind, names=names, values=vals, errors=errs, fixed=fixed,
                    converged=converged, reason="; ".join(reasons) or "converged", evaluations=int(m.nfcn),
                    at_bounds=at_bounds, correlation=corr, covariance=C, degenerate=degenerate,
                    minus2logL=dev - sat, deviance=dev, dof=int(len(n) - 1 - k_free), pearson=pearson,
                    pearson_dof=int(ok5.sum() - 1 - k_free), n_params=k_free, n_samples=int(N),
                    seconds=time.perf_counter() - t0, negative_mass=neg, flagged=neg > NEGATIVE_MASS_FLAG,
                    covariance_status=cstat, floor_cells=floor_cells, description=model.description,
                    nests=dict(model.nests),
                    predictions=preds)


#: source parameter of each parameter when a fit starts from a fit of another model (the
#: gradient term fixes the one shared angle modulo 2 pi, the shear term only modulo pi; without a
#: gradient term the angle is the shear term's)
_START_MAP = {"psi_shear": ("psi_shear", "psi"), "psi_grad": ("psi_grad", "psi")}


def _start_names(model) -> dict:
    m = dict(_START_MAP)
    m["psi"] = ("psi_grad", "psi") if "epsA" in model.names else ("psi_shear", "psi")
    return m


def _start(model, h: JointHistogram, start) -> tuple[dict, dict]:
    """(values, initial steps) of a fit: from the histogram's moments (start None), a dict of
    values, or a JointFit of this or another model (its values, and its errors as steps)."""
    if start is None:
        s = model.start_from_moments(h.moments())
        return {k: s[k] for k in model.names}, {}
    if isinstance(start, JointFit):
        src = _start_names(model)
        root = math.sqrt(start.dispersion)
        vals, steps = dict(model.start), {}
        for k in model.names:
            for j in src.get(k, (k,)):
                if j in start.values:
                    vals[k] = start.values[j]
                    if start.errors.get(j, 0.0) > 0:
                        steps[k] = start.errors[j] / root
                    break
        return _inside(model, vals), steps
    s = {**model.start, **start}
    return {k: s[k] for k in model.names}, {}


def _inside(model, vals: dict) -> dict:
    """Start values moved off the bounds (Migrad's transform of a bounded parameter is flat at
    its bound)."""
    out = {}
    for k in model.names:
        v = float(vals[k])
        lo, hi = model.bounds.get(k, (None, None))
        span = 1.0 if lo is None or hi is None else hi - lo
        if lo is not None and v <= lo:
            v = lo + 1e-3 * span
        if hi is not None and v >= hi:
            v = hi - 1e-3 * span
        out[k] = v
    return out


#: the first-order model whose fit starts each FEM model when no start is given
_FIRST_ORDER_OF = {"fem": "first-order", "fem-2psi": "first-order-2psi", "fem-even": "first-order-2psi",
                   "fem+drag": "first-order-2psi", "fem+drag+grad": "first-order",
                   "fem+drag+grad-2psi": "first-order-2psi", "fem+drag+liquid": "first-order-2psi",
                   "fem+drag+grad-2psi+liquid": "first-order-2psi"}


def _floor(floor) -> float:
    return FLOOR_COUNTS if floor is None else check_real("floor", floor, 1e-6, 100.0)


def _dispersion(h: JointHistogram, dispersion) -> float:
    if dispersion is None:
        return 1.0
    if isinstance(dispersion, str):
        if dispersion != "blocks":
            raise ParameterError("dispersion", dispersion, "None, 'blocks' or a number >= 1")
        # phi < 1 is a fluctuation of the estimate, not a gain in information; the scatter
        # between seeds counts as well as the one between blocks (dispersions)
        return dispersions(h)["phi"]
    phi = float(dispersion)
    if not (math.isfinite(phi) and phi >= 1.0):
        raise ParameterError("dispersion", dispersion, "None, 'blocks' or a number >= 1")
    return phi


def _scale(fit: JointFit, phi: float) -> JointFit:
    if phi != 1.0:
        fit.errors = {k: v * math.sqrt(phi) for k, v in fit.errors.items()}
        fit.covariance = fit.covariance * phi
        fit.dispersion = phi
    return fit


def fit_joint(model, data, start=None, fixed: dict | None = None, max_calls: int = 5000,
              strategy: int = 1, points: int = 4, dispersion=None, floor: float | None = None) -> JointFit:
    """Fit ``model`` (a name of JOINT_MODELS or a JointModel) to the 2D histogram ``data``
    (JointHistogram, or a one-slab JointVDF) by the multinomial likelihood of its bins and the
    cell outside them. ``start``: starting values, a dict or a JointFit of this or a related
    model (its values, and its errors as Migrad's first steps); default: from the histogram's
    moments, and for an FEM model a fit of the matching first-order model (``_FIRST_ORDER_OF``),
    since each new g of an FEM model costs a solve;
    ``fixed``: parameters held at given values; ``max_calls``: Migrad's limit, reported as
    ``converged = False`` when reached; ``dispersion``: None (independent samples), 'blocks'
    (:func:`block_dispersion`, at least 1) or a number phi >= 1 that multiplies the covariance;
    ``floor``: expected counts below which log mu is continued smoothly (default
    :data:`FLOOR_COUNTS`; :func:`_log_floored`)."""
    model = joint_model(model)
    h = _as_histogram(data)
    phi = _dispersion(h, dispersion)
    counts = np.append(h.counts.ravel(), h.outside)
    edges = h.edges

    cells = _joint_cells(model, edges, points)
    max_calls = check_int("max_calls", max_calls, 10)
    if start is None and model.name in _FIRST_ORDER_OF:
        start = fit_joint(_FIRST_ORDER_OF[model.name], h, max_calls=max_calls, strategy=strategy,
                          points=points, floor=floor)
    vals, steps = _start(model, h, start)
    return _scale(_fit(model, "joint", cells, counts, h.total, vals, fixed, max_calls, strategy, edges, steps,
                       _floor(floor)), phi)


def fit_models(data, models=("first-order", "first-order-2psi"), fem=None, **fit_kw) -> dict:
    """Fit each named model to one histogram and rank them: {"fits": {name: JointFit},
    "ranking": rank_models(...)}. ``fem``: one FEMModel shared by the FEM models (built with
    defaults when needed)."""
    fits, helpers = {}, {}

    def first_order(name):
        if name in fits:
            return fits[name]
        if name not in helpers:
            helpers[name] = fit_joint(name, data, **{k: v for k, v in fit_kw.items() if k != "start"})
        return helpers[name]

    built = []
    for name in models:
        kw = {}
        if isinstance(name, str) and name.startswith("fem"):
            if fem is None:

                fem = FEMModel()
            kw["fem"] = fem
        built.append(joint_model(name, **kw))
    # the first-order models first: the FEM fits start from them
    for m in sorted(built, key=lambda m: (isinstance(m, FEMJoint), m.name == "first-order-2psi")):
        kws = dict(fit_kw)
        if "start" not in kws:
            if m.name in _FIRST_ORDER_OF:
                kws["start"] = first_order(_FIRST_ORDER_OF[m.name])
            elif m.name == "first-order-2psi":
                kws["start"] = first_order("first-order")
        fits[m.name] = fit_joint(m, data, **kws)
    fits = {m.name: fits[m.name] for m in built}
    return {"fits": fits, "ranking": rank_models(fits.values())}


def moment_chi2(fit: JointFit, tensor) -> dict:
    """The fitted model's central Cartesian moments against measured ones: ``tensor`` = (vector,
    covariance, labels [(n, k)]) as md.analysis.RotatedMoments.tensor() gives, M_(n-k, k).
    Returns per moment {"model", "data", "error", "pull", "negative_part", "tail_sensitive"}
    (tail_sensitive: the negative part of the density contributes more than half the data's
    error, so the prediction depends on how the truncated density is continued), and chi2 with
    the full covariance and its dof (the number of moments) for all, for each order and for the
    moments that are not tail-sensitive ("robust")."""
    vec, cov, labels = tensor
    vec, cov = np.asarray(vec, float), np.asarray(cov, float)
    pred = np.array([fit.predictions[f"M_{n - k}{k}"] for n, k in labels])
    d = vec - pred
    err = np.sqrt(np.diag(cov))
    negp = fit.predictions.get("negative_part", {})
    out = {"moments": {}}
    robust = []
    for i, (n, k) in enumerate(labels):
        key = f"M_{n - k}{k}"
        neg = float(negp.get(key, 0.0))
        sens = bool(abs(neg) > 0.5 * err[i])
        if not sens:
            robust.append(i)
        out["moments"][key] = {"model": float(pred[i]), "data": float(vec[i]), "error": float(err[i]),
                               "pull": float(d[i] / err[i]) if err[i] > 0 else math.nan,
                               "negative_part": neg, "tail_sensitive": sens}
    groups = {"all": list(range(len(labels))), "robust": robust}
    for n in sorted({n for n, _ in labels}):
        groups[f"order {n}"] = [i for i, (m, _) in enumerate(labels) if m == n]
    for key, idx in groups.items():
        if not idx:
            out[key] = {"chi2": 0.0, "dof": 0}
            continue
        sub = cov[np.ix_(idx, idx)]
        c2 = float(d[idx] @ np.linalg.solve(sub, d[idx]))
        out[key] = {"chi2": c2, "dof": len(idx)}
    return out


def fit_marginals(model, data, start=None, fixed: dict | None = None, max_calls: int = 5000,
                  strategy: int = 1, points: int = 4, floor: float | None = None) -> JointFit:
    """Fit ``model`` to the marginals of the same histogram only: the u_y counts and the u_z
    counts (within the 2D range), each multinomial with its outside cell, treated as independent
    (their product is a pseudo-likelihood: errors are not calibrated). Shows which directions
    the marginals leave unconstrained."""
    model = joint_model(model)
    h = _as_histogram(data)
    ny, nz = h.marginal("y"), h.marginal("z")
    inside = h.counts.sum()
    counts = np.concatenate([ny, [h.total - inside], nz, [h.total - inside]])
    edges = h.edges

    def cells(p):
        P = model.density_bins(p, edges, points)
        py, pz = P.sum(axis=1), P.sum(axis=0)
        # the two marginals are two multinomials over the same samples; halving keeps sum(p) = 1
        return 0.5 * np.concatenate([py, [1.0 - py.sum()], pz, [1.0 - pz.sum()]])

    vals, steps = _start(model, h, start)
    return _fit(model, "marginals", cells, counts, h.total, vals, fixed,
                check_int("max_calls", max_calls, 10), strategy, edges, steps, _floor(floor))


# ------------------------------------------------------------------------------------------
# ranking
# ------------------------------------------------------------------------------------------
def rank_models(results) -> dict:
    """Rank fits of one histogram by AIC = -2 log L + 2 k and BIC = -2 log L + k ln N (k: free
    parameters, stated), and give the likelihood ratio of each nested pair present (Wilks;
    for a constraint at a bound, e.g. nu = 0, the p-value of the chi-bar^2 mixture
    0.5 chi2_0 + 0.5 chi2_1). With a dispersion phi (fit_joint(dispersion=...)), -2 log L is
    divided by phi (QAIC, quasi-likelihood ratio). Fits that did not converge or are flagged are
    listed but not eligible as the best."""
    from scipy.stats import chi2

    res = list(results)
    if not res:
        raise ParameterError("results", 0, "at least one JointFit")
    N = {r.n_samples for r in res}
    kinds = {r.kind for r in res}
    if len(N) != 1 or len(kinds) != 1:
        raise ParameterError("results", f"n_samples {sorted(N)}, kinds {sorted(kinds)}",
                             "fits of one histogram (same samples and kind)")
    n = N.pop()
    phis = {r.dispersion for r in res}
    if len(phis) != 1:
        raise ParameterError("results", f"dispersions {sorted(phis)}", "fits with one dispersion")
    phi = phis.pop()
    rows = []
    for r in res:
        k = r.n_params
        m2 = r.minus2logL / phi
        rows.append({"model": r.model, "k": k, "minus2logL": r.minus2logL, "aic": m2 + 2 * k,
                     "bic": m2 + k * math.log(n), "deviance": r.deviance, "dof": r.dof,
                     "pearson_dof": (r.pearson / r.pearson_dof if r.pearson_dof > 0 else math.nan),
                     "converged": r.converged, "flagged": r.flagged, "degenerate": list(r.degenerate),
                     "eligible": bool(r.converged and not r.flagged), "seconds": r.seconds})
    elig = [x for x in rows if x["eligible"]]
    for key in ("aic", "bic"):
        best = min((x[key] for x in elig), default=math.nan)
        for x in rows:
            x["d" + key] = x[key] - best
    rows.sort(key=lambda x: x["aic"])
    by = {r.model: r for r in res}
    nested = []
    for big in res:
        for small, (constraint, df, at_bound) in big.nests.items():
            if small not in by:
                continue
            d = (by[small].minus2logL - big.minus2logL) / phi
            p = float(chi2.sf(max(d, 0.0), df))
            if at_bound:
                p = 0.5 * p if d > 0 else 1.0
            nested.append({"small": small, "big": big.model, "constraint": constraint, "df": df,
                           "delta_minus2logL": d, "p_value": p,
                           "eligible": bool(big.converged and by[small].converged)})
    notes = []
    if "fem" in by and "fem+drag" in by:
        notes.append("fem is not nested in fem+drag: fem+drag has no gradient source; its nu = 0 limit is "
                     "fem-even, and fem is the nu = 0 limit of fem+drag+grad")
    return {"n_samples": n, "kind": kinds.pop(), "dispersion": phi, "table": rows,
            "best_aic": min(elig, key=lambda x: x["aic"])["model"] if elig else None,
            "best_bic": min(elig, key=lambda x: x["bic"])["model"] if elig else None,
            "nested": nested, "notes": notes}

