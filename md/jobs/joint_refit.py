"""Fit the joint P(u_y, u_z) of a finished report again: other models, other slabs, no MD.

``python -m md joint DIR [--models a,b,...] [--slabs all|main|-3,-2,...]`` reads the histograms
the main job wrote (``DIR/joint.npz``, md/jobs/report.py) and the shear rate and eps of its
``summary.json``, fits each named model (md.analysis.joint.JOINT_MODELS) to each slab with the
report's own settings (multinomial likelihood, block dispersion, the report's FEM mesh) and ranks
them per slab. The report's own fits take the 10-minute budget of the main job; this command is
where a slow model (``fem+drag+grad-2psi``, 15-30 s a slab) is fitted in every slab.

``--delta fit`` (:func:`fit_delta`) fits the smoothing delta of the friction q / sqrt(q^2 +
delta^2) as one more parameter: delta enters the FEM operator, so it is not a parameter of the
inner fit but is profiled, -2 log L minimised over delta by a bounded Brent search with one full
fit per value, its error from the curvature of the profile (divided by the dispersion phi).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from scipy.optimize import minimize_scalar

from md.analysis.joint import JOINT_MODELS, dispersions, fit_joint, joint_model
from md.analysis.joint_hist import load_histograms
from md.analysis.joint_residuals import residual_structure
from md.analysis.models import FEMModel
from md.jobs.report import JOINT_FEM, JOINT_FILE, _joint_digest, joint_slab_row
from powdershear import ParameterError, check_real, to_jsonable

__all__ = ["refit", "fit_delta", "profile_delta", "DEFAULT_MODELS", "DELTA_MAX"]

#: every hypothesis of the joint fit that a report can rank per slab
DEFAULT_MODELS = ("first-order", "first-order-2psi", "fem+drag", "fem+drag+grad", "fem+drag+grad-2psi")


def _slabs(spec, have) -> list[float]:
    if spec in ("all", None):
        return sorted(have)
    if spec == "main":
        return [0.0]
    try:
        want = [float(x) for x in str(spec).split(",")]
    except ValueError:
        raise ParameterError("slabs", spec, "all, main or a comma list of slab lower edges") from None
    bad = [w for w in want if w not in have]
    if bad:
        raise ParameterError("slabs", spec, "lower edges among " + ", ".join(f"{h:g}" for h in sorted(have)))
    return want


#: the largest smoothing the FEM solver takes (kramers.fem.AffineSolver)
DELTA_MAX = 5.0
#: the Brent search's tolerance on delta, and the step of the curvature estimate
DELTA_XATOL = 0.05
DELTA_STEP = 0.1


def _read(folder):
    folder = Path(folder)
    path = folder / JOINT_FILE
    if not path.is_file():
        raise ParameterError("folder", str(folder),
                             f"a report folder with {JOINT_FILE} (python -m md report)")
    summ = json.loads((folder / "summary.json").read_text())
    return (folder, load_histograms(path), float(summ["meta"]["scene"]["shear_rate"]),
            float(summ["analysis"]["interface"]["eps"]))


def _check_models(models) -> tuple:
    models = tuple(models)
    bad = [m for m in models if m not in JOINT_MODELS]
    if bad or not models:
        raise ParameterError("models", ",".join(models), "names among " + ", ".join(JOINT_MODELS))
    return models


def profile_delta(h, model: str, fem_kwargs: dict, lo: float = 0.0, hi: float = DELTA_MAX,
                  fit_kwargs: dict | None = None) -> dict:
    """delta fitted for one histogram ``h`` and one FEM model name (module docstring): returns
    ``delta``, ``error`` (None when the profile is not curved upwards there), ``at_bound``,
    ``fit`` (the JointFit at delta), ``points`` [(delta, -2 log L / phi)] and ``seconds``.
    The profile is the quasi-likelihood -2 log L / phi with phi of the histogram
    (md.analysis.joint.dispersions), so its curvature gives an error that holds the dispersion."""
    lo, hi = check_real("lo", lo, 0.0, DELTA_MAX), check_real("hi", hi, 0.0, DELTA_MAX)
    if hi - lo < 2 * DELTA_STEP:
        raise ParameterError("hi", hi, f"> lo + {2 * DELTA_STEP:g}")
    if model not in JOINT_MODELS or not model.startswith("fem"):
        raise ParameterError("model", model, "an FEM model of md.analysis.joint (fem...)")
    phi = dispersions(h)["phi"]  # 1 without blocks
    t0, fits, points = time.perf_counter(), {}, []

    def cost(d):
        d = float(min(max(d, lo), hi))
        key = round(d, 6)
        if key not in fits:
            m = joint_model(model, fem=FEMModel(**fem_kwargs, delta=d))
            fits[key] = fit_joint(m, h, dispersion=phi, **(fit_kwargs or {}))
            points.append((d, fits[key].minus2logL / phi))
        return fits[key].minus2logL / phi

    minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": DELTA_XATOL})
    # the bounded search never evaluates the ends: look at them so a minimum there is seen
    for end in (lo, hi):
        cost(end)
    best = min(fits, key=lambda k: fits[k].minus2logL)
    at_bound = best - lo < DELTA_STEP or hi - best < DELTA_STEP
    err = None
    if not at_bound:
        f0, fm, fp = cost(best), cost(best - DELTA_STEP), cost(best + DELTA_STEP)
        curv = (fp + fm - 2 * f0) / DELTA_STEP**2
        err = math.sqrt(2.0 / curv) if curv > 0 else None
    return {"delta": best, "error": err, "at_bound": bool(at_bound), "fit": fits[best],
            "points": sorted(points), "phi": phi, "evaluations": len(points),
            "seconds": time.perf_counter() - t0}


def fit_delta(folder, models=("fem+drag+grad-2psi",), slabs="all", lo: float = 0.0,
              hi: float = DELTA_MAX) -> dict:
    """:func:`profile_delta` for each FEM model of ``models`` in each slab of the report in
    ``folder``: per slab and model the fitted delta with its error, the fit there (the digest of
    the report's tables and its residual structure) and the profile points."""
    folder, hists, gdot, eps = _read(folder)
    models = _check_models(models)
    bad = [m for m in models if not m.startswith("fem")]
    if bad:
        raise ParameterError("models", ",".join(bad), "FEM models (fem...) for --delta fit")
    t0, rows = time.perf_counter(), []
    for k in _slabs(slabs, hists):
        h = hists[k]
        row = {"slab": [k, k + 1], "samples": int(h.total), "fits": {}}
        for m in models:
            p = profile_delta(h, m, JOINT_FEM, lo, hi)
            row["fits"][m] = {"delta": p["delta"], "delta_error": p["error"], "at_bound": p["at_bound"],
                              "points": p["points"], "phi": p["phi"], "evaluations": p["evaluations"],
                              "seconds": p["seconds"], "digest": _joint_digest(p["fit"], gdot, eps),
                              "residuals": residual_structure(p["fit"], h)}
        rows.append(row)
    return to_jsonable({"report": str(folder), "models": list(models), "delta_fit": rows,
                        "bounds": [lo, hi], "seconds": time.perf_counter() - t0})


def refit(folder, models=DEFAULT_MODELS, slabs="all", delta: float = 0.0) -> dict:
    """Fit ``models`` to the slabs ``slabs`` of the report in ``folder`` (module docstring);
    return {"slabs": [{"slab", "samples", "ranking", "fits", "residuals"}], "models", "delta",
    "seconds"} (residuals: md.analysis.joint_residuals.residual_structure of each fit). ``delta``
    smooths the friction of the FEM models at q = 0 (kramers.fem.AffineSolver; 0: Coulomb's, the
    report's): a profile over delta tests whether the cusp of exp(-kappa |u|) is what the data
    reject."""
    folder, hists, gdot, eps = _read(folder)
    models = _check_models(models)
    fem = FEMModel(**JOINT_FEM, delta=check_real("delta", delta, 0.0, DELTA_MAX))
    t0 = time.perf_counter()
    rows = []
    for k in _slabs(slabs, hists):
        row, fits = joint_slab_row(hists[k], k, models, fem, gdot, eps)
        if fits:
            row["residuals"] = {n: residual_structure(f, hists[k]) for n, f in fits.items()}
        rows.append(row)
    return to_jsonable({"report": str(folder), "models": list(models), "slabs": rows, "delta": fem.delta,
                        "shear_rate": gdot, "eps": eps, "seconds": time.perf_counter() - t0})
