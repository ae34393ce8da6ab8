"""The main job: MD -> interface VDF -> tracer-model fit -> analytic, FEM and Langevin -> report.

``python -m md report [--scene interface] [--quick] --out DIR`` runs the whole chain of the
paper (Sec. II and III B) on one scene and writes a report folder:

* ``summary.json`` -- every agreement number and timing (finite, or the stage says why not);
* ``report.md`` and ``index.html`` -- the page, with the PNG figures beside it:
  ``snapshot.png``, ``profiles.png``, ``vdf.png`` (measured P(u_x), P(u_y), P(u_z) at the interface
  with the three predictions), ``moments.png`` (rotated moments against theta), and a speed-
  against-error table of each solver;
* ``joint.npz`` -- the joint P(u_y, u_z) histograms of the slabs with their blocks, which
  ``python -m md joint DIR`` fits again with other models without the MD (md/jobs/joint_refit.py);
* ``md/`` -- the MD run: thermo.csv, trajectory.xyz (OVITO), checkpoint.npz, summary.json.

Stages: (1) MD of the scene by the paper's protocol (Sec. II B): random placement, WCA
equilibration, boundary-driven shear onset, then the sheared run through the run driver
(md/engine/driver.py), a frame classified every ``frame_every`` steps as ``md patterns`` does, until
plate+gas has held ``hold`` t0 (or the step cap); the plate+gas frames of that stretch are
analysed; (2) analysis: the phase of every analysed frame and, with an interface,
:func:`md.analysis.analyse_interface` (profiles, eps, slab VDFs and rotated moments, and the fits
of every forward model: first order, FEM of the full equation with and without the drag nu, on
the moments and on P(u_y), P(u_z); the per-slab table with the spatially resolved model); (3)
predictions, each drawn with its own fitted parameters: the first-order solution
(kramers.analytic), the FEM with drag (kramers.fem) and a Langevin ensemble at the (g, nu) of the
converged joint fit fem+drag (langevin; no gradient source, a = 0); (4) agreement numbers:
chi^2 per degree of freedom of each prediction against the measured marginals and moments
(measured standard errors), the drag test (delta chi^2 when nu is freed), the per-slab table and
seconds per fit against the parameter uncertainty (``fit_speed_vs_error`` in summary.json).

When the run ends without a plate+gas stretch (at least MIN_FIT_FRAMES frames), the fit is
refused: ``fit_refused`` in summary.json says why and the report says so in a line; the
predictions then use the paper's fitted parameters (preset ``interface-tracer``) against the
second half of the frames. ``--start plate`` starts from a pre-formed plate plus gas instead
(md/engine/initial.py, WCA 0.5 t0); ``--start imposed-profile`` adds the linear profile at the switch.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from kramers.scene import TracerScene
from langevin.ensemble import Save, integrate
from md.analysis import (
    HistogramDensity,
    Profiles,
    RotatedMoments,
    SlabVDF,
    analyse_interface,
    rotated_marginal,
)
from md.analysis.covariance import chi2 as cov_chi2
from md.analysis.fit import paper_fit
from md.analysis.joint import JointVDF, fit_models, moment_chi2
from md.analysis.joint_hist import dispersions, save_histograms
from md.analysis.joint_residuals import residual_structure
from md.analysis.models import FEMModel, bin_average
from md.analysis.phases import PhaseClassifier
from md.analysis.pipeline import fit_digest
from md.analysis.steady import RULE
from md.analysis.vdf import rotation_weights
from md.formats.xyz import read_xyz
from md.jobs.ensemble import run_seeds, seed_table, window_blocks, window_sums
from md.jobs.patterns import label_history
from md.jobs.report_page import figures, page, series_figure, speed_table
from md.scene import MDScene
from powdershear import (
    ParameterError,
    atomic_savez,
    atomic_write_json,
    check_choice,
    check_int,
    progress,
    result_metadata,
    to_jsonable,
)

__all__ = ["run_report", "report_scene", "SIZES"]

#: Run sizes (``quick`` skips the per-slab FEM fits and is a chain check, not a measurement).
#: Each of ``seeds`` MD runs follows the paper's protocol (Sec. II B): WCA for
#: ``equilibration_time`` t0, then the sheared run, a frame every ``sample_every`` steps
#: classified and its series recorded (the trajectory file every ``frame_every``), until its
#: steady plate+gas window (md.analysis.steady) is ``window`` t0 long or ``steps`` sheared steps
#: (the cap) have run. Five seeds of 70 t0 rather than three of 120: the error of the pooled
#: moments holds the variance between the seeds' states (DerSimonian-Laird tau^2), which only
#: more seeds reduce, and five of 70 t0 cost about a fifth more MD than three of 120
#: (docs/analysis.md: the seed spread and the <u_y^4> error of both).
WINDOW_DEFAULT = 70.0
SIZES = {
    "default": dict(N=10000, seeds=5, equilibration_time=100.0, steps=60000, sample_every=100,
                    frame_every=300,
                    window=WINDOW_DEFAULT, tracers=200_000, langevin_steps=2000, fem_tol=1e-6,
                    spatial_tracers=10000, spatial_time=20.0,
                    per_slab_models=("first-order", "spatial"),
                    joint_models=("first-order", "first-order-2psi", "first-order-2psi+ngrad", "fem",
                                  "fem+drag", "fem+drag+grad", "fem+drag+grad-2psi",
                                  "fem+drag+grad-2psi+ngrad", "fem+drag+grad-2psi+ngrad+aniso"),
                    joint_per_slab=("first-order", "first-order-2psi", "fem+drag")),
    "quick": dict(N=2000, seeds=2, equilibration_time=5.0, steps=12000, sample_every=100,
                  frame_every=200, window=8.0,
                  tracers=20_000, langevin_steps=400, fem_tol=1e-4, spatial_tracers=4000,
                  spatial_time=10.0, per_slab_models=("first-order", "spatial"),
                  joint_models=("first-order", "first-order-2psi"), joint_per_slab=()),
}
#: How the MD starts: "random" (the paper's protocol: random placement, WCA equilibration,
#: boundary-driven onset; the default), "plate" (a pre-formed plate plus gas, md/engine/initial.py, with
#: a WCA stage of PLATE_EQUILIBRATION t0) or "imposed-profile" (random placement, the linear
#: profile added at the switch: scene key impose_profile).
STARTS = ("random", "plate", "imposed-profile")
PLATE_EQUILIBRATION = 0.5
#: the pattern whose interface the report analyses and fits
FIT_PATTERN = "plate+gas"
#: fewest plate+gas frames a fit is made from (a run that ends before the label has held)
MIN_FIT_FRAMES = 4


# ------------------------------------------------------------------------------------------
# stages
# ------------------------------------------------------------------------------------------
def _stage_md(scene: MDScene, seeds: list[int], size: dict, out: Path, bar,
              start: str = "random") -> tuple[list, list, list, dict, dict]:
    """The seeds through md.jobs.ensemble (in parallel), each until its steady window has lasted
    ``window`` t0 or its cap. Returns the pooled window frames and their block labels (steady
    seeds only), the SeedRuns, the pooled engine summary and the protocol record
    (``fit_refused`` with the reason when no seed has a steady window)."""
    se = check_int("sample_every", min(size["sample_every"], max(scene.steps // 4, 1)), 1)
    fe = check_int("frame_every", max(size["frame_every"] // se, 1) * se, 1)
    placement = "plate" if start == "plate" else "random"
    runs = run_seeds(scene, seeds, out / "md", FIT_PATTERN, float(size["window"]), se, fe,
                     placement, on_done=lambda r: bar.update(0))
    steady = [r for r in runs if r.window.get("steady")]
    frames, labels = window_blocks(steady)
    sums = [r.summary for r in runs]
    md_sum = dict(sums[0])
    md_sum["steps"] = int(sum(x["steps"] for x in sums))
    md_sum["time"] = float(max(x["time"] for x in sums))
    md_sum["atom_steps_per_s"] = float(np.median([x["atom_steps_per_s"] for x in sums]))
    md_sum["energy_budget_residual"] = float(max(abs(x["energy_budget_residual"]) for x in sums))
    md_sum["per_seed"] = [{k: x.get(k) for k in ("steps", "time", "atom_steps_per_s",
                                                 "energy_budget_residual", "neighbor_rebuilds")}
                          for x in sums]
    per_seed = []
    for r in runs:
        times = [x["time"] for x in r.records]
        lab = [x.get("label") for x in r.records]
        per_seed.append({"seed": r.seed, "run_time_t0": r.summary["time"],
                         "stopped_early": r.stopped_early, "wall_seconds": r.wall_seconds,
                         "window": r.window, "history": label_history(times, lab),
                         "last_label": lab[-1] if lab else None})
    proto = {"placement": placement, "onset": scene.start,
             "equilibration_time_t0": scene.equilibration_time, "window_t0": float(size["window"]),
             "sample_every_t0": se * scene.dt, "frame_every_t0": fe * scene.dt,
             "max_time_t0": scene.steps * scene.dt,
             "seeds": per_seed, "steady_seeds": len(steady), "rule": RULE.to_dict(),
             "fit_refused": None}
    if len(frames) < MIN_FIT_FRAMES:
        why = "; ".join(f"seed {r.seed}: {r.window.get('reason')}" for r in runs)
        proto["fit_refused"] = f"no seed has a steady {FIT_PATTERN} window ({why})"
        # predictions only: the last half of each seed's frames, not a measurement
        frames, labels = [], []
        for r in runs:
            tr = read_xyz(out / "md" / f"seed{r.seed}" / "trajectory.xyz", shear_rate=scene.shear_rate)
            frames += tr[len(tr) // 2:]
            labels += [None] * (len(tr) - len(tr) // 2)
    elif len(steady) < len(runs):
        proto["note"] = ("seeds without a steady window are left out: "
                         + "; ".join(f"seed {r.seed}: {r.window.get('reason')}" for r in runs
                                     if not r.window.get("steady")))
    proto["analysed_frames"] = len(frames)
    return frames, labels, runs, md_sum, proto


def _stage_analysis(frames: list, labels: list) -> dict:
    # one classification per frame, as in the run (the five-variant confidence is for single
    # frames; over a window the share of frames with the majority label says the same)
    pc = PhaseClassifier(variants=False)
    for f in frames:
        pc.compute(f)
    label, share = pc.majority
    prof = Profiles(bin_width=1.0, reference="cluster")
    for f in frames:
        prof.compute(f)
    res = {"phase": label, "phase_agreement": share, "phase_reason": pc.results[-1].reason,
           "phase_per_frame": pc.labels, "profiles": prof, "frames": len(frames)}
    try:
        itf = prof.interface()
        res["interface"] = itf
        has_interface = label in ("plate+gas", "plate") or "+gas" in label
    except ParameterError as e:
        res["interface_error"] = str(e)
        has_interface = False
    res["has_interface"] = has_interface
    ref = "interface" if has_interface else "cluster"
    vdf = SlabVDF(width=1.0, reference=ref)
    rm = RotatedMoments(slab=(0.0, 1.0), reference=ref)
    for f, b in zip(frames, labels, strict=True):
        vdf.compute(f, block=b)
        rm.compute(f, block=b)
    res.update(vdf=vdf, moments=rm, reference=ref)
    return res


def _paper_fits(gdot: float, fem_model) -> dict:
    """The paper's fitted parameters as fits of each forward model (no interface to fit)."""
    fits = {}
    base = paper_fit(centered=True)
    base.shear_rate = gdot if gdot > 0 else base.shear_rate
    for name, fw in (("first-order", None), ("fem", fem_model), ("fem-vdf+drag", fem_model)):
        f = replace(base, forward=fw, model="first-order" if fw is None else "fem", extra={})
        fits[name] = f
    return fits


