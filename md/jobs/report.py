"""The main job: MD -> interface VDF -> tracer-model fit -> analytic, FEM and Langevin -> report.

``python -m md report [--scene interface] [--quick] --out DIR`` runs the whole chain of the
paper (Sec. II and III B) on one scene and writes a report folder:

* ``summary.json`` -- every agreement number and timing (finite, or the stage says why not);
* ``report.md`` and ``index.html`` -- the page, with the PNG figures beside it:
  ``snapshot.png``, ``profiles.png``, ``vdf.png`` (measured P(u_x), P(u_y), P(u_z) at the interface
  with the three predictions), ``moments.png`` (rotated moments against theta), and a speed-
  against-error table of each solver;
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
(kramers.analytic), the FEM with drag (kramers.fem) and a Langevin ensemble at the FEM's (g, nu)
(langevin; no gradient source, a = 0); (4) agreement numbers: chi^2 per degree of freedom of
each prediction against the measured marginals and moments (measured standard errors), the drag
test (delta chi^2 when nu is freed), the per-slab table and seconds per fit against the
parameter uncertainty (``fit_speed_vs_error`` in summary.json).

When the run ends without a plate+gas stretch (at least MIN_FIT_FRAMES frames), the fit is
refused: ``fit_refused`` in summary.json says why and the report says so in a line; the
predictions then use the paper's fitted parameters (preset ``interface-tracer``) against the
second half of the frames. ``--start plate`` starts from a pre-formed plate plus gas instead
(md/engine/initial.py, WCA 0.5 t0); ``--start imposed-profile`` adds the linear profile at the switch.
"""

from __future__ import annotations

import html
import math
import time
from dataclasses import replace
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
from md.analysis.fit import paper_fit
from md.analysis.models import FEMModel, bin_average
from md.analysis.phases import PhaseClassifier, classify
from md.analysis.pipeline import _fit_digest
from md.analysis.vdf import rotation_weights
from md.engine.driver import RunPlan, run
from md.jobs.patterns import label_history, stable_since
from md.scene import MDScene
from powdershear import (
    ParameterError,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    check_choice,
    check_int,
    progress,
    result_metadata,
    to_jsonable,
)

__all__ = ["run_report", "report_scene", "SIZES"]

