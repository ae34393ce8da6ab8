"""``python -m md report``: the main job (md/jobs/report.py)."""

from __future__ import annotations

from md.scene import MDScene
from powdershear import Command, check_output_dir, check_seed, scene_from_args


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
                   help="number of independent MD runs pooled (default 3; 2 with --quick); they "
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