def _stage_fit(ana: dict, frames: list, labels: list, size: dict,
               seed: int) -> tuple[TracerScene, dict, object]:
    """Fits of every forward model by md.analysis.analyse_interface (or the paper's parameters
    when there is no interface). Returns the tracer scene of the first-order fit, the info block
    and the InterfaceAnalysis (None without an interface)."""
    base = TracerScene.preset("interface-tracer")
    gdot = frames[-1].shear_rate
    info = {"source": "", "parameters": {}, "uncertainties": {}}
    analysis = None
    fem_model = FEMModel()
    if ana["has_interface"]:
        try:
            analysis = analyse_interface(frames, shear_rate=gdot, fem_model=fem_model, seed=seed,
                                         blocks=labels,
                                         spatial_options=dict(tracers=size["spatial_tracers"],
                                                              time_units=size["spatial_time"]),
                                         per_slab_models=tuple(size["per_slab_models"]))
            fit = analysis.fits["first-order"]
            eps, eps_err = analysis.interface.eps, analysis.interface.eps_err
            ts = base.replace(kappa=fit.kappa, diffusion=fit.D, shear_rate=gdot, eps=eps,
                              gradient=fit.A, psi=float(fit.psi))
            info.update(source="each forward model fitted to the measured interface slab "
                               "(md.analysis.analyse_interface)",
                        parameters={"kappa": fit.kappa, "diffusion": fit.D, "eps": eps,
                                    "gradient": fit.A, "psi": fit.psi, "shear_rate": gdot,
                                    "mu_F0": fit.friction_force},
                        uncertainties={"kappa": fit.kappa_err, "diffusion": fit.D_err,
                                       "eps": eps_err, "gradient": fit.A_err, "psi": fit.psi_err},
                        chi2_dof=fit.chi2_dof, dof=fit.dof)
            info["fits"] = analysis.summary()["fits"]
            info["fits_objects"] = analysis.fits
            return ts, info, analysis
        except (ParameterError, RuntimeError, np.linalg.LinAlgError) as e:
            info["fit_error"] = str(e)
    info["source"] = ("paper's fitted parameters (preset interface-tracer)"
                      + ("" if ana["has_interface"] else ": no interface in this run"))
    ts = base.replace(shear_rate=gdot) if gdot > 0 else base
    info["parameters"] = {k: getattr(ts, k) for k in ("kappa", "diffusion", "shear_rate", "eps",
                                                       "gradient", "psi")}
    info["fits_objects"] = _paper_fits(gdot, fem_model)
    info["fits"] = {k: fit_digest(f) for k, f in info["fits_objects"].items()}
    return ts, info, analysis


