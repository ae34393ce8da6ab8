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
analysed; (2) analysis: the phase of every analysed frame, profiles in the frame of the dense
cluster, the interface and eps = sigma / lambda, slab VDFs and rotated moments in the first slab
(width sigma) on the gas side of the interface; (3) the tracer-model fit to the moments (kappa,
D, A, psi with uncertainties; eps from the interface width); (4) predictions of the fitted model by
the perturbative solution (kramers.analytic), the finite-element solution (kramers.fem) and a
Langevin ensemble (langevin), all rotated by the same node angle psi so that they differ only by
how the Kramers equation is solved; (5) agreement numbers: chi^2 per degree of freedom of each
prediction against the measured marginals and moments (measured standard errors), and the solver
diagnostics (FEM steady flag and error estimate, Langevin stationarity).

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

from kramers.common import (
    ParameterError,
    atomic_write_json,
    atomic_write_text,
    check_choice,
    check_int,
    progress,
    result_metadata,
    to_jsonable,
)
from kramers.scene import TracerScene
from md.scene import MDScene

__all__ = ["run_report", "report_scene", "SIZES"]

#: Run sizes. ``default`` finishes within ~10 minutes on 2 cores, ``quick`` within ~1 minute.
#: The MD runs the paper's protocol (Sec. II B): WCA for ``equilibration_time`` t0, then the
#: sheared run, a frame every ``frame_every`` steps classified as it comes (md patterns' rule),
#: until plate+gas has held ``hold`` t0 or ``steps`` sheared steps (the cap) have run.
SIZES = {
    "default": dict(N=10000, equilibration_time=100.0, steps=40000, frame_every=250, hold=50.0,
                    skin=0.6, tracers=200_000, langevin_steps=2000, fem_tol=1e-6),
    "quick": dict(N=2000, equilibration_time=5.0, steps=8000, frame_every=200, hold=10.0,
                  skin=0.6, tracers=20_000, langevin_steps=400, fem_tol=1e-4),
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
    from md.analysis.phases import classify
    from md.engine.driver import RunPlan, run
    from md.jobs.patterns import label_history, stable_since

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
    from md.analysis import Profiles, RotatedMoments, SlabVDF
    from md.analysis.phases import PhaseClassifier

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


def _stage_fit(ana: dict, frames: list) -> tuple[TracerScene, dict]:
    """The tracer scene from the measured moments (or the paper's fit when there is none)."""
    base = TracerScene.preset("interface-tracer")
    gdot = frames[-1].shear_rate
    info = {"source": "", "parameters": {}, "uncertainties": {}}
    if ana["has_interface"]:
        try:
            from md.analysis.fit import fit_tracer

            itf = ana.get("interface")
            eps = getattr(itf, "eps", None)
            eps_err = getattr(itf, "eps_err", None)
            fit = fit_tracer(ana["moments"], shear_rate=gdot, eps=eps, eps_err=eps_err)
            if eps and np.isfinite(fit.A):
                ts = base.replace(kappa=fit.kappa, diffusion=fit.D, shear_rate=gdot, eps=eps,
                                  gradient=fit.A, psi=float(fit.psi))
                info.update(source="fit to the measured moments (md.analysis.fit, centred)",
                            parameters={"kappa": fit.kappa, "diffusion": fit.D, "eps": eps,
                                        "gradient": fit.A, "psi": fit.psi, "shear_rate": gdot,
                                        "mu_F0": fit.friction_force},
                            uncertainties={"kappa": fit.kappa_err, "diffusion": fit.D_err,
                                           "eps": eps_err, "gradient": fit.A_err,
                                           "psi": fit.psi_err},
                            chi2_dof=fit.chi2_dof, dof=fit.dof)
                return ts, info
            info["fit_error"] = "no finite interface width: eps unknown"
        except (ParameterError, RuntimeError, np.linalg.LinAlgError) as e:
            info["fit_error"] = str(e)
    info["source"] = ("paper's fitted parameters (preset interface-tracer)"
                      + ("" if ana["has_interface"] else ": no interface in this run"))
    ts = base.replace(shear_rate=gdot) if gdot > 0 else base
    info["parameters"] = {k: getattr(ts, k) for k in ("kappa", "diffusion", "shear_rate", "eps",
                                                       "gradient", "psi")}
    return ts, info


def _rotate_solution_moment(sol, n, theta, axis, psi):
    """Moment of the density rotated by psi: the frame theta sees the solution at theta - psi."""
    return sol.moment(n, np.asarray(theta) - psi, axis)


def _rotated_marginal(sol, axis: str, x: np.ndarray, psi: float, extent: float) -> np.ndarray:
    """P(q_axis = x) of ``sol`` rotated by psi, for a density supported within |q| <= extent."""
    from kramers.observables import MarginalQuadrature, marginal, rotated_density

    return marginal(rotated_density(sol.evaluate, psi), axis, x, MarginalQuadrature(qmax=extent))


def _stage_theory(ts: TracerScene, size: dict, seed: int, bar) -> dict:
    from kramers.analytic import PerturbativeSolution
    from kramers.fem import solve
    from langevin.ensemble import Save, integrate

    p = ts.dimensionless()
    out = {"tracer_scene": ts, "params": p}
    t0 = time.perf_counter()
    out["analytic"] = PerturbativeSolution.from_scene(ts)
    out["analytic"].marginal_velocity("y", np.linspace(-6, 6, 101))  # a timed 101-point marginal
    out["analytic_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fem = solve(g=p.g, nu=p.nu, a=p.a, tol=size["fem_tol"])
    out["fem"] = fem
    out["fem_seconds"] = time.perf_counter() - t0
    bar.update(1)
    t0 = time.perf_counter()
    lan = integrate(p, "strang", tracers=size["tracers"], steps=size["langevin_steps"], dt=0.1,
                    seed=seed, save=Save(histograms=True, bins=120, q_max=12.0), warn=False)
    out["langevin"] = lan
    out["langevin_seconds"] = time.perf_counter() - t0
    return out


def _chi2(meas, err, pred, min_err=1e-12):
    meas, err, pred = (np.asarray(a, float) for a in (meas, err, pred))
    ok = np.isfinite(meas) & np.isfinite(pred) & np.isfinite(err) & (err > min_err)
    if ok.sum() < 2:
        return math.nan, int(ok.sum())
    r = (meas[ok] - pred[ok]) / err[ok]
    return float(np.mean(r * r)), int(ok.sum())


def _central(raw: dict[int, np.ndarray], n: int) -> np.ndarray:
    """Central moment of order n from raw moments raw[0..n] of the same rotated axis."""
    mu = raw[1]
    return sum(math.comb(n, j) * raw[n - j] * (-mu) ** j for j in range(n + 1))


def _prediction_moments(th: dict, thetas: np.ndarray) -> dict:
    """Centred rotated moments (physical units) of the three predictions: the MD measures
    fluctuations about the slab mean, so the predictions are centred the same way."""
    ts = th["tracer_scene"]
    k, psi = ts.kappa, ts.psi
    q = th["langevin"].final_q
    ang, rad = np.arctan2(q[:, 1], q[:, 0]), np.hypot(q[:, 0], q[:, 1])
    raw_fns = {
        "analytic": lambda n, axis: th["analytic"].moment_p(n, thetas, axis),
        "fem": lambda n, axis: _rotate_solution_moment(th["fem"], n, thetas, axis, psi) / k**n,
    }
    out = {name: {} for name in ("analytic", "fem", "langevin")}
    for axis in ("y", "z"):
        ph = ang[None, :] + psi - thetas[:, None]
        comp = rad * (np.cos(ph) if axis == "y" else np.sin(ph)) / k
        comp = comp - comp.mean(axis=1, keepdims=True)
        for name, fn in raw_fns.items():
            raw = {0: np.ones_like(thetas)}
            raw.update({n: np.asarray(fn(n, axis), float) for n in (1, 2, 3, 4)})
            for n in (2, 3, 4):
                out[name][f"{axis}{n}"] = _central(raw, n)
        for n in (2, 3, 4):
            out["langevin"][f"{axis}{n}"] = np.mean(comp**n, axis=1)
    return out


def _prediction_marginals(th: dict, u: np.ndarray) -> dict:
    """P(u_y), P(u_z) of the fluctuation velocity (about the model's mean) of each prediction."""
    ts = th["tracer_scene"]
    k, m, psi = ts.kappa, ts.mass, ts.psi
    mk = m * k
    lan, fem, ana = th["langevin"], th["fem"], th["analytic"]
    R = math.sqrt(2.0) * float(lan.hist2d.bin_edges[0][-1])  # corners of the rotated square
    mean = {ax: float(ana.moment_p(1, 0.0 if ax == "y" else 0.5 * np.pi, "y")) / m
            for ax in ("y", "z")}
    fmean = {ax: float(_rotate_solution_moment(fem, 1, 0.0 if ax == "y" else 0.5 * np.pi, "y",
                                               psi)) / mk for ax in ("y", "z")}
    out = {}
    for axis in ("y", "z"):
        out[axis] = {
            "analytic": ana.marginal_velocity(axis, u + mean[axis]),
            "fem": mk * _rotated_marginal(fem, axis, mk * (u + fmean[axis]), psi, fem.radius),
            "langevin": mk * _rotated_marginal(_HistDensity(lan.hist2d), axis, mk * u, psi, R),
        }
    return out


def _compare(ana: dict, th: dict) -> dict:
    """Agreement of the three predictions with the measured VDFs and moments: chi^2 per degree
    of freedom with the measured standard errors (bins with >= 10 counts)."""
    vdf, rm = ana["vdf"], ana["moments"]
    pdf, perr = vdf.pdf()
    slab = vdf.slab_of(0.5)
    u = vdf.bin_centers
    counts = vdf.bin_counts[slab]
    marg = _prediction_marginals(th, u)
    preds, agree = {}, {"vdf_chi2_per_dof": {}, "moments_chi2_per_dof": {}, "vdf_bins": {}}
    for ai, axis in ((1, "y"), (2, "z")):
        meas, err = pdf[slab, ai], perr[slab, ai]
        use = counts[ai] >= 10
        preds[axis] = {"u": u, "measured": meas, "stderr": err, "used": use, **marg[axis]}
        for name in ("analytic", "fem", "langevin"):
            c, n = _chi2(np.where(use, meas, np.nan), err, marg[axis][name])
            agree["vdf_chi2_per_dof"][f"{name}_{axis}"] = c
            agree["vdf_bins"][axis] = n
    thetas = rm.thetas
    mom_meas, mom_err = rm.moments, rm.stderr
    mom_pred = _prediction_moments(th, thetas)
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
                                      "predicted": mom_pred}, "agreement": agree}


