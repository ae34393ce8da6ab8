"""Fit the joint P(u_y, u_z) of a finished report again: other models, other slabs, no MD.

``python -m md joint DIR [--models a,b,...] [--slabs all|main|-3,-2,...]`` reads the histograms
the main job wrote (``DIR/joint.npz``, md/jobs/report.py) and the shear rate and eps of its
``summary.json``, fits each named model (md.analysis.joint.JOINT_MODELS) to each slab with the
report's own settings (multinomial likelihood, block dispersion, the report's FEM mesh) and ranks
them per slab. The report's own fits take the 10-minute budget of the main job; this command is
where a slow model (``fem+drag+grad-2psi``, 15-30 s a slab) is fitted in every slab.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from md.analysis.joint import JOINT_MODELS
from md.analysis.joint_hist import load_histograms
from md.analysis.joint_residuals import residual_structure
from md.analysis.models import FEMModel
from md.jobs.report import JOINT_FEM, JOINT_FILE, joint_slab_row
from powdershear import ParameterError, check_real, to_jsonable

__all__ = ["refit", "DEFAULT_MODELS"]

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


def refit(folder, models=DEFAULT_MODELS, slabs="all", delta: float = 0.0) -> dict:
    """Fit ``models`` to the slabs ``slabs`` of the report in ``folder`` (module docstring);
    return {"slabs": [{"slab", "samples", "ranking", "fits", "residuals"}], "models", "delta",
    "seconds"} (residuals: md.analysis.joint_residuals.residual_structure of each fit). ``delta``
    smooths the friction of the FEM models at q = 0 (kramers.fem.AffineSolver; 0: Coulomb's, the
    report's): a profile over delta tests whether the cusp of exp(-kappa |u|) is what the data
    reject."""
    folder = Path(folder)
    path = folder / JOINT_FILE
    if not path.is_file():
        raise ParameterError("folder", str(folder),
                             f"a report folder with {JOINT_FILE} (python -m md report)")
    models = tuple(models)
    bad = [m for m in models if m not in JOINT_MODELS]
    if bad or not models:
        raise ParameterError("models", ",".join(models), "names among " + ", ".join(JOINT_MODELS))
    summ = json.loads((folder / "summary.json").read_text())
    gdot = float(summ["meta"]["scene"]["shear_rate"])
    eps = float(summ["analysis"]["interface"]["eps"])
    hists = load_histograms(path)
    fem = FEMModel(**JOINT_FEM, delta=check_real("delta", delta, 0.0, 5.0))
    t0 = time.perf_counter()
    rows = []
    for k in _slabs(slabs, hists):
        row, fits = joint_slab_row(hists[k], k, models, fem, gdot, eps)
        if fits:
            row["residuals"] = {n: residual_structure(f, hists[k]) for n, f in fits.items()}
        rows.append(row)
    return to_jsonable({"report": str(folder), "models": list(models), "slabs": rows, "delta": fem.delta,
                        "shear_rate": gdot, "eps": eps, "seconds": time.perf_counter() - t0})