#: The predictions of the report: name -> (fit of md.analysis.analyse_interface, label).
PREDICTIONS = {"analytic": ("first-order", "first order (paper), moment fit"),
               "fem": ("fem", "FEM full equation, moment fit, nu = 0"),
               "fem_drag": ("fem-vdf+drag", "FEM full equation with drag, P(u_y), P(u_z) fit")}


#: the joint histograms of the slabs [-3, 3) sigma, written beside summary.json
JOINT_FILE = "joint.npz"
#: per window frame: seed, time, main-slab samples and sums of the main quantities
#: (md.jobs.ensemble.window_sums; md.jobs.ensemble.table_from_sums reads it back)
FRAMES_FILE = "main_slab_frames.npz"

#: the paper's fitted tracer parameters (Sec. III B), beside which the joint fits are shown
PAPER_PARAMETERS = {"kappa": 1.3, "D": 5.2, "eps": 0.20, "A": 0.088, "psi": 2 * math.pi / 9}


#: the FEM forward model of the joint fits: the 2D bins reach |q| ~ 12, so a P2 mesh on R = 16
#: suffices (tests/test_md_joint.py recovers known parameters with it)
JOINT_FEM = dict(radius=16.0, order=2, h_max=1.5, h_min=0.02, grading=0.5)


