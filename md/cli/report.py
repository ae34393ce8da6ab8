"""``python -m md report``: the main job (md/jobs/report.py); ``python -m md joint``: its joint
fits again from the histograms it wrote (md/jobs/joint_refit.py)."""

from __future__ import annotations

from md.scene import MDScene
from powdershear import Command, ParameterError, check_output_dir, check_seed, scene_from_args


def _add(p):
    p.add_argument("--quick", action="store_true",
                   help="small, short run (about a minute) that checks the whole chain")
    p.add_argument("--start", choices=("random", "plate", "imposed-profile"), default="random",
                   help="random: the paper's protocol (random placement, WCA, boundary-driven "
                   "onset; default); plate: a pre-formed plate plus gas (WCA 0.5 t0); "
                   "imposed-profile: random placement with the linear profile added at the switch")
    p.add_argument("--seed", type=int, default=0,
                   help="first seed: the runs use seed, seed + 1, ... (and the Langevin ensemble seed)")
    p.add_argument("--seeds", type=int, default=None,
                   help="number of independent MD runs pooled (default 5; 2 with --quick); they "
                   "run in parallel")
    p.add_argument("--N", type=int, default=None, help="number of particles (default: the size's)")
    p.add_argument("--steps", type=int, default=None,
                   help="cap on each seed's sheared MD steps (default: the size's; a seed stops "
                   "earlier once its steady plate+gas window is long enough)")


def _run(args):
    from md.jobs.report import report_scene, run_report

    size = "quick" if args.quick else "default"
    base = scene_from_args(args, MDScene)
    scene = report_scene(base, size, args.start)
    if args.set:  # explicit --set wins over the report size
        scene = scene.with_overrides(args.set)
    scene = scene.with_overrides({k: v for k, v in (("N", args.N), ("steps", args.steps))
                                  if v is not None})
    out = args.out or "report"
    check_output_dir("out", out)
    check_seed("seed", args.seed)
    summary = run_report(scene, seed=args.seed, out=out, quick=args.quick,
                         scene_name=args.scene or "interface",
                         show_progress=None if not args.json else False, start=args.start,
                         seeds=args.seeds)
    res = {k: summary[k] for k in ("analysis", "fit", "theory", "agreement", "speed_vs_error",
                                   "protocol", "fit_refused", "model", "ensemble")}
    res.update(report=str(out), summary_file=f"{out}/summary.json", scene=scene, seed=args.seed,
               timings=summary["timings"])
    return res


def _text(r):
    a = r["agreement"]
    p = r["protocol"]
    wins = "; ".join(f"seed {d['seed']}: " + (f"window {d['window']['start']:g}..{d['window']['end']:g} t0"
                                             if d["window"].get("steady") else
                                             f"no steady window ({d['window'].get('reason')})")
                     for d in p["seeds"])
    return (f"report written to {r['report']}/ (index.html, report.md, summary.json)\n"
            f"MD: {p['placement']} placement, {p['onset']} onset; {wins}; "
            f"{p['analysed_frames']} frames analysed\n"
            + (f"fit refused: {r['fit_refused']}\n" if r.get("fit_refused") else "")
            + f"phase: {r['analysis']['phase']}; tracer parameters from {r['fit']['source']}\n"
            f"chi2/dof of P(u_y): " + ", ".join(f"{k} {v:.3g}" for k, v in a["vdf_chi2_per_dof"].items()
                                               if k.endswith("_y")))


REPORT = Command("report", "the main job: MD of a scene -> interface VDFs -> tracer-model fit -> "
                 "analytic, FEM and Langevin predictions -> report folder (default scene: interface)",
                 _add, _run, _text, scene_class=MDScene)


def _add_joint(p):
    from md.jobs.joint_refit import DEFAULT_MODELS

    p.add_argument("folder", help="a report folder written by `python -m md report` (holds joint.npz)")
    p.add_argument("--models", default=",".join(DEFAULT_MODELS),
                   help="comma list of joint models (default: %(default)s)")
    p.add_argument("--slabs", default="all",
                   help="all (default), main, or a comma list of slab lower edges in sigma (-3 .. 2)")
    p.add_argument("--delta", default="0",
                   help="smoothing of the FEM models' friction at q = 0 (q-units, 0..5; 0: Coulomb, the "
                   "report's); a comma list fits each in turn (a profile); 'fit' fits delta in [0, 5] "
                   "for each FEM model of --models (default then fem+drag+grad-2psi)")


