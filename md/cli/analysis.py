"""Commands ``restitution``, ``fcc-energy`` and ``analyze`` of ``python -m md``."""

from __future__ import annotations

import numpy as np

from md.core.errors import BlowUpError
from md.core.frame import Frame
from md.scene import TABLE1, MDScene
from powdershear import Command, ParameterError, Timer, atomic_write_bytes, check_int, check_real, check_seed

__all__ = ["RESTITUTION", "FCC_ENERGY", "ANALYZE", "PATTERNS", "COMMANDS"]


# --------------------------------------------------------------------------------------------
# restitution
# --------------------------------------------------------------------------------------------
def _add_restitution(p):
    p.add_argument("--zeta", type=float, default=1.0, help="dashpot zeta* (default 1)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="incident relative speed at r >= r_c, sqrt(eps/m) (default 1)")
    p.add_argument("--cutoff", type=float, default=3.0, help="LJ cutoff r_c (default 3)")
    p.add_argument("--curve", action="store_true",
                   help="also the curves of Fig. 1: e(zeta*) for the two incident speeds")
    p.add_argument("--plot", metavar="PNG", default=None, help="write Fig. 1 as a PNG")


def _run_restitution(args):
    from md.physics import restitution as R

    with Timer() as t:
        c = R.restitution_coefficient(args.zeta, args.speed, args.cutoff)
        res = {"e": c.e, "e_contact": c.e_contact, "e_well": c.e_well, "zeta": c.zeta,
               "speed": c.speed, "speed_contact_in": c.speed_contact_in,
               "speed_contact_out": c.speed_contact_out, "speed_out": c.speed_out,
               "contact_time": c.contact_time, "min_distance": c.min_distance,
               "touched": c.touched, "cutoff": c.cutoff,
               "definition": "e = |v_out| / |v_in| of the relative velocity at r >= r_c "
                             "(e_contact: at r = sigma; e_well: at r = 2^(1/6) sigma)"}
        if args.curve or args.plot:
            zetas = np.round(np.linspace(0.0, 3.2, 33), 10)
            res["fig1"] = R.fig1_curve(zetas, cutoff=args.cutoff)
        if args.plot:
            _plot_fig1(res["fig1"], args.plot)
            res["plot"] = args.plot
    res["timings"] = {"seconds": t.seconds}
    return res


def _plot_fig1(fig1, path):
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.4))
    for c, ls in zip(fig1["curves"], ("-", "--"), strict=False):
        ax.plot(fig1["zeta"], c["e"], ls, label=f"v = {c['speed']:.3f}")
    ax.set_xlabel(r"$\zeta^*$")
    ax.set_ylabel("e")
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


RESTITUTION = Command("restitution", "restitution coefficient e of a head-on two-body LJ + dashpot "
                      "collision (paper Fig. 1)", _add_restitution, _run_restitution,
                      out_files=("plot",))

# --------------------------------------------------------------------------------------------
# fcc-energy
# --------------------------------------------------------------------------------------------
def _add_fcc(p):
    p.add_argument("--density", type=float, action="append", default=None,
                   help="crystal density n* (repeatable; default 0.8 0.9 1.0 1.0915)")
    p.add_argument("--face", choices=("100", "111"), action="append", default=None,
                   help="face (repeatable; default both)")
    p.add_argument("--cutoff", type=float, default=3.0, help="LJ cutoff r_c (default 3)")
    p.add_argument("--target", type=float, default=3.5,
                   help="Delta E to locate: the density at which each energy equals it")


def _run_fcc(args):
    from md.physics import fcc

    check_real("target", args.target, 0.0, 1000.0, lo_open=True)
    dens = args.density or [0.8, 0.9, 1.0, 1.0915]
    faces = args.face or list(fcc.FACES)
    with Timer() as t:
        rows = fcc.activation_table(dens, faces, args.cutoff)
        where = {f: {q: fcc.density_for(args.target, f, q, cutoff=args.cutoff)
                     for q in fcc.QUANTITIES} for f in faces}
    return {"rows": rows, "density_reproducing_target": where, "target": args.target,
            "timings": {"seconds": t.seconds}}


def _text_fcc(res):
    out = [f"{'n*':>7} {'face':>5} {'binding':>8} {'hop':>7} {'top-hol':>8} {'bridge':>8} {'top':>7}"]
    for r in res["rows"]:
        out.append(f"{r['density']:7.4f} {r['face']:>5} {r['binding']:8.3f} {r['hop_barrier']:7.3f}"
                   f" {r['top_barrier']:8.3f} {r['bridge_binding']:8.3f} {r['top_binding']:7.3f}")
    out.append(f"density at which each energy equals {res['target']:g} eps (None: not in 0.35..1.3):")
    for f, d in res["density_reproducing_target"].items():
        out.append(f"  ({f}) " + ", ".join(f"{q}: {v if v is None else round(v, 3)}" for q, v in d.items()))
    return "\n".join(out)