def _joint_digest(fit, gdot: float, eps: float) -> dict:
    """A fit of md.analysis.joint in the paper's parameters: kappa, D = gamma-dot / (g kappa^2),
    eps A and A = eps A / eps, the angle(s); with the honesty fields."""
    v, e = fit.values, fit.errors
    k, g = v["kappa"], v["g"]
    D, D_err = fit.error_of(lambda p: gdot / (p["g"] * p["kappa"] ** 2)) if g > 0 else (math.nan, math.nan)
    d = {"model": fit.model, "description": fit.description, "k": fit.n_params,
         "values": dict(v), "errors": dict(e), "fixed": dict(fit.fixed), "D": D, "D_err": D_err,
         "A": v.get("epsA", 0.0) / eps if eps else math.nan, "converged": fit.converged,
         "reason": fit.reason, "evaluations": fit.evaluations, "at_bounds": list(fit.at_bounds),
         "degenerate": list(fit.degenerate), "correlation": np.asarray(fit.correlation).tolist(),
         "minus2logL": fit.minus2logL, "deviance": fit.deviance, "dof": fit.dof,
         "pearson_dof": fit.pearson / fit.pearson_dof if fit.pearson_dof else math.nan,
         "negative_mass": fit.negative_mass, "flagged": fit.flagged, "seconds": fit.seconds,
         "dispersion": fit.dispersion, "covariance_status": fit.covariance_status,
         "floor_cells": fit.floor_cells, "M_11": float(fit.predictions["M_11"])}
    d["kappa"] = k
    return d


#: a slab with fewer samples is not fitted
MIN_SLAB_SAMPLES = 2000


def joint_slab_row(h, lower: float, models, fem, gdot: float, eps: float) -> tuple[dict, dict]:
    """One slab [lower, lower + 1) of the joint per-slab table: the named models fitted to its
    histogram ``h`` and ranked (the report's and ``python -m md joint``'s settings). Returns the
    row (``slab``, ``samples``, and ``ranking`` and ``fits`` digests, or ``note``) and the
    JointFits by name ({} when too few samples)."""
    row = {"slab": [lower, lower + 1], "samples": int(h.total)}
    if h.total < MIN_SLAB_SAMPLES:
        row["note"] = "too few samples"
        return row, {}
    r = fit_models(h, tuple(models), fem=fem, dispersion="blocks")
    row["dispersion"] = dispersions(h)
    row["ranking"] = r["ranking"]
    row["fits"] = {n: _joint_digest(f, gdot, eps) for n, f in r["fits"].items()}
    return row, r["fits"]