class _HistDensity:
    """A 2D histogram as a density with ``evaluate(qy, qz)`` (nearest bin, zero outside)."""

    def __init__(self, h):
        self.ey, self.ez = h.bin_edges
        self.d = np.asarray(h.density, float)

    def evaluate(self, qy, qz):
        iy = np.searchsorted(self.ey, qy) - 1
        iz = np.searchsorted(self.ez, qz) - 1
        ok = (iy >= 0) & (iy < len(self.ey) - 1) & (iz >= 0) & (iz < len(self.ez) - 1)
        out = np.zeros(np.broadcast(qy, qz).shape)
        out[ok] = self.d[iy[ok], iz[ok]]
        return out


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
        for name, st in (("analytic", "-"), ("fem", "--"), ("langevin", ":")):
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
            for name, st in (("analytic", "-"), ("fem", "--"), ("langevin", ":")):
                ax.plot(th, mo["predicted"][name][key], st, lw=1, label=f"{name} {axis}'")
        ax.set_xlabel("theta [deg]")
        ax.set_ylabel(f"<u'^{n}>")
    axs[0].legend(fontsize=6, ncol=2)
    files["moments"] = _savefig(fig, out / "moments.png")
    return files


def _savefig(fig, path: Path) -> str:
    import io

    from kramers.common import atomic_write_bytes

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
    return [
        {"solver": "MD (md.engine)", "speed": md_sum["atom_steps_per_s"], "speed_unit": "atom-steps/s",
         "seconds": md_sum["timings"].get("run_seconds"),
         "error": md_sum["energy_budget_residual"], "error_kind": "relative energy-budget residual"},
        {"solver": "FEM (kramers.fem)", "speed": fem.dofs, "speed_unit": "dofs",
         "seconds": th["fem_seconds"], "error": fem.error_estimate,
         "error_kind": "estimated relative L2 error"},
        {"solver": "Langevin (langevin)", "speed": lan.tracer_steps_per_s, "speed_unit": "tracer-steps/s",
         "seconds": th["langevin_seconds"],
         "error": (mq2.get("stderr", math.nan) / mq2.get("mean", math.nan)) if mq2 else math.nan,
         "error_kind": "relative standard error of <q^2>"},
        {"solver": "analytic (kramers.analytic)", "speed": 101 / th["analytic_seconds"],
         "speed_unit": "marginal points/s",
         "seconds": th["analytic_seconds"], "error": abs(th["params"].g) ** 2 + abs(th["params"].a) ** 2,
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
             "## Tracer model", "", f"Parameters from: {s['fit']['source']}.", "",
             "| parameter | value | stderr |", "|---|---|---|"]
    for k, v in s["fit"]["parameters"].items():
        e = s["fit"].get("uncertainties", {}).get(k)
        lines.append(f"| {k} | {_f(v, '.4g')} | {'' if e is None else _f(e, '.2g')} |")
    lines += ["", f"Dimensionless: g = {_f(s['theory']['g'], '.4g')}, a = {_f(s['theory']['a'], '.4g')}, "
              f"nu = {_f(s['theory']['nu'])}. FEM steady: {s['theory']['fem_steady']} "
              f"({s['theory']['fem_steady_reason']}); Langevin stationary: "
              f"{s['theory']['langevin_stationary']}.", "",
              "All three predictions are rotated by the same node angle psi, so they differ only in "
              "how the Kramers equation is solved: first order in (g, a) (analytic), the full "
              "equation on a truncated disk (FEM), and tracer samples (Langevin, which has no "
              "gradient source: its a = 0). Without viscous drag and with g > 0 the model has no "
              "steady state (docs/fem.md): the FEM and Langevin numbers then describe the "
              "quasi-steady bulk and are flagged above.", "",
              "## Agreement", "", "| quantity | analytic | FEM | Langevin |", "|---|---|---|---|"]
    ag = s["agreement"]
    for axis in ("y", "z"):
        lines.append(f"| chi2/dof P(u_{axis}) | " + " | ".join(
            _f(ag["vdf_chi2_per_dof"][f"{n}_{axis}"]) for n in ("analytic", "fem", "langevin"))
            + " |")
    for n in (2, 3, 4):
        lines.append(f"| chi2/dof moments order {n} | " + " | ".join(
            _f(ag["moments_chi2_per_dof"][f"{m}_order{n}"]) for m in ("analytic", "fem", "langevin"))
            + " |")
    lines += ["", f"![vdf]({files['vdf']})", "", f"![moments]({files['moments']})", "",
              "## Speed against error", "", "| solver | speed | seconds | error | error measure |",
              "|---|---|---|---|---|"]
    for r in s["speed_vs_error"]:
        lines.append(f"| {r['solver']} | {_f(r['speed'])} {r['speed_unit']} | {_f(r['seconds'])} | "
                     f"{_f(r['error'], '.2e')} | {r['error_kind']} |")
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
    ts, fit_info = _stage_fit(ana, frames)
    if protocol["fit_refused"]:
        fit_info["fit_refused"] = protocol["fit_refused"]
        fit_info["source"] = f"not fitted ({protocol['fit_refused']}); " + fit_info["source"]
    timings["fit_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    th = _stage_theory(ts, size, seed, stages)
    timings["theory_seconds"] = time.perf_counter() - t0
    stages.update(1)
    t0 = time.perf_counter()
    cmp = _compare(ana, th)
    files = _figures(out, frames, ana, cmp)
    timings["report_seconds"] = time.perf_counter() - t0
    stages.update(1)
    stages.close()
    timings["total_seconds"] = time.perf_counter() - t_start
    p = th["params"]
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
        "theory": {"g": p.g, "a": p.a, "nu": p.nu, "psi": p.psi,
                   "fem_steady": th["fem"].steady, "fem_steady_reason": th["fem"].steady_reason,
                   "fem_error_estimate": th["fem"].error_estimate, "fem_radius": th["fem"].radius,
                   "fem_mass": th["fem"].mass, "fem_dofs": th["fem"].dofs,
                   "langevin_stationary": th["langevin"].stationary,
                   "langevin_moments": th["langevin"].moments,
                   "fem_moments": th["fem"].summary_moments(),
                   "analytic_moments": th["analytic"].closed_form_summary()},
        "agreement": cmp["agreement"],
        "speed_vs_error": _speed_table(md_sum, th),
        "figures": files,
        "timings": timings,
    }
    summary["meta"] = result_metadata(scene, seed, timings, tracer_scene=ts.to_dict())
    summary = to_jsonable(summary)
    atomic_write_json(out / "summary.json", summary)
    _page(out, summary, files)
    return summary