FCC_ENERGY = Command("fcc-energy", "energy of a gas particle above an FCC wall and the activation "
                     "energies (paper Appendix B)", _add_fcc, _run_fcc, _text_fcc)

# --------------------------------------------------------------------------------------------
# analyze
# --------------------------------------------------------------------------------------------
def _add_analyze(p):
    p.add_argument("trajectory", metavar="TRAJ",
                   help="extended XYZ (.xyz), LAMMPS text dump (.dump/.lammpstrj), GSD, or an "
                        "engine final.npz")
    p.add_argument("--format", default=None, help="file format if the suffix does not say it")
    p.add_argument("--drop-truncated", action="store_true",
                   help="skip an incomplete last frame (a run still writing) instead of refusing")
    p.add_argument("--shear-rate", type=float, default=None,
                   help="gamma-dot* (LAMMPS dumps do not store it; XYZ comments do)")
    p.add_argument("--classify-every", type=int, default=1, metavar="K",
                   help="label every K-th frame (the last one always; default 1)")
    p.add_argument("--skip", type=float, default=0.0,
                   help="fraction of the frames at the start left out of the averages (default 0)")
    p.add_argument("--slab", type=float, nargs=2, default=(-0.5, 0.5), metavar=("LO", "HI"),
                   help="slab of the moments, distance from the interface into the gas "
                        "(default -0.5 0.5: centred on the interface)")
    p.add_argument("--eps-definition", choices=("slope", "tanh", "10-90"), default="slope",
                   help="lambda = n0/|n'(z0)| (paper App. D, default), the tanh width, or the "
                        "10-90 %% width")
    p.add_argument("--raw-moments", action="store_true",
                   help="fit raw moments (as the paper) instead of central ones")
    p.add_argument("--fit", action="store_true", help="fit even if the last frame is not plate+gas")
    p.add_argument("--models", nargs="+", choices=("first-order", "fem"), default=None,
                   help="forward models fitted (default: md.analysis.pipeline.DEFAULTS, both)")
    p.add_argument("--no-slabs", action="store_true",
                   help="skip the per-slab table and the spatial model (main slab only)")
    p.add_argument("--weights", choices=("diagonal", "full"), default="diagonal",
                   help="least-squares weights of the moment fit (default diagonal, sandwich errors)")
    p.add_argument("--orders", type=int, nargs="+", default=[2, 3, 4],
                   help="moment orders fitted (default 2 3 4; the paper: 2 and the amplitude of 3)")
    p.add_argument("--separate-psi", action="store_true",
                   help="separate node angles for the shear and the gradient terms")
    p.add_argument("--fem", action="store_true", help="also the FEM prediction of the VDFs")
    p.add_argument("--plot", metavar="PNG", default=None, help="interface figure (profiles, moments, VDFs)")
    p.add_argument("--snapshot", metavar="PNG", default=None, help="snapshot of the last frame")


def _frames(args):
    from pathlib import Path

    path = Path(args.trajectory)
    if path.suffix == ".npz":
        import zipfile
        import zlib

        try:
            with np.load(path, allow_pickle=False) as d:
                fr = Frame(d["positions"], d["velocities"], float(d["box_length"]),
                           float(d["shear_offset"]), float(d["shear_rate"]), float(d["time"]),
                           int(d["step"]))
        except FileNotFoundError:
            raise ParameterError("trajectory", str(path), "an existing file") from None
        except IsADirectoryError:
            raise ParameterError("trajectory", str(path), "an engine final.npz",
                                 "a folder, not a file") from None
        except ParameterError as e:
            raise ParameterError("trajectory", str(path), "an engine final.npz", str(e)) from None
        except KeyError as e:
            raise ParameterError("trajectory", str(path), "an engine final.npz",
                                 f"no array {e}: a foreign npz") from None
        except (ValueError, OSError, EOFError, TypeError, zipfile.BadZipFile, zlib.error) as e:
            why = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise ParameterError("trajectory", str(path), "an engine final.npz",
                                 f"unreadable: {why}") from None
        return [fr]
    from md.formats.trajectory import read_trajectory

    frames = read_trajectory(path, args.format, shear_rate=args.shear_rate,
                             drop_truncated=args.drop_truncated)
    if not frames:
        raise ParameterError("trajectory", str(path), "a file with at least one frame")
    if args.shear_rate is not None:
        for f in frames:
            f.shear_rate = float(args.shear_rate)
    return frames