def _stage_joint(frames: list, labels: list, moments, size: dict, gdot: float, eps: float,
                 folder: Path | None = None) -> dict:
    """The joint P(u_y, u_z) of the main slab fitted by each named model (md.analysis.joint;
    multinomial likelihood, errors inflated by the block dispersion), ranked by AIC and BIC;
    each fit's moments against the measured ones (block covariance); per slab the models of
    ``joint_per_slab`` (the first-order ones and the FEM with drag; the old per-slab fit of the
    marginals with drag is superseded by it). Only on a steady interface."""
    jv = JointVDF(width=1.0, bins=40, range=(-6.0, 6.0), reference="interface")
    for f, b in zip(frames, labels, strict=True):
        jv.compute(f, block=b)
    hists = {float(k): jv.histogram(jv.slab_of(k + 0.5)) for k in range(-3, 3)}
    if folder is not None:  # for `python -m md joint`: other models on the same data, no MD
        save_histograms(folder / JOINT_FILE, hists)
    fem = FEMModel(**JOINT_FEM)
    res = fit_models(hists[0.0], tuple(size["joint_models"]), fem=fem, dispersion="blocks")
    tensor = moments.tensor()
    vec, cov, lab = tensor
    i11 = lab.index((2, 1))
    stress = {"measured": float(vec[i11]), "error": float(math.sqrt(cov[i11, i11])), "models": {}}
    out = {"main": {"ranking": res["ranking"], "fits": {}, "moments": {}, "residuals": {},
                    "dispersion": dispersions(hists[0.0])},
           "shear_stress": stress, "per_slab": []}
    for name, fit in res["fits"].items():
        out["main"]["fits"][name] = _joint_digest(fit, gdot, eps)
        out["main"]["residuals"][name] = residual_structure(fit, hists[0.0])
        out["main"]["moments"][name] = moment_chi2(fit, tensor)
        m11 = float(fit.predictions["M_11"])
        stress["models"][name] = {"M_11": m11, "sign_ok": bool(np.sign(m11) == np.sign(vec[i11]))}
    for k in range(-3, 3) if size["joint_per_slab"] else ():
        out["per_slab"].append(joint_slab_row(hists[float(k)], k, size["joint_per_slab"], fem, gdot, eps)[0])
    return to_jsonable(out)


@dataclass(frozen=True)
class _DragParams:
    """The parameters a Langevin ensemble can carry (no gradient source, a = 0), and where they
    come from."""

    kappa: float
    g: float
    nu: float
    psi: float
    source: str
    a: float = 0.0


def _langevin_params(joint: dict | None, ff, name: str) -> _DragParams:
    """The joint fit ``fem+drag`` of the main slab when it converged and is not flagged (the
    converged fit of the drag model, on P(u_y, u_z)); else the marginal fit ``ff``."""
    jf = ((joint or {}).get("main") or {}).get("fits", {}).get("fem+drag")
    if jf and jf["converged"] and not jf["flagged"]:
        v = jf["values"]
        return _DragParams(v["kappa"], v["g"], v["nu"], v["psi"], "the joint fit fem+drag of P(u_y, u_z)")
    return _DragParams(ff.kappa, ff.g, ff.nu, ff.psi, f"the fit {name}")