#: Run sizes. ``default`` finishes within ~10 minutes on 2 cores (measured: 3 minutes beside two
#: niced MD runs), ``quick`` within a minute (measured: 20 s; it skips the per-slab FEM fits).
#: The MD runs the paper's protocol (Sec. II B): WCA for ``equilibration_time`` t0, then the
#: sheared run, a frame every ``frame_every`` steps classified as it comes (md patterns' rule),
#: until plate+gas has held ``hold`` t0 or ``steps`` sheared steps (the cap) have run.
SIZES = {
    "default": dict(N=10000, equilibration_time=100.0, steps=40000, frame_every=250, hold=50.0,
                    skin=0.6, tracers=200_000, langevin_steps=2000, fem_tol=1e-6, spatial_tracers=10000,
                    spatial_time=20.0, per_slab_models=("first-order", "fem-vdf+drag", "spatial")),
    "quick": dict(N=2000, equilibration_time=5.0, steps=8000, frame_every=200, hold=10.0,
                  skin=0.6, tracers=20_000, langevin_steps=400, fem_tol=1e-4, spatial_tracers=4000,
                  spatial_time=10.0, per_slab_models=("first-order", "spatial")),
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
def _stage_md(scene: MDScene, seed: int, size: dict, out: Path, bar,
              start: str = "random") -> tuple[list, dict, dict]:
    """The MD through the run driver (md/engine/driver.py): every ``frame_every`` steps a frame is
    classified and kept; the run stops once plate+gas has held ``hold`` t0. Returns the frames
    to analyse, the engine summary and the protocol record (labels, when plate+gas formed, how
    long it held, and ``fit_refused`` with the reason when no plate+gas stretch can be fitted)."""

    steps = scene.steps
    fe = check_int("frame_every", min(size["frame_every"], max(steps // 4, 1)), 1)
    hold = float(size["hold"])
    kept = []

    def on_segment(frame):
        kept.append(frame)
        return {"label": classify(frame, variants=False).label}

    def held(records):
        times, labels = [r["time"] for r in records], [r["label"] for r in records]
        return labels[-1] == FIT_PATTERN and times[-1] - stable_since(times, labels) >= hold - 1e-9

    plan = RunPlan(scene, seed, steps=steps, start="plate" if start == "plate" else "random",
                   out=out / "md", segment_every=fe, trajectory_every=fe,
                   thermo_every=max(fe // 4, 1), on_segment=on_segment, stop=held,
                   log_header={"job": "report"})
    done = run(plan, progress=bar)
    times = [r["time"] for r in done.records]
    labels = [r["label"] for r in done.records]
    since = stable_since(times, labels)
    n_last = sum(1 for t in times if since is not None and t >= since)
    first = next((t for t, lab in zip(times, labels, strict=True) if lab == FIT_PATTERN), None)
    proto = {"placement": plan.start.label, "onset": scene.start,
             "equilibration_time_t0": scene.equilibration_time, "hold_t0": hold,
             "frame_every_t0": fe * scene.dt, "max_time_t0": steps * scene.dt,
             "run_time_t0": done.sim.time, "stopped_early": done.stopped_early,
             "last_label": labels[-1] if labels else None, "stable_since_t0": since,
             "held_t0": (times[-1] - since) if since is not None else None,
             "plate_gas_first_t0": first, "history": label_history(times, labels),
             "fit_refused": None}
    if labels and labels[-1] == FIT_PATTERN and n_last >= MIN_FIT_FRAMES:
        frames = [f for f in kept if f.time >= since - 1e-9]
        if proto["held_t0"] < hold - 1e-9:
            proto["note"] = (f"plate+gas held only {proto['held_t0']:g} t0 (< {hold:g}) when the "
                             f"run reached its cap of {steps * scene.dt:g} t0")
    else:
        if not labels:
            why = "no frame was classified"
        elif labels[-1] == FIT_PATTERN:
            why = (f"plate+gas only in the last {n_last} frame(s) ({proto['held_t0']:g} t0), fewer "
                   f"than {MIN_FIT_FRAMES}, by the cap of {steps * scene.dt:g} t0")
        else:
            why = (f"no plate+gas at the end of the run: the label was {labels[-1]} for the last "
                   f"{proto['held_t0']:g} t0 of {done.sim.time:g} t0"
                   + (f" (plate+gas first seen at t = {first:g})" if first is not None else
                      " (plate+gas never seen)"))
        proto["fit_refused"] = why
        frames = kept[len(kept) // 2:] or [done.frame]
    proto["analysed_frames"] = len(frames)
    proto["analysed_from_t0"], proto["analysed_to_t0"] = frames[0].time, frames[-1].time
    return frames, done.summary, proto


def _stage_analysis(frames: list) -> dict:
    pc = PhaseClassifier()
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
    for f in frames:
        vdf.compute(f)
        rm.compute(f)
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


def _stage_fit(ana: dict, frames: list, size: dict, seed: int) -> tuple[TracerScene, dict, object]:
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

    info["fits"] = {k: _fit_digest(f) for k, f in info["fits_objects"].items()}
    return ts, info, analysis


#: The predictions of the report: name -> (fit of md.analysis.analyse_interface, label).
PREDICTIONS = {"analytic": ("first-order", "first order (paper), moment fit"),
               "fem": ("fem", "FEM full equation, moment fit, nu = 0"),
               "fem_drag": ("fem-vdf+drag", "FEM full equation with drag, P(u_y), P(u_z) fit")}


def _stage_theory(ts: TracerScene, fit_info: dict, size: dict, seed: int, bar) -> dict:
    """Each prediction with its own fitted parameters; the Langevin ensemble at the (g, nu) of the
    FEM fit with drag (it cannot carry the gradient source: a = 0)."""

    fits = fit_info["fits_objects"]
    out = {"tracer_scene": ts, "params": ts.dimensionless(), "fits": fits}
    t0 = time.perf_counter()
    fa = fits["first-order"]
    out["analytic"] = fa.solution()
    out["analytic"].marginal_velocity("y", np.linspace(-6, 6, 101))  # a timed 101-point marginal
    out["analytic_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ff = fits.get("fem-vdf+drag") or fits.get("fem")
    out["fem"] = ff.forward.solution(ff.g, ff.nu, ff.a)
    out["fem_seconds"] = time.perf_counter() - t0
    bar.update(1)
    t0 = time.perf_counter()
    lan = integrate({"g": ff.g, "nu": ff.nu}, "strang", tracers=size["tracers"],
                    steps=size["langevin_steps"], dt=0.05 if ff.nu > 0 else 0.1, seed=seed,
                    save=Save(histograms=True, bins=120, q_max=12.0), warn=False)
    out["langevin"] = lan
    out["langevin_fit"] = ff
    out["langevin_seconds"] = time.perf_counter() - t0
    return out


def _chi2(meas, err, pred, min_err=1e-12):
    meas, err, pred = (np.asarray(a, float) for a in (meas, err, pred))
    ok = np.isfinite(meas) & np.isfinite(pred) & np.isfinite(err) & (err > min_err)
    if ok.sum() < 2:
        return math.nan, int(ok.sum())
    r = (meas[ok] - pred[ok]) / err[ok]
    return float(np.mean(r * r)), int(ok.sum())


def _fit_rotated_moments(fit, thetas) -> dict:
    out = {}
    for n in (2, 3, 4):
        M = fit.model_moments(n)
        for axis in ("y", "z"):
            out[f"{axis}{n}"] = rotation_weights(n, thetas, axis) @ M
    return out


def _langevin_predictions(th: dict, thetas: np.ndarray, edges: np.ndarray) -> tuple[dict, dict]:
    """Centred rotated moments and bin-averaged marginals of the Langevin samples, rotated by the
    psi and scaled by the kappa of the fit whose (g, nu) it ran at."""

    f = th["langevin_fit"]
    k, psi = f.kappa, f.psi
    lan = th["langevin"]
    q = lan.final_q
    ang, rad = np.arctan2(q[:, 1], q[:, 0]), np.hypot(q[:, 0], q[:, 1])
    mom = {}
    for axis in ("y", "z"):
        ph = ang[None, :] + psi - thetas[:, None]
        comp = rad * (np.cos(ph) if axis == "y" else np.sin(ph)) / k
        comp = comp - comp.mean(axis=1, keepdims=True)
        for n in (2, 3, 4):
            mom[f"{axis}{n}"] = np.mean(comp**n, axis=1)
    R = math.sqrt(2.0) * float(lan.hist2d.bin_edges[0][-1])
    hd = HistogramDensity(lan.hist2d)
    marg = {axis: bin_average(lambda u, axis=axis: k * rotated_marginal(hd, axis, k * u, psi, R), edges)
            for axis in ("y", "z")}
    return mom, marg


def _compare(ana: dict, th: dict) -> dict:
    """Agreement of each prediction (its own parameters) with the measured VDFs and moments of the
    main slab: chi^2 per used bin (>= 10 counts) and per rotated-moment point."""
    vdf, rm = ana["vdf"], ana["moments"]
    pdf, perr = vdf.pdf()
    slab = vdf.slab_of(0.5)
    u = vdf.bin_centers
    edges = vdf.bin_edges
    counts = vdf.bin_counts[slab]
    fits = th["fits"]
    thetas = rm.thetas
    marg = {ax: {} for ax in ("y", "z")}
    mom_pred = {}
    for name, (key, _) in PREDICTIONS.items():
        f = fits.get(key)
        if f is None:
            continue
        py, pz = f.marginals(edges)
        marg["y"][name], marg["z"][name] = py, pz
        mom_pred[name] = _fit_rotated_moments(f, thetas)
    mom_pred["langevin"], lm = _langevin_predictions(th, thetas, edges)
    for ax in ("y", "z"):
        marg[ax]["langevin"] = lm[ax]
    names = list(mom_pred)
    preds, agree = {}, {"vdf_chi2_per_dof": {}, "moments_chi2_per_dof": {}, "vdf_bins": {},
                        "predictions": {n: (PREDICTIONS[n][1] if n in PREDICTIONS else
                                            "Langevin ensemble at the (g, nu) of the FEM fit with "
                                            "drag, a = 0") for n in names}}
    for ai, axis in ((1, "y"), (2, "z")):
        meas, err = pdf[slab, ai], perr[slab, ai]
        use = counts[ai] >= 10
        preds[axis] = {"u": u, "measured": meas, "stderr": err, "used": use, **marg[axis]}
        for name in names:
            c, n = _chi2(np.where(use, meas, np.nan), err, marg[axis][name])
            agree["vdf_chi2_per_dof"][f"{name}_{axis}"] = c
            agree["vdf_bins"][axis] = n
    mom_meas, mom_err = rm.moments, rm.stderr
    rel = {}
    for name, mp in mom_pred.items():
        for n in (2, 3, 4):
            c, _ = _chi2(np.concatenate([mom_meas[f"y{n}"], mom_meas[f"z{n}"]]),
                         np.concatenate([mom_err[f"y{n}"], mom_err[f"z{n}"]]),
                         np.concatenate([mp[f"y{n}"], mp[f"z{n}"]]))
            agree["moments_chi2_per_dof"][f"{name}_order{n}"] = c
        a2 = np.concatenate([mp["y2"], mp["z2"]])
        m2 = np.concatenate([mom_meas["y2"], mom_meas["z2"]])
        rel[name] = float(np.sqrt(np.mean(((a2 - m2) / m2) ** 2)))
    agree["second_moment_rms_relative_residual"] = rel
    return {"vdf": preds, "moments": {"theta": thetas, "measured": mom_meas, "stderr": mom_err,
                                      "predicted": mom_pred}, "agreement": agree, "names": names}


# ------------------------------------------------------------------------------------------
# figures and page
# ------------------------------------------------------------------------------------------
def _figures(out: Path, frames, ana: dict, cmp: dict) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = {}
    f = frames[-1]
    fig, axs = plt.subplots(1, 2, figsize=(9, 4.2))
    for ax, (i, j, lab) in zip(axs, ((1, 2, "y (flow)"), (0, 2, "x (vorticity)")), strict=True):
        ax.scatter(f.positions[:, i], f.positions[:, j], s=2, c=f.positions[:, 2], cmap="viridis")
        ax.set_xlabel(lab)
        ax.set_ylabel("z (gradient)")
        ax.set_aspect("equal")
    fig.suptitle(f"t = {f.time:.1f} t0, phase: {ana['phase']}")
    files["snapshot"] = _savefig(fig, out / "snapshot.png")
    pr = ana["profiles"]
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.6))
    z = pr.bin_centers
    for ax, (val, err, lab) in zip(axs, ((pr.density, pr.density_stderr, "n*(z)"),
                                         (pr.velocity[:, 1] if pr.velocity.ndim == 2 else pr.velocity,
                                          pr.velocity_stderr[:, 1] if pr.velocity_stderr.ndim == 2
                                          else pr.velocity_stderr, "v_y(z)"),
                                         (pr.temperature, pr.temperature_stderr, "T(z)")),
                                   strict=True):
        ax.errorbar(z, val, yerr=err, fmt=".-", ms=3)
        ax.set_xlabel("z - z_cluster")
        ax.set_ylabel(lab)
    files["profiles"] = _savefig(fig, out / "profiles.png")
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for ax, axis in zip(axs, ("y", "z"), strict=True):
        d = cmp["vdf"][axis]
        use = d["used"]
        ax.errorbar(d["u"][use], d["measured"][use], yerr=d["stderr"][use], fmt="k.", label="MD")
        for name, st in zip(cmp["names"], ("-", "--", "-.", ":"), strict=False):
            ax.plot(d["u"], np.maximum(d[name], 1e-8), st, label=name)
        ax.set_yscale("log")
        ax.set_ylim(1e-4, None)
        ax.set_xlabel(f"u_{axis}")
        ax.set_ylabel(f"P(u_{axis})")
        ax.legend(fontsize=8)
    files["vdf"] = _savefig(fig, out / "vdf.png")
    mo = cmp["moments"]
    th = np.degrees(mo["theta"])
    fig, axs = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, n in zip(axs, (2, 3, 4), strict=True):
        for axis, mk in (("y", "o"), ("z", "^")):
            key = f"{axis}{n}"
            ax.errorbar(th, mo["measured"][key], yerr=mo["stderr"][key], fmt=mk, ms=3,
                        label=f"MD {axis}'", mfc="none")
            for name, st in zip(cmp["names"], ("-", "--", "-.", ":"), strict=False):
                ax.plot(th, mo["predicted"][name][key], st, lw=1, label=f"{name} {axis}'")
        ax.set_xlabel("theta [deg]")
        ax.set_ylabel(f"<u'^{n}>")
    axs[0].legend(fontsize=6, ncol=2)
    files["moments"] = _savefig(fig, out / "moments.png")
    return files


def _savefig(fig, path: Path) -> str:
    import io


    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path.name


def _speed_table(md_sum: dict, th: dict) -> list[dict]:
    fem, lan = th["fem"], th["langevin"]
    mq2 = lan.statistics.get("mean_q2", {}) if isinstance(lan.statistics, dict) else {}
    fa = th["fits"]["first-order"]
    return [
        {"solver": "MD (md.engine)", "speed": md_sum["atom_steps_per_s"], "speed_unit": "atom-steps/s",
         "seconds": md_sum["timings"].get("run_seconds"),
         "error": md_sum["energy_budget_residual"], "error_kind": "relative energy-budget residual"},
        {"solver": "FEM (kramers.fem.AffineSolver)", "speed": fem.dofs, "speed_unit": "dofs",
         "seconds": th["fem_seconds"], "error": 2e-4,
         "error_kind": "relative error of <q_y^4> against the adaptive solver (md.analysis.models)"},
        {"solver": "Langevin (langevin)", "speed": lan.tracer_steps_per_s, "speed_unit": "tracer-steps/s",
         "seconds": th["langevin_seconds"],
         "error": (mq2.get("stderr", math.nan) / mq2.get("mean", math.nan)) if mq2 else math.nan,
         "error_kind": "relative standard error of <q^2>"},
        {"solver": "analytic (kramers.analytic)", "speed": 101 / th["analytic_seconds"],
         "speed_unit": "marginal points/s",
         "seconds": th["analytic_seconds"], "error": abs(fa.g) ** 2 + abs(fa.a) ** 2,
         "error_kind": "truncation O(g^2 + a^2)"},
    ]


def _f(v, spec: str = ".3g") -> str:
    """Format a number of the summary (None stands for a non-finite value)."""
    return "n/a" if v is None else format(v, spec)


def _protocol_line(s: dict) -> str:
    """How the MD ran: placement, onset, WCA time, when plate+gas formed and how long it held."""
    p = s.get("protocol") or {}
    return (f"Protocol: {p.get('placement')} placement, WCA {_f(p.get('equilibration_time_t0'), 'g')}"
            f" t0, {p.get('onset')} onset; plate+gas first at t = {_f(p.get('plate_gas_first_t0'), 'g')}"
            f", last label {p.get('last_label')} held {_f(p.get('held_t0'), 'g')} t0 (hold "
            f"{_f(p.get('hold_t0'), 'g')} t0); {p.get('analysed_frames')} frames analysed, t = "
            f"{_f(p.get('analysed_from_t0'), '.4g')} .. {_f(p.get('analysed_to_t0'), '.4g')}.")


def _theory_lines(s: dict) -> list[str]:
    """The fitted parameters of every model, the agreement table, the drag and the per-slab table."""
    fits = s["fit"].get("fits") or {}
    lines = ["Each forward model is fitted on its own (md.analysis.analyse_interface) and each "
             "prediction is drawn with its own parameters. first-order: the paper's solution "
             "(kramers.analytic); fem: the full equation (kramers.fem, nonlinear in g, gradient "
             "source a, drag nu) on |q| <= 20; '-vdf' fits P(u_y) and P(u_z) jointly instead of the "
             "moments; '+drag' frees nu. The Langevin ensemble runs at the (g, nu) of the FEM fit "
             "with drag; it has no gradient source (a = 0).", "",
             "| fit | kappa | g | a | psi | nu | chi2/dof (dof) | seconds |",
             "|---|---|---|---|---|---|---|---|"]
    for k, f in fits.items():
        nu = "0 (held)" if f.get("nu_err") is None else f"{_f(f['nu'], '.3g')} +- {_f(f['nu_err'], '.2g')}"
        lines.append(f"| {k} | {_f(f['kappa'], '.4g')} +- {_f(f['kappa_err'], '.2g')} | "
                     f"{_f(f['g'], '.3g')} +- {_f(f.get('g_err'), '.2g')} | {_f(f['a'], '.3g')} | "
                     f"{_f(f['psi'], '.3g')} +- {_f(f['psi_err'], '.2g')} | {nu} | "
                     f"{_f(f['chi2_dof'])} ({f['dof']}) | {_f(f.get('seconds'))} |")
    drag = s.get("drag") or {}
    if drag:
        lines += [""]
        for kind, d in drag.items():
            lines.append(f"Drag, {kind} fit: nu = {_f(d['nu'], '.3g')} +- {_f(d['nu_err'], '.2g')}; "
                         f"chi2 {_f(d['chi2_without'], '.4g')} ({d['dof_without']} dof) without, "
                         f"{_f(d['chi2_with'], '.4g')} ({d['dof_with']} dof) with: delta chi2 = "
                         f"{_f(d['delta_chi2'], '.4g')}.")
    ag = s["agreement"]
    names = list(ag.get("predictions") or ("analytic", "fem", "langevin"))
    lines += ["", "## Agreement (main slab)", "", "| quantity | " + " | ".join(names) + " |",
              "|" + "---|" * (len(names) + 1)]
    for axis in ("y", "z"):
        lines.append(f"| chi2/dof P(u_{axis}) | " + " | ".join(
            _f(ag["vdf_chi2_per_dof"].get(f"{n}_{axis}")) for n in names) + " |")
    for n in (2, 3, 4):
        lines.append(f"| chi2/dof moments order {n} | " + " | ".join(
            _f(ag["moments_chi2_per_dof"].get(f"{m}_order{n}")) for m in names) + " |")
    lines += [""] + [f"* {n}: {ag['predictions'][n]}" for n in names if ag.get("predictions")]
    ps = s.get("per_slab") or []
    if ps:
        lines += ["", "## Per slab (s = distance from the interface, > 0 gas)", "",
                  "chi2/dof of P(u_y), P(u_z) (per used bin) and of the moments of order 2, 3, 4 "
                  "(full covariance per order). first-order: the paper's model fitted to the slab's "
                  "moments; fem-vdf+drag: the full equation with drag fitted to the slab's P(u_y), "
                  "P(u_z); spatial: tracers moving through the measured profiles (one closure for "
                  "all slabs, no per-slab parameters; langevin.profile).", "",
                  "| slab | samples | blocks | model | P(u_y) | P(u_z) | mom. 2 | mom. 3 | mom. 4 |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for row in ps:
            for m, d in row.get("models", {}).items():
                lines.append(f"| [{row['slab'][0]:g}, {row['slab'][1]:g}) | {row['samples']} | "
                             f"{row['blocks']} | {m} | {_f(d.get('P(u_y)'))} | {_f(d.get('P(u_z)'))} | "
                             f"{_f(d.get('moments2'))} | {_f(d.get('moments3'))} | {_f(d.get('moments4'))} |")
    return lines


def _page(out: Path, summary: dict, files: dict) -> None:
    s = summary
    lines = [f"# powdershear report: {s['scene_name']}", "",
             f"toolkit {s['meta']['toolkit_version']}, seed {s['meta']['seed']}, size {s['size']}, "
             f"start {s['start']}, "
             f"total {s['timings']['total_seconds']:.1f} s", "",
             "## MD", "",
             f"N = {s['md']['N']}, {s['md']['steps']} sheared steps (t = {s['md']['time']:.1f} t0), "
             f"{_f(s['md']['atom_steps_per_s'])} atom-steps/s, energy-budget residual "
             f"{_f(s['md']['energy_budget_residual'], '.2e')}.", "",
             _protocol_line(s), "",
             *([f"**Fit refused**: {s['fit_refused']}.", ""] if s.get("fit_refused") else []),
             f"Phase: **{s['analysis']['phase']}** (agreement over frames "
             f"{s['analysis']['phase_agreement']:.2f}; {s['analysis']['phase_reason']}).", "",
             f"![snapshot]({files['snapshot']})", "", f"![profiles]({files['profiles']})", "",
             "## Tracer model", "", f"Parameters from: {s['fit']['source']}.", ""]
    lines += _theory_lines(s)
    lines += ["", f"![vdf]({files['vdf']})", "", f"![moments]({files['moments']})", "",
              "## Speed against error", "", "| solver | speed | seconds | error | error measure |",
              "|---|---|---|---|---|"]
    for r in s["speed_vs_error"]:
        lines.append(f"| {r['solver']} | {_f(r['speed'])} {r['speed_unit']} | {_f(r['seconds'])} | "
                     f"{_f(r['error'], '.2e')} | {r['error_kind']} |")
    fse = s.get("fit_speed_vs_error") or []
    if fse:
        lines += ["", "Fits: seconds against the relative parameter uncertainty (this machine, "
                  "shared):", "", "| fit | seconds | FEM solves | rel. err. kappa | rel. err. g | "
                  "chi2/dof |", "|---|---|---|---|---|---|"]
        for r in fse:
            lines.append(f"| {r['fit']} | {_f(r['seconds'])} | {r['solves']} | "
                         f"{_f(r['relative_error_kappa'], '.2g')} | {_f(r['relative_error_g'], '.2g')} | "
                         f"{_f(r['chi2_dof'])} |")
    md = "\n".join(lines) + "\n"
    atomic_write_text(out / "report.md", md)
    body = []
    for ln in lines:
        if ln.startswith("# "):
            body.append(f"<h1>{html.escape(ln[2:])}</h1>")
        elif ln.startswith("## "):
            body.append(f"<h2>{html.escape(ln[3:])}</h2>")
        elif ln.startswith("!["):
            src = ln[ln.index("(") + 1:-1]
            body.append(f'<p><img src="{html.escape(src)}" style="max-width:100%"></p>')
        elif ln.startswith("|---"):
            continue
        elif ln.startswith("|"):
            cells = [html.escape(c.strip()) for c in ln.strip("|").split("|")]
            body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        elif ln:
            body.append(f"<p>{html.escape(ln).replace('**', '')}</p>")
    text = "\n".join(body)
    text = text.replace("</p>\n<tr>", "</p>\n<table border=1 cellpadding=3><tr>")
    text = _close_tables(text)
    atomic_write_text(out / "index.html", "<!doctype html><meta charset=utf-8><title>powdershear "
                      "report</title><body style='font-family:sans-serif;max-width:1100px'>\n"
                      + text + "\n</body>\n")


def _close_tables(text: str) -> str:
    out, in_table = [], False
    for ln in text.split("\n"):
        is_row = ln.startswith("<tr>") or ln.startswith("<table")
        if is_row and not in_table and not ln.startswith("<table"):
            ln = "<table border=1 cellpadding=3>" + ln
        if ln.startswith("<table") or is_row:
            in_table = True
        elif in_table:
            out.append("</table>")
            in_table = False
        out.append(ln)
    if in_table:
        out.append("</table>")
    return "\n".join(out)


# ------------------------------------------------------------------------------------------
# entry point
# ------------------------------------------------------------------------------------------
def report_scene(base: MDScene, size_name: str = "default", start: str = "random") -> MDScene:
    """The scene at the report's run size (N, equilibration time, sheared-step cap, skin) for
    ``start`` (the pre-formed plate keeps a short WCA stage; imposed-profile sets the scene's
    impose_profile)."""
    size = SIZES[check_choice("size", size_name, tuple(SIZES))]
    start = check_choice("start", start, STARTS)
    eq = PLATE_EQUILIBRATION if start == "plate" else float(size["equilibration_time"])
    sc = replace(base, N=int(size["N"]), equilibration_time=eq, steps=int(size["steps"]),
                 skin=float(size["skin"]))
    return sc.replace(impose_profile=True) if start == "imposed-profile" else sc


def run_report(scene: MDScene | None = None, seed: int = 0, out="report", quick: bool = False,
               scene_name: str = "interface", size_overrides: dict | None = None,
               show_progress: bool | None = None, start: str = "random") -> dict:
    """Run the chain and write the report folder; return the summary (also summary.json).

    ``scene`` is run as given (use :func:`report_scene` for the report's sizes; its ``steps``
    caps the sheared run); ``quick`` selects the quick sizes of the Langevin ensemble, the frame
    interval and the hold. When the MD ends without a plate+gas stretch to fit, the fit is
    refused (``fit_refused`` in the summary and a line in the report) and the predictions use
    the paper's fitted parameters.
    """
    t_start = time.perf_counter()
    seed = check_int("seed", seed, 0, 2**31 - 1)
    size_name = "quick" if quick else "default"
    size = dict(SIZES[size_name])
    size.update(size_overrides or {})
    start = check_choice("start", start, STARTS)
    if scene is None:
        scene = report_scene(MDScene.preset("interface"), size_name, start)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    stages = progress(total=5, desc="report", enabled=show_progress)
    t0 = time.perf_counter()
    frames, md_sum, protocol = _stage_md(scene, seed, size, out, show_progress, start)
    timings["md_seconds"] = time.perf_counter() - t0
    stages.update(1)
    t0 = time.perf_counter()
    ana = _stage_analysis(frames)
    if protocol["fit_refused"]:  # the decision whether to fit: only a plate+gas stretch
        ana["has_interface"] = False
    timings["analysis_seconds"] = time.perf_counter() - t0
    stages.update(1)
    t0 = time.perf_counter()
    ts, fit_info, analysis = _stage_fit(ana, frames, size, seed)
    if analysis is not None:  # compare in the slabs the fits saw
        ana["vdf"], ana["moments"] = analysis.vdf, analysis.moments
    if protocol["fit_refused"]:
        fit_info["fit_refused"] = protocol["fit_refused"]
        fit_info["source"] = f"not fitted ({protocol['fit_refused']}); " + fit_info["source"]
    timings["fit_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    th = _stage_theory(ts, fit_info, size, seed, stages)
    timings["theory_seconds"] = time.perf_counter() - t0
    stages.update(1)
    t0 = time.perf_counter()
    cmp = _compare(ana, th)
    files = _figures(out, frames, ana, cmp)
    timings["report_seconds"] = time.perf_counter() - t0
    stages.update(1)
    stages.close()
    timings["total_seconds"] = time.perf_counter() - t_start
    fa, ff = th["fits"]["first-order"], th["langevin_fit"]
    fit_info.pop("fits_objects", None)
    asum = analysis.summary() if analysis is not None else {}
    itf = ana.get("interface")
    summary = {
        "scene_name": scene_name,
        "size": size_name,
        "start": start,
        "model": md_sum["model"],
        "protocol": protocol,
        "fit_refused": protocol["fit_refused"],
        "md": {k: md_sum[k] for k in ("N", "steps", "time", "atom_steps_per_s", "neighbor_rebuilds",
                                      "energy_budget_residual", "temperature",
                                      "potential_energy_per_particle", "shear_stress")},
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
                   "langevin_stationary": th["langevin"].stationary,
                   "langevin_moments": th["langevin"].moments,
                   "fem_moments": th["fem"].summary_moments(),
                   "analytic_moments": th["analytic"].closed_form_summary()},
        "agreement": cmp["agreement"],
        "drag": asum.get("drag"),
        "per_slab": asum.get("per_slab"),
        "spatial": asum.get("spatial"),
        "fit_speed_vs_error": asum.get("speed_vs_error"),
        "interface_timings": asum.get("timings"),
        "speed_vs_error": _speed_table(md_sum, th),
        "figures": files,
        "timings": timings,
    }
    summary["meta"] = result_metadata(scene, seed, timings, tracer_scene=ts.to_dict())
    summary = to_jsonable(summary)
    atomic_write_json(out / "summary.json", summary)
    _page(out, summary, files)
    return summary