def _run_analyze(args):
    from md.analysis.fit import predicted_vdfs
    from md.analysis.phases import classify

    if not 0.0 <= args.skip < 1.0:
        raise ParameterError("skip", args.skip, "[0, 1)")
    for v in args.slab:
        check_real("slab", v, -1e4, 1e4)
    if not args.slab[1] > args.slab[0]:
        raise ParameterError("slab", list(args.slab), "LO < HI")
    if args.shear_rate is not None:
        check_real("shear-rate", args.shear_rate, -10.0, 10.0)  # MDScene's range (and mirror)
    if not args.orders or any(o not in (2, 3, 4) for o in args.orders) \
            or len(set(args.orders)) != len(args.orders):
        raise ParameterError("orders", list(args.orders), "distinct moment orders out of 2 3 4")
    check_int("classify-every", args.classify_every, 1, 10**9)
    with Timer() as t_read:
        frames = _frames(args)
    timings = {"read_seconds": t_read.seconds}
    every = args.classify_every
    if every < 1:
        raise ParameterError("classify-every", every, "an integer >= 1")
    with Timer() as t_cls:
        labels = [classify(f, variants=False).label if i % every == 0 else None
                  for i, f in enumerate(frames[:-1])]
        last = classify(frames[-1])
        labels.append(last.label)
    timings["classify_seconds"] = t_cls.seconds
    res = {"phase": last.label, "reason": last.reason, "confidence": last.confidence,
           "margins": last.margins, "frames": len(frames), "labels": labels,
           "N": frames[-1].N, "box_length": frames[-1].box_length,
           "shear_rate": frames[-1].shear_rate, "time": frames[-1].time}
    if args.snapshot:
        from md.analysis.render import snapshot

        snapshot(frames[-1], args.snapshot, title=f"{last.label} (confidence {last.confidence:.2f})")
        res["snapshot"] = args.snapshot
    has_interface = last.label == "plate+gas" or args.fit
    if not has_interface:
        res["interface"] = None
        res["fit"] = None
        res["note"] = ("no planar interface with gas in this pattern: no interface fit "
                       "(use --fit to force it)")
        res["timings"] = timings
        return res
    use = frames[int(args.skip * len(frames)):] or frames[-1:]
    from md.analysis import analyse_interface

    opts = dict(slab=tuple(args.slab), eps_definition=args.eps_definition,
                centered=not args.raw_moments, weights=args.weights,
                shared_psi=not args.separate_psi)
    if args.orders:
        opts["orders"] = tuple(args.orders)
    if args.models:
        opts["models"] = tuple(args.models)
    if args.no_slabs:
        opts.update(per_slab=False, spatial=False)
    with Timer() as t_an:
        try:
            an = analyse_interface(use, **opts)
        except ParameterError as e:
            res.update(interface=None, fit=None, note=f"interface fit failed: {e}", timings=timings)
            return res
        prof, rm, itf = an.profiles, an.moments, an.interface
        zc = float(prof.cluster_centers[-1])
        L = frames[-1].box_length
        pos = [((zc + s * itf.half_thickness + 0.5 * L) % L) - 0.5 * L for s in (-1, 1)]
        res["interface"] = {"positions_last_frame": pos, "cluster_center_last_frame": zc,
                            **itf.to_dict()}
        res["eps"], res["eps_err"] = itf.eps, itf.eps_err
        res["local_shear_rate_gas"] = {"value": an.local_shear_rate[0], "stderr": an.local_shear_rate[1]}
        res["slab"] = {"range": list(args.slab), "samples": rm.count}
        fit = an.fits["first-order"]
        d = fit.to_dict()
        d.pop("covariance")
        res["fit"] = {k: d[k] for k in ("kappa", "kappa_err", "D", "D_err", "epsA", "epsA_err",
                                        "psi", "psi_err", "A", "A_err", "friction_force",
                                        "chi2_dof", "dof", "centered", "shear_rate", "g", "a")}
        res["fit"].update(g_err=fit.extra["g_err"], D_unbounded=fit.extra["at_bound"],
                          psi_grad=fit.psi_grad, psi_grad_err=fit.psi_grad_err,
                          weights=fit.extra["weights"], orders=list(fit.orders))
        summ = an.summary()
        res["fits"] = summ["fits"]
        res["drag"] = summ["drag"]
        res["per_slab"] = summ["per_slab"]
        res["fit_speed_vs_error"] = summ["speed_vs_error"]
        pred = predicted_vdfs(fit, an.vdf, slab=an.main_slab, fem=args.fem)
        res["vdf_chi2_dof"] = pred.get("chi2_dof")
        from md.analysis.fit import PAPER, chi2_of, paper_fit

        pf = paper_fit(centered=not args.raw_moments)
        res["paper"] = {**PAPER, "epsA": pf.epsA, "moments_chi2_dof": chi2_of(pf, rm)[0]}
        if args.plot:
            from md.analysis.render import plot_interface

            plot_interface(args.plot, prof, rm, fit, pred, paper=pf)
            res["plot"] = args.plot
    timings["analysis_seconds"] = t_an.seconds
    res["timings"] = timings
    return res


