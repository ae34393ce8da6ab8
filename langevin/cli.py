"""langevin's command line, ``python -m langevin COMMAND`` (docs/langevin.md): the presets and
scenes, ``run`` (one tracer ensemble), ``spatial`` (tracers crossing an interface) and ``bench``."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from kramers.scene import G_MAX, NU_MAX, TracerParams, TracerScene
from langevin.bench import run_bench, table, write_record
from langevin.ensemble import Save, integrate
from langevin.spatial import SpatialTracerScene, integrate_spatial
from powdershear import (
    Command,
    atomic_savez,
    check_finite_result,
    check_output_file,
    check_real,
    check_seed,
    cli_main,
    presets_command,
    scene_command,
    scene_from_args,
)

__all__ = ["main", "COMMANDS", "RUN_COMMAND", "SPATIAL_COMMAND", "BENCH_COMMAND"]


def _add(p: argparse.ArgumentParser) -> None:
    p.add_argument("--g", type=float, default=None,
                   help="dimensionless shear g = gamma-dot/(D kappa^2) (default: the scene's; the default "
                        "scene 'free' has g = 0)")
    p.add_argument("--nu", type=float, default=None,
                   help="dimensionless viscous drag nu = gamma_v/(D kappa^2) (default: the "
                        "scene's, 0 in 'free')")
    p.add_argument("--dt", type=float, default=0.1, help="step dtau (dimensionless), default 0.1")
    p.add_argument("--tracers", type=int, default=10000, help="number of tracers (default 1e4)")
    p.add_argument("--steps", type=int, default=1000,
                   help="steps of the averaging window (default 1000)")
    p.add_argument("--burn-in", type=int, default=None,
                   help="steps discarded first (default ceil(20/dt))")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--scheme", default="strang",
                   help="strang (ExactSplitting, default), em (EulerMaruyama), lie (LieSplitting)")
    p.add_argument("--init", default="exponential", choices=["exponential", "zero"],
                   help="initial law: exp(-|q|)/(2 pi) (default) or q = 0")
    p.add_argument("--bins", type=int, default=60, help="histogram bins per axis (default 60)")
    p.add_argument("--q-max", type=float, default=None,
                   help="histogram range [-q_max, q_max] (default 12 + 40|g|, at most 200)")


def _run(args: argparse.Namespace) -> dict:
    scene = scene_from_args(args, TracerScene)  # default: the preset 'free' (g = nu = a = 0)
    params = scene.dimensionless()
    changes = {}
    if args.g is not None:
        changes["g"] = check_real("g", args.g, -G_MAX, G_MAX)
    if args.nu is not None:
        changes["nu"] = check_real("nu", args.nu, 0.0, NU_MAX)
    if changes:
        d = {k: getattr(params, k) for k in ("g", "a", "nu", "psi", "momentum_unit", "time_unit")}
        d.update(changes)
        params = TracerParams(**d)
    check_real("dt", args.dt, 0.0, lo_open=True)
    with warnings.catch_warnings(record=True):  # printed once below, without source lines
        warnings.simplefilter("ignore")
        res = integrate(params, args.scheme, tracers=args.tracers, steps=args.steps, dt=args.dt,
                        seed=args.seed, burn_in=args.burn_in, init=args.init,
                        save=Save(bins=args.bins, q_max=args.q_max), warn=False)
    out = res.summary()
    check_finite_result("moments", out["moments"], "dt", args.dt,
                        f"a smaller step for scheme {args.scheme} at g = {params.g:g}, nu = {params.nu:g}")
    for w in res.warnings:
        print(f"langevin run: warning: {w}", file=sys.stderr)
    out["params"] = {"g": params.g, "nu": params.nu, "a": params.a}
    if getattr(args, "out", None):
        path = atomic_savez(Path(args.out) / "histograms.npz", **res.histogram_arrays())
        out["histogram_file"] = str(path)
    out["seed"] = args.seed
    out["scene"] = scene
    out["timings"] = {"kernel_seconds": res.seconds}
    return out


def _text(res: dict) -> str:
    m = res["moments"]
    lines = [f"{res['scheme']} (weak order {res['weak_order']:g}), {res['model']}",
             f"g = {res['g']:g}, nu = {res['nu']:g}, dtau = {res['dt']:g}, {res['tracers']} tracers "
             f"x {res['steps']} steps (+{res['burn_in']} burn-in)",
             f"tracer-steps/s: {res['tracer_steps_per_s']:.3g}"]
    for k in ("mean_abs_q", "mean_q2", "mean_q2_cv", "mean_qy_qz", "mean_qy2", "mean_qz2"):
        lines.append(f"  {k:<12} {m[k]: .6g} +- {m[k + '_stderr']:.2g}")
    eb = res["energy_balance"]
    lines.append(f"energy balance {eb['identity']}: residual {eb['residual']:.3g} +- "
                 f"{eb['stderr']:.2g}")
    lines.append(f"stationary: {res['stationary']} (steady state exists: "
                 f"{res['steady_state_exists']}; max drift |z| = {res['drift']['max_abs_z']:.3g})")
    for w in res["warnings"]:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


RUN_COMMAND = Command("run", "integrate a tracer ensemble and print moments with standard errors",
                      _add, _run, _text, scene_class=TracerScene, default_scene="free")


def _add_spatial(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dt", type=float, default=0.002, help="time step (physical units)")
    p.add_argument("--tracers", type=int, default=2000, help="number of tracers")
    p.add_argument("--steps", type=int, default=5000, help="steps recorded")
    p.add_argument("--burn-in", type=int, default=0, help="steps discarded first")
    p.add_argument("--seed", type=int, default=0, help="random seed")


def _run_spatial(args: argparse.Namespace) -> dict:
    scene = scene_from_args(args, SpatialTracerScene)
    res = integrate_spatial(scene, tracers=args.tracers, steps=args.steps, dt=args.dt,
                            seed=args.seed, burn_in=args.burn_in, warn=False)
    for w in res.warnings:
        print(f"langevin spatial: warning: {w}", file=sys.stderr)
    out = res.summary()
    check_finite_result("moments", out.get("moments", {}), "dt", args.dt, "a smaller step")
    out["z_bin_centers"] = res.z_bin_centers
    out["z_bin_counts"] = res.z_bin_counts
    out.update(seed=args.seed, scene=scene, timings={"kernel_seconds": res.seconds})
    return out


SPATIAL_COMMAND = Command("spatial", "tracers with positions crossing a dense/gas interface "
                          "(z-dependent friction and diffusion)", _add_spatial, _run_spatial,
                          scene_class=SpatialTracerScene)


def _add_bench(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    p.add_argument("--png", default=None,
                   help="where to write the plot (default: OUT/langevin_bench.png, or "
                        "./langevin_bench.png)")
    p.add_argument("--seed", type=int, default=0)


def _run_bench(args: argparse.Namespace) -> dict:
    png = args.png or str(Path(args.out or ".") / "langevin_bench.png")
    check_output_file("png", png)
    check_seed("seed", args.seed)
    res = run_bench(quick=args.quick, png=png, seed=args.seed)
    res["record"] = str(write_record(Path(png).with_name("langevin_bench.json"), res))
    res["seed"] = args.seed
    res["timings"] = {"bench_seconds": res["seconds"]}
    return res


BENCH_COMMAND = Command("bench", "speed against error of the schemes (table and PNG)", _add_bench,
                        _run_bench, table, out_files=("png",))


COMMANDS = [presets_command(TracerScene, SpatialTracerScene), scene_command(TracerScene),
            RUN_COMMAND, BENCH_COMMAND, SPATIAL_COMMAND]


def main(argv=None) -> int:
    """Run ``python -m langevin`` with ``argv`` (default: the process's arguments); returns the
    exit status."""
    return cli_main("langevin", "Tracer Langevin ensembles with Coulomb friction and shear.",
                    COMMANDS, argv)
