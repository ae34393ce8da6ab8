"""One interface analysis with one set of defaults (paper Sec. III B): what the report,
``python -m md analyze --fit`` and notebook 04 all call.

:func:`analyse_interface` runs the chain classify-free part of the interface study on frames of a
plate+gas run:

1. profiles in the cluster frame, the tanh interface fit and eps, the local shear rate in the gas;
2. slab VDFs (``reference='interface'``, slabs of width sigma from ``slabs[0]`` to ``slabs[1]``
   sigma, both interfaces pooled) and the rotated moments of the main slab ``slab``;
3. in the main slab, the tracer fits of every forward model (md.analysis.models): the paper's
   first order on the moments; the FEM of the full equation on the moments without and with the
   viscous drag nu; the FEM on P(u_y), P(u_z) jointly with the drag; the change of chi^2 when nu
   is freed says whether the data want a drag;
4. per slab: the first-order moment fit, the FEM VDF fit with drag, and the spatially resolved
   model (md.analysis.spatial, one closure for all slabs), each with chi^2/dof of P(u_y), P(u_z)
   and of the moments of each order, with the samples and blocks behind them;
5. seconds per fit against the parameter uncertainty.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from md.analysis.fit import fit_model, fit_tracer, vdf_chi2, vdf_data
from md.analysis.models import FEMModel
from md.analysis.profiles import Profiles
from md.analysis.spatial import md_slab_statistics, slab_chi2, spatial_prediction
from md.analysis.vdf import RotatedMoments, SlabVDF
from powdershear import ParameterError

__all__ = ["analyse_interface", "InterfaceAnalysis", "DEFAULTS", "fit_digest"]

#: The one set of defaults.
DEFAULTS = dict(slab=(0.0, 1.0), slabs=(-3, 3), eps_definition="slope", centered=True,
                orders=(2, 3, 4), weights="diagonal", shared_psi=True, bins=60, vrange=(-6.0, 6.0),
                profile_bin=0.5, per_slab=True, spatial=True, models=("first-order", "fem"),
                per_slab_models=("first-order", "fem-vdf+drag", "spatial"),
                spatial_options=dict(relaxation=2.0, drag_share=1.0, tracers=10000, time_units=20.0,
                                     burn_time=5.0))


@dataclass
class InterfaceAnalysis:
    """Results of :func:`analyse_interface` (see the module docstring)."""

    profiles: object
    interface: object
    local_shear_rate: tuple
    shear_rate: float
    moments: object
    vdf: object
    main_slab: int
    fits: dict = field(default_factory=dict)
    drag: dict = field(default_factory=dict)
    per_slab: list = field(default_factory=list)
    spatial: dict | None = None
    speed_vs_error: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    errors: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """A JSON-ready digest (fits without covariances)."""
        fits = {}
        for k, f in self.fits.items():
            fits[k] = fit_digest(f)
        return {"shear_rate": self.shear_rate, "interface": self.interface.to_dict(),
                "local_shear_rate": {"value": self.local_shear_rate[0],
                                     "stderr": self.local_shear_rate[1]},
                "main_slab": {"range": [float(self.vdf.slab_edges[self.main_slab]),
                                        float(self.vdf.slab_edges[self.main_slab + 1])],
                              "samples": int(self.moments.count), "frames": int(self.moments.frames)},
                "fits": fits, "drag": self.drag, "per_slab": self.per_slab,
                "spatial": None if self.spatial is None else {
                    k: v for k, v in self.spatial.items() if k in ("closure", "run", "options")},
                "speed_vs_error": self.speed_vs_error, "timings": self.timings,
                "errors": self.errors}


def fit_digest(f) -> dict:
    d = {"model": f.model, "kind": f.kind, "kappa": f.kappa, "kappa_err": f.kappa_err, "D": f.D,
         "D_err": f.D_err, "g": f.g, "g_err": f.extra.get("g_err"), "a": f.a, "epsA": f.epsA,
         "epsA_err": f.epsA_err, "psi": f.psi, "psi_err": f.psi_err, "psi_grad": f.psi_grad,
         "psi_grad_err": f.psi_grad_err, "nu": f.nu, "nu_err": f.nu_err, "A": f.A, "A_err": f.A_err,
         "friction_force": f.friction_force, "chi2_dof": f.chi2_dof, "dof": f.dof,
         "seconds": f.extra.get("seconds"), "solves": f.extra.get("solves"),
         "centered": f.centered, "converged": f.extra.get("converged"),
         "nfev": f.extra.get("nfev"), "max_nfev": f.extra.get("max_nfev")}
    if d["converged"] is False:  # a least-squares fit stopped by its evaluation cap
        d["reason"] = f"stopped at its cap of {d['max_nfev']} evaluations"
    return d


def _moment_chi2(fit, vec, cov, labels) -> dict:
    out = {}
    for n in sorted({n for n, _ in labels}):
        sel = [i for i, (m, _) in enumerate(labels) if m == n]
        r = vec[sel] - fit.model_moments(n)
        try:
            out[f"moments{n}"] = float(r @ np.linalg.solve(cov[np.ix_(sel, sel)], r)) / len(sel)
        except np.linalg.LinAlgError:
            out[f"moments{n}"] = math.nan
    return out


def _fit_row(fit, vdf, j, orders) -> dict:
    d = vdf_data(vdf, j)
    py, pz = fit.marginals(vdf.bin_edges)
    c = vdf_chi2(d, py, pz)
    row = {"P(u_y)": c["y"], "P(u_z)": c["z"], "bins_y": c["y_bins"], "bins_z": c["z_bins"]}
    vec, cov, labels = vdf.cartesian_moments(orders, j)
    row.update(_moment_chi2(fit, vec, cov, labels))
    row.update(kappa=fit.kappa, g=fit.g, a=fit.a, psi=fit.psi, nu=fit.nu, fit_chi2_dof=fit.chi2_dof,
               seconds=fit.extra.get("seconds"), converged=fit.extra.get("converged", True))
    return row


def analyse_interface(frames, shear_rate: float | None = None, fem_model=None, seed: int = 0,
                      progress=None, blocks=None, **options) -> InterfaceAnalysis:
    """Analyse the interface of plate+gas frames (module docstring).

    Parameters
    ----------
    frames : sequence of md.core.frame.Frame
        Frames of a plate+gas run (a steady window; md.analysis.steady).
    shear_rate : float, optional
        gamma-dot* (default: the last frame's).
    fem_model : md.analysis.models.FEMModel, optional
        A forward model to reuse (assembled once).
    seed : int
        Seed of the spatially resolved model's tracers.
    progress : callable, optional
        ``progress(done, total)`` after each slab.
    blocks : sequence, optional
        One block label per frame (e.g. ``(seed, k)``); the VDF and moment errors and
        covariances then come from these blocks (md.analysis.covariance), which is how
        independent runs are pooled.
    **options
        Override :data:`DEFAULTS` (slab, slabs, eps_definition, centered, orders, weights,
        shared_psi, bins, vrange, profile_bin, per_slab, spatial, spatial_options, models,
        per_slab_models).

    Returns
    -------
    InterfaceAnalysis

    Raises
    ------
    ParameterError
        When there is no interface to fit, on unknown options or mismatched block labels.
    """

    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise ParameterError("options", sorted(unknown), f"names of {sorted(DEFAULTS)}")
    opt = {**DEFAULTS, **options}
    opt["spatial_options"] = {**DEFAULTS["spatial_options"], **(options.get("spatial_options") or {})}
    frames = list(frames)
    if not frames:
        raise ParameterError("frames", 0, "at least one frame")
    blocks = [None] * len(frames) if blocks is None else list(blocks)
    if len(blocks) != len(frames):
        raise ParameterError("blocks", len(blocks), f"one label per frame ({len(frames)})")
    gd = float(frames[-1].shear_rate if shear_rate is None else shear_rate)
    timings = {}
    t0 = time.perf_counter()
    prof = Profiles(bin_width=opt["profile_bin"], reference="cluster")
    lo, hi = (float(x) for x in opt["slab"])
    width = hi - lo
    vdf = SlabVDF(width=width, reference="interface", bins=opt["bins"], range=opt["vrange"],
                  center=opt["centered"], origin=lo)
    rm = RotatedMoments(slab=(lo, hi), reference="interface", center=opt["centered"],
                        bins=opt["bins"], range=opt["vrange"])
    for f, b in zip(frames, blocks, strict=True):
        prof.compute(f)
        vdf.compute(f, block=b)
        rm.compute(f, block=b)
    itf = prof.interface(opt["eps_definition"])
    L = frames[-1].box_length
    try:
        loc = prof.local_shear_rate((itf.half_thickness + 1.0, 0.5 * L - 1.0))
    except ParameterError:
        loc = (math.nan, math.nan)
    main = vdf.slab_of(0.5 * (lo + hi))
    timings["measure_seconds"] = time.perf_counter() - t0
    res = InterfaceAnalysis(prof, itf, loc, gd, rm, vdf, main, options=opt)
    orders = tuple(opt["orders"])
    common = dict(eps=itf.eps, eps_err=itf.eps_err)
    t0 = time.perf_counter()
    fits = res.fits
    fits["first-order"] = fit_model(rm, gd, "first-order", orders=orders, weights=opt["weights"],
                                    shared_psi=opt["shared_psi"], **common)
    fits["first-order"].extra["seconds"] = time.perf_counter() - t0
    use_fem = "fem" in opt["models"]
    fm = None
    if use_fem:
        fm = fem_model if fem_model is not None else FEMModel()
        timings["fem_setup_seconds"] = fm.solver.setup_seconds if fem_model is None else 0.0
    start = fits["first-order"]
    for name, kw in (("fem", dict(fit_nu=False)), ("fem+drag", dict(fit_nu=True))) if use_fem else ():
        try:
            fits[name] = fit_model(rm, gd, fm, orders=orders, weights=opt["weights"],
                                   shared_psi=opt["shared_psi"], start=start, **kw, **common)
        except (ParameterError, np.linalg.LinAlgError, ValueError) as e:
            res.errors[name] = str(e)
    try:
        fits["first-order-vdf"] = fit_model(vdf, gd, "first-order", kind="vdf", slab=main,
                                            start=start, **common)
        if use_fem:
            fits["fem-vdf+drag"] = fit_model(vdf, gd, fm, kind="vdf", slab=main, fit_nu=True,
                                             start=fits.get("fem", start), **common)
            fits["fem-vdf"] = fit_model(vdf, gd, fm, kind="vdf", slab=main, fit_nu=False,
                                        start=fits.get("fem", start), **common)
    except (ParameterError, np.linalg.LinAlgError, ValueError) as e:
        res.errors["vdf"] = str(e)
    timings["fit_seconds"] = time.perf_counter() - t0
    # does the data want a drag? chi^2 (not per dof) with and without nu
    for kind, a, b in (("moments", "fem", "fem+drag"), ("vdf", "fem-vdf", "fem-vdf+drag")):
        if a in fits and b in fits:
            fa, fb = fits[a], fits[b]
            res.drag[kind] = {"nu": fb.nu, "nu_err": fb.nu_err,
                              "chi2_without": fa.chi2_dof * fa.dof, "dof_without": fa.dof,
                              "chi2_with": fb.chi2_dof * fb.dof, "dof_with": fb.dof,
                              "delta_chi2": fa.chi2_dof * fa.dof - fb.chi2_dof * fb.dof,
                              "nu_at_bound": fb.extra.get("nu_at_bound", False)}
    for name, f in fits.items():
        errs = {"kappa": f.kappa_err, "g": f.extra.get("g_err"), "epsA": f.epsA_err, "psi": f.psi_err}
        if f.nu_err is not None:
            errs["nu"] = f.nu_err
        res.speed_vs_error.append({
            "fit": name, "model": f.model, "kind": f.kind, "seconds": f.extra.get("seconds"),
            "solves": f.extra.get("solves", 0), "evaluations": f.extra.get("evaluations"),
            "relative_error_kappa": f.kappa_err / f.kappa if f.kappa else math.nan,
            "relative_error_g": (f.extra.get("g_err") or math.nan) / f.g if f.g else math.nan,
            "errors": errs, "chi2_dof": f.chi2_dof})
    # per slab
    s0, s1 = opt["slabs"]
    slabs = [vdf.slab_of(lo + (k + 0.5) * width) for k in range(int(s0), int(s1))]
    spatial = None
    if opt["spatial"] and "spatial" in opt["per_slab_models"]:
        t0 = time.perf_counter()
        try:
            so = opt["spatial_options"]
            spatial = spatial_prediction(frames, vdf, slabs, seed=seed, **so)
            spatial["options"] = dict(so)
            spatial["closure"] = spatial["tables"].info | {"temperature": None}
        except (ParameterError, ValueError) as e:
            res.errors["spatial"] = str(e)
        timings["spatial_seconds"] = time.perf_counter() - t0
    res.spatial = spatial
    if opt["per_slab"]:
        t0 = time.perf_counter()
        mds = md_slab_statistics(vdf, slabs, orders)
        for i, (j, md) in enumerate(zip(slabs, mds, strict=True)):
            row = {"slab": [md["lo"], md["hi"]], "samples": md["samples"], "frames": md["frames"],
                   "blocks": md["blocks"], "models": {}}
            if md["samples"] < 50 or md["moments"] is None:
                row["note"] = "too few samples"
                res.per_slab.append(row)
                continue
            try:
                f1 = fit_tracer((md["moments"], md["covariance"], md["labels"]), gd,
                                centered=opt["centered"])
                row["models"]["first-order"] = _fit_row(f1, vdf, j, orders)
                if use_fem and "fem-vdf+drag" in opt["per_slab_models"]:
                    ff = fit_model(vdf, gd, fm, kind="vdf", slab=j, fit_nu=True, start=f1)
                    row["models"]["fem-vdf+drag"] = _fit_row(ff, vdf, j, orders)
            except (ParameterError, np.linalg.LinAlgError, ValueError) as e:
                row["note"] = str(e)
            if spatial is not None and spatial["slabs"][i].get("samples", 0) > 0:
                sp = spatial["slabs"][i]
                c = slab_chi2(md, {"pdf": np.array([sp["pdf"][0], sp["pdf"][1]]),
                                   "stderr": np.array([sp["stderr"][0], sp["stderr"][1]]),
                                   "moments": sp["moments"], "covariance": sp["covariance"]})
                c["tracer_samples"] = sp["samples"]
                row["models"]["spatial"] = c
            res.per_slab.append(row)
            if progress is not None:
                progress(i + 1, len(slabs))
        timings["per_slab_seconds"] = time.perf_counter() - t0
    res.timings = timings
    return res