def _text_analyze(res):
    out = [f"phase: {res['phase']}  (confidence {res['confidence']:.2f}; {res['reason']})",
           f"frames: {res['frames']}, N = {res['N']}, L = {res['box_length']:.4g}"]
    itf = res.get("interface")
    if itf:
        out.append(f"interfaces at z = {itf['positions_last_frame'][0]:.3f}, "
                   f"{itf['positions_last_frame'][1]:.3f}; lambda = {itf['lam']:.3f} +- "
                   f"{itf['lam_err']:.3f}, eps = {res['eps']:.3f} +- {res['eps_err']:.3f}")
    f = res.get("fit")
    if f:
        out.append(f"kappa = {f['kappa']:.4g} +- {f['kappa_err']:.2g}, D = {f['D']:.4g} +- "
                   f"{f['D_err']:.2g}, eps A = {f['epsA']:.4g} +- {f['epsA_err']:.2g}, "
                   f"A = {f['A']}, psi = {f['psi']:.4g} +- {f['psi_err']:.2g} "
                   f"(chi2/dof {f['chi2_dof']:.3g})")
    if res.get("note"):
        out.append("note: " + res["note"])
    return "\n".join(out)


ANALYZE = Command("analyze", "classify the last frame of a trajectory (Fig. steady) and, with a "
                  "plate+gas interface, measure profiles, eps and fit the tracer model",
                  _add_analyze, _run_analyze, _text_analyze, out_files=("snapshot", "plot"))

# --------------------------------------------------------------------------------------------
# patterns: run Table I points and classify
# --------------------------------------------------------------------------------------------
def _add_patterns(p):
    p.add_argument("presets", nargs="*", default=None,
                   help="presets to run (default: table1-a .. table1-i)")
    p.add_argument("--N", type=int, default=2000, help="particles (default 2000; the paper: 10^4)")
    p.add_argument("--time", type=float, default=100.0, help="sheared run length in t0 (default 100)")
    p.add_argument("--equilibration", type=float, default=10.0,
                   help="WCA equilibration in t0 (default 10; the paper: 100)")
    p.add_argument("--frames", type=int, default=10, help="frames kept and classified (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dir", default="patterns", help="folder for snapshots, trajectories, JSON")
    p.add_argument("--dt", type=float, default=None,
                   help="time step in t0 (default: the scene's 0.005)")
    p.add_argument("--skin", type=float, default=None,
                   help="Verlet skin in sigma (default: the scene's 0.5)")
    p.add_argument("--rule", choices=("affine", "profile", "adaptive"), default=None,
                   help="Verlet-list rebuild rule (default: the scene's adaptive)")
    p.add_argument("--fresh", action="store_true",
                   help="ignore checkpoints in --dir (default: resume or extend a run of the same "
                        "scene and seed from its checkpoint)")
    p.add_argument("--hold", type=float, default=None,
                   help="stop a point once its label has held this many t0 (default: run --time)")
    p.add_argument("--start", choices=("boundary-driven", "imposed-profile"), default="boundary-driven",
                   help="start protocol (default: the paper's boundary-driven start)")


