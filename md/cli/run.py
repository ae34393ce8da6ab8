"""``python -m md run`` (one MD run, md.engine.driver.run) and ``python -m md bench`` (md.jobs.bench)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from md.scene import MDScene
from powdershear import Command, ParameterError, check_int, check_real, check_seed, scene_from_args

__all__ = ["RUN", "BENCH"]


def _add_run(p: argparse.ArgumentParser) -> None:
    p.add_argument("--N", type=int, default=None, help="number of particles (default: the scene's)")
    p.add_argument("--steps", type=int, default=None,
                   help="sheared steps after the equilibration (default: the scene's); the speed "
                   "is measured over them")
    p.add_argument("--dt", type=float, default=None, help="time step in t0 (default 0.005)")
    p.add_argument("--seed", type=int, default=0, help="seed of placement and velocities")
    p.add_argument("--thermo-every", type=int, default=100, metavar="K",
                   help="time-series interval in steps (default 100)")
    p.add_argument("--trajectory-every", type=int, default=0, metavar="K",
                   help="trajectory frame interval (default 0: none)")
    p.add_argument("--trajectory-format", default="xyz", choices=("xyz", "dump"),
                   help="extended XYZ or LAMMPS dump (both open in OVITO)")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="K",
                   help="checkpoint interval (default 0: only at the end)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its checkpoint.npz (after a kill, or to "
                   "extend it to a larger --steps): bit for bit, with thermo and trajectory cut "
                   "back to the checkpoint's step; a checkpoint of another scene, seed or start, "
                   "or one past --steps, is refused; no checkpoint: a fresh run (default: a "
                   "fresh run that replaces the folder's files)")
    p.add_argument("--start", choices=("boundary-driven", "imposed-profile"), default=None,
                   help="shear onset: boundary-driven (the paper's, default: only the sheared "
                   "boundary is switched on) or imposed-profile (adds gamma-dot z e_y to the "
                   "velocities at the switch; scene key impose_profile)")
    p.add_argument("--initial", choices=("random", "plate", "cylinder"), default="random",
                   help="placement: random (the paper's, default) or a pre-formed plate / cylinder "
                   "plus gas (md/engine/initial.py)")
    p.add_argument("--threads", type=int, default=None,
                   help="numba threads (default: 1 below N = 3000, else all; results do not "
                   "depend on it)")


def _run(args: argparse.Namespace) -> dict:
    scene = scene_from_args(args, MDScene, N=args.N, steps=args.steps, dt=args.dt)
    if not args.out:
        raise ParameterError("out", None, "a folder for the run's files (--out DIR)")
    from md.engine.driver import RunFiles, RunPlan, run

    if args.start is not None:
        scene = scene.replace(impose_profile=args.start == "imposed-profile")
    seed = check_seed("seed", args.seed)
    for name in ("thermo_every", "trajectory_every", "checkpoint_every"):
        check_int(name.replace("_", "-"), getattr(args, name), 1 if name == "thermo_every" else 0,
                  10**9)
    plan = RunPlan(scene, seed, steps=scene.steps, start=args.initial, out=args.out,
                   resume=args.resume, checkpoint_every=args.checkpoint_every,
                   trajectory_every=args.trajectory_every,
                   trajectory_format=args.trajectory_format,
                   thermo_every=args.thermo_every,
                   files=RunFiles(log=None), threads=args.threads)
    # the folder's result.json describes a finished command: a run that fails from here on
    # must not leave one of an earlier run beside its new files
    stale = Path(args.out) / "result.json"
    if stale.exists():
        stale.unlink()
    res = run(plan, progress=None).summary
    for w in res.get("warnings", []):
        print(f"md run: warning: {w}", file=sys.stderr)
    return res


def _text_run(r: dict) -> str:
    out = [f"model: {r['model']['boundary']}, {r['model']['forces']}, start "
           f"{r['model']['start']} ({r['model'].get('initial', 'random')} placement)",
           f"N = {r['N']}, {r['steps']} sheared steps of dt = {r['dt']:g}",
           f"atom_steps_per_s      {r['atom_steps_per_s']:.4g}",
           f"neighbor_rebuilds     {r['neighbor_rebuilds']} (every {r['steps_per_rebuild']:.3g} steps)",
           f"energy_budget_residual {r['energy_budget_residual']:.3g}"]
    for k in ("temperature", "potential_energy_per_particle", "shear_stress"):
        out.append(f"{k:<30} {r[k]['mean']:.6g} +- {r[k]['sem']:.2g}")
    out += [f"warning: {w}" for w in r.get("warnings", [])]
    out.append(f"final frame: {r.get('final_frame_path')}")
    out.append(f"checkpoint:  {r.get('checkpoint_path')}")
    if r.get("resumed_from_step") is not None:
        out.append(f"resumed from sheared step {r['resumed_from_step']}")
    return "\n".join(out)


RUN = Command("run", "one MD run: set-up, WCA equilibration, sheared LJ + dashpot steps "
              "(--resume continues a killed run from its checkpoint)",
              _add_run, _run, _text_run, scene_class=MDScene)


def _add_bench(p: argparse.ArgumentParser) -> None:
    p.add_argument("--N", type=int, default=10000, help="particles of the side-by-side run")
    p.add_argument("--steps", type=int, default=2000, help="sheared steps timed (default 2000)")
    p.add_argument("--sizes", default="1000,3000,10000,30000,100000",
                   help="N values of the time-per-step curve (comma separated)")
    p.add_argument("--size-steps", type=int, default=200, help="steps per size of the curve")
    p.add_argument("--equilibration-time", type=float, default=5.0,
                   help="WCA time of the bench start state (the speed after onset hardly "
                   "depends on it; the paper's 100 t0 via --set)")
    p.add_argument("--skins", default="0.5,0.7,1.0", help="our skins to try (fastest reported)")
    p.add_argument("--lammps-skins", default="0.5,0.8,1.0,1.3",
                   help="LAMMPS's skins to try (fastest safe one reported)")
    p.add_argument("--states", default="onset,plate+gas",
                   help="states timed: onset (the steps after the switch) and plate+gas (formed "
                   "from the random start in --plate-time, cached in --out)")
    p.add_argument("--plate-time", type=float, default=150.0,
                   help="shear time that forms the plate+gas state [t0]")
    p.add_argument("--rules", default="affine,profile,adaptive",
                   help="rebuild rules timed (the scene's rule, affine by default, for the N curve)")
    p.add_argument("--classifier-sizes", default="10000,100000",
                   help="N of the phase-classifier timing, compiled vs flood fill ('' skips it)")
    p.add_argument("--no-lammps", action="store_true", help="skip LAMMPS even if installed")
    p.add_argument("--repeats", type=int, default=1,
                   help="alternate ours and LAMMPS this many times; medians reported")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--baseline", default=None,
                   help="a bench.json to print this run beside (default: the committed record "
                   "docs/benchmarks/md.json; '' for none)")


def _bench(args: argparse.Namespace) -> dict:
    from md.jobs.bench import RECORD, run_bench

    scene = scene_from_args(args, MDScene, N=args.N)
    sizes = [check_int("sizes", _number("sizes", s, int), 2, 10**7)
             for s in str(args.sizes).split(",") if s.strip()]
    skins = [check_real("skins", _number("skins", s, float), 0.0, 2.0, lo_open=True)
             for s in str(args.skins).split(",") if s.strip()]
    check_real("equilibration-time", args.equilibration_time, 0.0, 1e6)
    check_seed("seed", args.seed)
    check_int("steps", args.steps, 1, 10**9)
    check_int("size-steps", args.size_steps, 1, 10**9)
    return run_bench(scene, steps=check_int("steps", args.steps, 1), sizes=sizes,
                     size_steps=check_int("size-steps", args.size_steps, 1),
                     equilibration_time=args.equilibration_time, skins=skins,
                     lammps=not args.no_lammps, seed=args.seed, out=args.out,
                     repeats=check_int("repeats", args.repeats, 1, 100),
                     rules=_names(args.rules), states=_names(args.states),
                     plate_time=check_real("plate-time", args.plate_time, 0.0, lo_open=True),
                     lammps_skins=[float(s) for s in str(args.lammps_skins).split(",") if s.strip()],
                     classifier_sizes=[check_int("classifier-sizes", _number("classifier-sizes", s, int),
                                                 1000, 10**6)
                                       for s in str(args.classifier_sizes).split(",") if s.strip()],
                     baseline=RECORD if args.baseline is None else (args.baseline or None))


def _names(text: str) -> list[str]:
    return [s.strip() for s in str(text).split(",") if s.strip()]


def _number(name, text, kind):
    try:
        return kind(text.strip())
    except ValueError:
        what = "integers" if kind is int else "numbers"
        raise ParameterError(name, text, f"comma-separated {what}") from None


BENCH = Command("bench", "our MD against LAMMPS on the interface scene, and time per step "
                "against N (table and PNG)", _add_bench, _bench,
                lambda r: r.get("table", ""), scene_class=MDScene)