def _run_joint(args):
    from md.jobs.joint_refit import refit

    models = [m.strip() for m in args.models.split(",") if m.strip()]
    if str(args.delta).strip() == "fit":
        from md.jobs.joint_refit import DEFAULT_MODELS, fit_delta

        if models == list(DEFAULT_MODELS):  # the default list holds non-FEM models
            models = ["fem+drag+grad-2psi"]
        return fit_delta(args.folder, models, args.slabs)
    try:
        deltas = [float(d) for d in str(args.delta).split(",")]
    except ValueError:
        raise ParameterError("delta", args.delta, "a number or a comma list of numbers in [0, 5]") from None
    runs = [refit(args.folder, models, args.slabs, d) for d in deltas]
    if len(runs) == 1:
        return runs[0]
    return {"report": runs[0]["report"], "profile": runs, "deltas": deltas,
            "seconds": sum(r["seconds"] for r in runs)}


def _fmt(v, spec):
    return "-" if v is None or v != v else format(v, spec)


def _fit_columns(f) -> str:
    """negative mass (* when flagged), Pearson chi2/dof and <u_y u_z> of one fit digest."""
    flag = "*" if f["flagged"] else " "
    return (f"{f['negative_mass']:9.1e}{flag} {_fmt(f['pearson_dof'], '8.2f')} "
            f"{_fmt(f.get('M_11'), '10.4f')}")


def _text_joint(r):
    if "delta_fit" in r:
        lines = [f"the friction's smoothing delta fitted in [{r['bounds'][0]:g}, {r['bounds'][1]:g}] "
                 f"({r['seconds']:.0f} s)",
                 f"  {'slab':<9} {'model':<20} {'delta':>6} {'+-':>6} {'neg. mass':>9}  {'chi2/dof':>8} "
                 f"{'<u_y u_z>':>10} {'fits':>5} {'s':>6}"]
        for row in r["delta_fit"]:
            lo, hi = row["slab"]
            for m, f in row["fits"].items():
                err = "bound" if f["at_bound"] else _fmt(f["delta_error"], ".3f")
                lines.append(f"  [{lo:g}, {hi:g})  {m:<20} {f['delta']:6.3f} {err:>6} "
                             f"{_fit_columns(f['digest'])} {f['evaluations']:5d} {f['seconds']:6.0f}")
        lines.append("* flagged: negative mass above 1e-3")
        return "\n".join(lines)
    if "profile" in r:
        lines = [f"profile over the friction's smoothing delta: {r['deltas']} ({r['seconds']:.0f} s)"]
        for run in r["profile"]:
            lines += ["", f"delta = {run['delta']:g}", _text_joint(run)]
        return "\n".join(lines)
    lines = [f"joint fits of {r['report']} (delta {r.get('delta', 0):g}; {r['seconds']:.0f} s)"]
    for row in r["slabs"]:
        lo, hi = row["slab"]
        if "fits" not in row:
            lines.append(f"slab [{lo:g}, {hi:g}): {row.get('note')}")
            continue
        best = row["ranking"]["best_aic"]
        d = row.get("dispersion") or {}
        phis = ", ".join(f"{k} {d[k]['phi']:.3f} +- {d[k]['sigma']:.3f}"
                         for k in ("blocks", "groups") if k in d)
        lines.append(f"slab [{lo:g}, {hi:g}), {row['samples']} samples, best eligible by AIC: {best}; "
                     f"dispersion phi between {phis or 'n/a'}")
        lines.append(f"  {'model':<20} {'k':>2} {'conv':>5} {'dAIC':>10} {'neg. mass':>9} {'chi2/dof':>9} "
                     f"{'<u_y u_z>':>10} {'s':>6}")
        aic0 = min(x["aic"] for x in row["ranking"]["table"])
        for x in row["ranking"]["table"]:
            f = row["fits"][x["model"]]
            lines.append(f"  {x['model']:<20} {x['k']:>2} {str(f['converged']):>5} {x['aic'] - aic0:10.1f} "
                         f"{_fit_columns(f)} {f['seconds']:6.1f}")
    lines.append("* flagged: negative mass above 1e-3, not eligible")
    return "\n".join(lines)


JOINT = Command("joint", "the joint P(u_y, u_z) fits of a finished report again, per slab, with "
                "any joint models (no MD)", _add_joint, _run_joint, _text_joint)