def _run_patterns(args):
    from md.jobs.patterns import expected_label, montage_from_runs, run_pattern

    presets = args.presets or [f"table1-{k}" for k in TABLE1]
    for p in presets:  # every input is checked before the first point runs
        MDScene.preset(p)
    check_int("N", args.N, 2, 10**7)
    check_real("time", args.time, 0.0, 1e6, lo_open=True)
    check_real("equilibration", args.equilibration, 0.0, 1e6)
    check_int("frames", args.frames, 1, 10000)
    check_seed("seed", args.seed)
    if args.dt is not None:
        check_real("dt", args.dt, 0.0, 0.02, lo_open=True)
    if args.skin is not None:
        check_real("skin", args.skin, 0.0, 2.0, lo_open=True)
    if args.hold is not None:
        check_real("hold", args.hold, 0.0, 1e6, lo_open=True)
    rows, failed, first_error = [], [], None
    for p in presets:
        try:
            r = run_pattern(p, N=args.N, time_units=args.time, seed=args.seed, frames=args.frames,
                            equilibration_time=args.equilibration, out=args.dir,
                            resume=not args.fresh, dt=args.dt, skin=args.skin, rule=args.rule, hold=args.hold,
                            impose_profile=args.start == "imposed-profile")
        except BlowUpError as e:  # one unstable point does not stop the others
            first_error = first_error or e
            failed.append({"preset": p, "expected": expected_label(p), "error": str(e),
                           "step": e.step, "checkpoint": e.checkpoint})
            continue
        r.pop("scene", None)
        rows.append(r)
    if not rows:  # every point failed: the first failure is the one-line error
        raise first_error
    montage = str(montage_from_runs(args.dir, [r["preset"] for r in rows]))
    res = {"runs": rows, "failed": failed, "matches": sum(r["match"] for r in rows),
           "seed": args.seed, "montage": montage}
    if failed:  # the finished points are printed and saved; the status (2) says some failed, as a sweep
        res["exit_status"] = 2
        res["failure"] = (f"{len(failed)} of {len(presets)} points failed; first: "
                          f"{failed[0]['preset']}: {failed[0]['error']}")
    return res


def _text_patterns(res):
    out = [f"{'preset':<10} {'paper':<17} {'classified':<17} {'conf':>5} {'N':>6} {'t/t0':>6}"
           f" {'held t0':>7} {'wall s':>7}"]
    for r in res["runs"]:
        held = r.get("stable_for_t0")
        out.append(f"{r['preset']:<10} {r['expected'] or '-':<17} {r['phase']:<17} {r['confidence']:5.2f}"
                   f" {r['N']:6d} {r['run_time_t0']:6g} {held if held is not None else '-':>7}"
                   f" {r['wall_seconds']:7.0f}")
    for r in res.get("failed", []):
        out.append(f"{r['preset']:<10} {r['expected'] or '-':<17} failed: {r['error']}")
    return "\n".join(out)


PATTERNS = Command("patterns", "run Table I state points with the engine and classify the frames "
                   "(snapshots as PNG)", _add_patterns, _run_patterns, _text_patterns,
                   out_dirs=("dir",))

# --------------------------------------------------------------------------------------------
# survey: one state point over seeds (Fig. initial_configuration)
# --------------------------------------------------------------------------------------------
def _add_survey(p):
    p.add_argument("preset", help="the preset the runs were made with, e.g. initial-configuration")
    p.add_argument("dirs", nargs="+", help="run folders of `md patterns` (one per seed)")
    p.add_argument("--png", default=None,
                   help="montage PNG (default: <preset>-seeds.png in the first folder)")


def _run_survey(args):
    from md.jobs.patterns import seed_survey

    MDScene.preset(args.preset)
    return seed_survey(args.dirs, args.preset, args.png)


def _text_survey(res):
    out = [f"{res['preset']} over {res['seeds']} seeds (paper: {res['expected'] or '-'})",
           f"{'seed':>5} {'pattern':<30} {'conf':>5} {'held t0':>7} {'t/t0':>6} {'wall min':>8}"
           f"  {'a_x':>4} {'a_y':>4} {'a_z':>4}  leaning"]
    for r in res["rows"]:
        m = r["modes"]
        out.append(f"{r['seed']:5d} {r['pattern']:<30} {r['confidence']:5.2f} {r['stable_for_t0'] or 0:7g}"
                   f" {r['run_time_t0']:6g} {(r['wall_seconds'] or 0) / 60:8.1f}"
                   f"  {m['x']:4.2f} {m['y']:4.2f} {m['z']:4.2f}  {r['leaning']}")
    out.append("patterns: " + ", ".join(f"{k} x{v}" for k, v in res["patterns"].items()))
    out.append("leanings (longest density modes): "
               + ", ".join(f"{k} x{v}" for k, v in res["leanings"].items()))
    return "\n".join(out)


SURVEY = Command("survey", "the patterns and orientations that finished runs of one preset reached "
                 "over seeds (last frames, montage)", _add_survey, _run_survey, _text_survey,
                 out_files=("png",))

COMMANDS = [RESTITUTION, FCC_ENERGY, ANALYZE, PATTERNS, SURVEY]