def _stage_theory(ts: TracerScene, fit_info: dict, size: dict, seed: int, bar,
                  joint: dict | None = None) -> dict:
    """Each prediction with its own fitted parameters; the Langevin ensemble at the (g, nu) of the
    FEM fit with drag (it cannot carry the gradient source: a = 0): the joint one when it
    converged (:func:`_langevin_params`)."""
    fits = fit_info["fits_objects"]
    out = {"tracer_scene": ts, "params": ts.dimensionless(), "fits": fits}
    t0 = time.perf_counter()
    fa = fits["first-order"]
    out["analytic"] = fa.solution()
    out["analytic"].marginal_velocity("y", np.linspace(-6, 6, 101))  # a timed 101-point marginal
    out["analytic_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fem_key = "fem-vdf+drag" if fits.get("fem-vdf+drag") is not None else "fem"
    ff = fits[fem_key]
    out["fem"] = ff.forward.solution(ff.g, ff.nu, ff.a)
    out["fem_seconds"] = time.perf_counter() - t0
    bar.update(1)
    t0 = time.perf_counter()
    lp = _langevin_params(joint, ff, fem_key)
    lan = integrate({"g": lp.g, "nu": lp.nu}, "strang", tracers=size["tracers"],
                    steps=size["langevin_steps"], dt=0.05 if lp.nu > 0 else 0.1, seed=seed,
                    save=Save(histograms=True, bins=120, q_max=12.0), warn=False)
    out["langevin"] = lan
    out["fem_fit"] = ff
    out["langevin_fit"] = lp
    out["langevin_seconds"] = time.perf_counter() - t0
    return out


def _fit_rotated_moments(fit, thetas) -> dict:
    out = {}
    for n in (2, 3, 4):
        M = fit.model_moments(n)
        for axis in ("y", "z"):
            out[f"{axis}{n}"] = rotation_weights(n, thetas, axis) @ M
    return out


def _langevin_samples(th: dict) -> tuple[np.ndarray, np.ndarray]:
    """(u_y, u_z) of the Langevin tracers, rotated by the psi and scaled by the kappa of the fit
    whose (g, nu) it ran at, centred."""
    f = th["langevin_fit"]
    q = th["langevin"].final_q
    ang, rad = np.arctan2(q[:, 1], q[:, 0]) + f.psi, np.hypot(q[:, 0], q[:, 1]) / f.kappa
    uy, uz = rad * np.cos(ang), rad * np.sin(ang)
    return uy - uy.mean(), uz - uz.mean()


def _langevin_predictions(th: dict, thetas: np.ndarray, edges: np.ndarray) -> tuple[dict, dict, dict]:
    """Rotated moments, Cartesian moments {n: M_(n-k, k)} and bin-averaged marginals of the
    Langevin samples (rotated and scaled as in :func:`_langevin_samples`)."""
    f = th["langevin_fit"]
    k, psi = f.kappa, f.psi
    lan = th["langevin"]
    uy, uz = _langevin_samples(th)
    cart = {n: np.array([np.mean(uy ** (n - j) * uz**j) for j in range(n + 1)]) for n in (2, 3, 4)}
    mom = {f"{axis}{n}": rotation_weights(n, thetas, axis) @ cart[n] for n in (2, 3, 4)
           for axis in ("y", "z")}
    R = math.sqrt(2.0) * float(lan.hist2d.bin_edges[0][-1])
    hd = HistogramDensity(lan.hist2d)
    marg = {axis: bin_average(lambda u, axis=axis: k * rotated_marginal(hd, axis, k * u, psi, R), edges)
            for axis in ("y", "z")}
    return mom, cart, marg


def _compare(ana: dict, th: dict) -> dict:
    """Agreement of each prediction (its own parameters) with the measured VDFs and moments of the
    main slab, chi^2 with the block covariance (md.analysis.covariance): P(u_y), P(u_z) on the
    bins with >= 10 counts; the moments of each order on its Cartesian moments."""
    vdf, rm = ana["vdf"], ana["moments"]
    pdf, perr = vdf.pdf()
    slab = vdf.slab_of(0.5)
    u = vdf.bin_centers
    edges = vdf.bin_edges
    counts = vdf.bin_counts[slab]
    fits = th["fits"]
    thetas = rm.thetas
    marg = {ax: {} for ax in ("y", "z")}
    mom_pred, cart_pred = {}, {}
    for name, (key, _) in PREDICTIONS.items():
        f = fits.get(key)
        if f is None:
            continue
        py, pz = f.marginals(edges)
        marg["y"][name], marg["z"][name] = py, pz
        mom_pred[name] = _fit_rotated_moments(f, thetas)
        cart_pred[name] = {n: np.asarray(f.model_moments(n), float) for n in (2, 3, 4)}
    mom_pred["langevin"], cart_pred["langevin"], lm = _langevin_predictions(th, thetas, edges)
    for ax in ("y", "z"):
        marg[ax]["langevin"] = lm[ax]
    names = list(mom_pred)
    preds, agree = {}, {"vdf_chi2_per_dof": {}, "moments_chi2_per_dof": {}, "vdf_bins": {},
                        "covariance": {"blocks": vdf.blocks_used},
                        "predictions": {n: (PREDICTIONS[n][1] if n in PREDICTIONS else
                                            "Langevin ensemble at the (g, nu) of "
                                            f"{th['langevin_fit'].source}, a = 0") for n in names}}
    for ai, axis in ((1, "y"), (2, "z")):
        meas = pdf[slab, ai]
        bc = vdf.pdf_covariance(slab, axis)
        agree["covariance"][f"shrinkage_{axis}"] = bc.shrinkage
        use = counts[ai] >= 10
        preds[axis] = {"u": u, "measured": meas, "stderr": perr[slab, ai], "used": use, **marg[axis]}
        for name in names:
            c, n = cov_chi2(meas, marg[axis][name], bc.cov, use=use)
            agree["vdf_chi2_per_dof"][f"{name}_{axis}"] = c / n if n else math.nan
            agree["vdf_bins"][axis] = n
    bcm = rm.moment_block_covariance((2, 3, 4), 0)
    agree["covariance"]["shrinkage_moments"] = bcm[0].shrinkage if bcm is not None else None
    for n in (2, 3, 4):
        vec, cov, _ = rm.cartesian_moments((n,), 0)
        for name in names:
            c, k = cov_chi2(vec, cart_pred[name][n], cov)
            agree["moments_chi2_per_dof"][f"{name}_order{n}"] = c / k if k else math.nan
    mom_meas, mom_err = rm.moments, rm.stderr
    rel = {}
    for name, mp in mom_pred.items():
        a2 = np.concatenate([mp["y2"], mp["z2"]])
        m2 = np.concatenate([mom_meas["y2"], mom_meas["z2"]])
        rel[name] = float(np.sqrt(np.mean(((a2 - m2) / m2) ** 2)))
    agree["second_moment_rms_relative_residual"] = rel
    return {"vdf": preds, "moments": {"theta": thetas, "measured": mom_meas, "stderr": mom_err,
                                      "predicted": mom_pred}, "agreement": agree, "names": names}


# ------------------------------------------------------------------------------------------
# entry point
# ------------------------------------------------------------------------------------------
def report_scene(base: MDScene, size_name: str = "default", start: str = "random") -> MDScene:
    """The scene at the report's run size (N, equilibration time, sheared-step cap) for
    ``start`` (the pre-formed plate keeps a short WCA stage; imposed-profile sets the scene's
    impose_profile)."""
    size = SIZES[check_choice("size", size_name, tuple(SIZES))]
    start = check_choice("start", start, STARTS)
    eq = PLATE_EQUILIBRATION if start == "plate" else float(size["equilibration_time"])
    sc = replace(base, N=int(size["N"]), equilibration_time=eq, steps=int(size["steps"]))
    return sc.replace(impose_profile=True) if start == "imposed-profile" else sc


def run_report(scene: MDScene | None = None, seed: int = 0, out="report", quick: bool = False,
               scene_name: str = "interface", size_overrides: dict | None = None,
               show_progress: bool | None = None, start: str = "random",
               seeds: int | None = None) -> dict:
    """Run the chain and write the report folder; return the summary (also summary.json).

    ``seeds`` independent runs (default: the size's, 5 by default, 2 with ``quick``) with seeds
    ``seed, seed + 1, ...`` run in parallel; each is measured in its steady window only
    (md.jobs.ensemble) and the windows are pooled. ``scene`` is run as given (use
    :func:`report_scene` for the report's sizes; its ``steps`` caps each seed's sheared run).
    When no seed reaches a steady plate+gas window, the fit is refused (``fit_refused`` in the
    summary and a line in the report) and the predictions use the paper's fitted parameters.
    """
    t_start = time.perf_counter()
    seed = check_int("seed", seed, 0, 2**31 - 1)
    size_name = "quick" if quick else "default"
    size = dict(SIZES[size_name])
    size.update(size_overrides or {})
    n_seeds = check_int("seeds", size["seeds"] if seeds is None else seeds, 1, 64)
    seed_list = [seed + k for k in range(n_seeds)]
    start = check_choice("start", start, STARTS)
    if scene is None:
        scene = report_scene(MDScene.preset("interface"), size_name, start)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    stages = progress(total=5, desc="report", enabled=show_progress)
    t0 = time.perf_counter()
    frames, labels, runs, md_sum, protocol = _stage_md(scene, seed_list, size, out, stages, start)
    timings["md_seconds"] = time.perf_counter() - t0
    stages.update(1)
    t0 = time.perf_counter()
    sums = window_sums(runs)
    if len(sums["seed"]):  # the seed table can be redone at any blocking from this file
        atomic_savez(out / FRAMES_FILE, **sums)
    ensemble = {"pattern": FIT_PATTERN, "window_t0": float(size["window"]), "rule": RULE.to_dict(),
                "seeds": seed_list, "seed_table": seed_table(runs, sums=sums)}
    ana = _stage_analysis(frames, labels)
    if protocol["fit_refused"]:  # the decision whether to fit: only a steady plate+gas window
        ana["has_interface"] = False
    timings["analysis_seconds"] = time.perf_counter() - t0
    stages.update(1)
    t0 = time.perf_counter()
    ts, fit_info, analysis = _stage_fit(ana, frames, labels, size, seed)
    if analysis is not None:  # compare in the slabs the fits saw
        ana["vdf"], ana["moments"] = analysis.vdf, analysis.moments
    if protocol["fit_refused"]:
        fit_info["fit_refused"] = protocol["fit_refused"]
        fit_info["source"] = f"not fitted ({protocol['fit_refused']}); " + fit_info["source"]
    timings["fit_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    joint = None
    if analysis is not None and not protocol["fit_refused"]:
        joint = _stage_joint(frames, labels, ana["moments"], size, frames[-1].shear_rate,
                             analysis.interface.eps, out)
    timings["joint_fit_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    th = _stage_theory(ts, fit_info, size, seed, stages, joint)
    timings["theory_seconds"] = time.perf_counter() - t0
    stages.update(1)
    t0 = time.perf_counter()
    cmp = _compare(ana, th)
    files = figures(out, frames, ana, cmp)
    files["series"] = series_figure(out, [{"seed": r.seed, "records": r.records, "window": r.window}
                                          for r in runs])
    timings["report_seconds"] = time.perf_counter() - t0
    stages.update(1)
    stages.close()
    timings["total_seconds"] = time.perf_counter() - t_start
    fa, ff, lp = th["fits"]["first-order"], th["fem_fit"], th["langevin_fit"]
    fit_info.pop("fits_objects", None)
    asum = analysis.summary() if analysis is not None else {}
    itf = ana.get("interface")
    summary = {
        "scene_name": scene_name,
        "size": size_name,
        "start": start,
        "model": md_sum["model"],
        "protocol": protocol,
        "ensemble": ensemble,
        "fit_refused": protocol["fit_refused"],
        "md": {k: md_sum[k] for k in ("N", "steps", "time", "atom_steps_per_s", "neighbor_rebuilds",
                                      "energy_budget_residual", "temperature",
                                      "potential_energy_per_particle", "shear_stress", "per_seed")},
        "analysis": {"phase": ana["phase"], "phase_agreement": ana["phase_agreement"],
                     "phase_reason": ana["phase_reason"], "frames": ana["frames"],
                     "has_interface": ana["has_interface"], "reference": ana["reference"],
                     "interface": itf.to_dict() if itf is not None else None},
        "fit": fit_info,
        "theory": {"g": fa.g, "a": fa.a, "nu": 0.0, "psi": fa.psi,
                   "fem_g": ff.g, "fem_a": ff.a, "fem_nu": ff.nu, "fem_psi": ff.psi,
                   "fem_steady": th["fem"].steady, "fem_steady_reason": th["fem"].steady_reason,
                   "fem_error_estimate": th["fem"].error_estimate, "fem_radius": th["fem"].radius,
                   "fem_mass": th["fem"].mass, "fem_dofs": th["fem"].dofs,
                   "langevin_g": lp.g, "langevin_nu": lp.nu, "langevin_kappa": lp.kappa,
                   "langevin_psi": lp.psi, "langevin_source": lp.source,
                   "langevin_stationary": th["langevin"].stationary,
                   "langevin_moments": th["langevin"].moments,
                   "fem_moments": th["fem"].summary_moments(),
                   "analytic_moments": th["analytic"].closed_form_summary()},
        "agreement": cmp["agreement"],
        "joint": joint,
        "drag": asum.get("drag"),
        "per_slab": asum.get("per_slab"),
        "spatial": asum.get("spatial"),
        "fit_speed_vs_error": asum.get("speed_vs_error"),
        "interface_timings": asum.get("timings"),
        "speed_vs_error": speed_table(md_sum, th),
        "figures": files,
        "timings": timings,
    }
    summary["meta"] = result_metadata(scene, seed, timings, tracer_scene=ts.to_dict())
    summary["meta"]["seeds"] = seed_list
    summary = to_jsonable(summary)
    atomic_write_json(out / "summary.json", summary)
    page(out, summary, files)
    return summary
