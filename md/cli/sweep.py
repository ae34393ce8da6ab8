"""``python -m md sweep``: a resumable phase-diagram sweep on Dask (see :mod:`md.jobs.sweep`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from md.jobs.sweep_grid import SweepGrid, parse_axis
from md.scene import MDScene
from powdershear import Command, ParameterError, check_int, check_real, check_seed, scene_from_args

__all__ = ["SWEEP"]


def _add(p: argparse.ArgumentParser) -> None:
    p.add_argument("--density", default=None, metavar="LIST",
                   help="n* values, comma separated (default: the scene's)")
    p.add_argument("--shear-rate", default=None, metavar="LIST|START:STOP:COUNT",
                   help="gamma-dot* values, comma separated, or COUNT values evenly spaced in "
                   "log10 from 10^START to 10^STOP (write --shear-rate=-2:0:5 for negative START)")
    p.add_argument("--dissipation", default=None, metavar="LIST|START:STOP:COUNT",
                   help="zeta* values, as --shear-rate")
    p.add_argument("--seeds", type=int, default=1, metavar="K",
                   help="initial-velocity seeds per point: FIRST..FIRST+K-1 (default 1)")
    p.add_argument("--first-seed", type=int, default=0, metavar="FIRST", help="default 0")
    p.add_argument("--N", type=int, default=None, help="particles per run (default: the scene's)")
    p.add_argument("--steps", type=int, default=None, help="sheared steps per run (default: the scene's)")
    p.add_argument("--scheduler", default="local", metavar="local|threads|synchronous|ADDRESS",
                   help="local: a LocalCluster of --workers processes (default); threads: in this "
                   "process; synchronous: no Dask, for debugging; or a scheduler address "
                   "(tcp://host:port) or scheduler file (*.json)")
    p.add_argument("--workers", type=int, default=2, metavar="K",
                   help="workers of the local cluster (default 2)")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="SECONDS",
                   help="time to reach a scheduler given by address (default 30)")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="K",
                   help="checkpoint each MD run every K sheared steps; a run killed mid-way then "
                   "continues from its last checkpoint when the sweep is repeated; a multiple of 100 "
                   "(default 0: off)")
    p.add_argument("--export-lammps", action="store_true",
                   help="run nothing: write a LAMMPS deck for every run not yet done, at "
                   "DIR/runs/<point>/seed<k>/lammps/deck.in, listed in DIR/lammps_decks.txt")
    p.add_argument("--from-lammps", action="store_true",
                   help="record the runs from the final frames of the LAMMPS runs of exported "
                   "decks instead of running our engine")
    p.add_argument("--no-figure", action="store_true", help="do not draw DIR/phase_diagram.png")
    p.add_argument("--task", default="md", help=argparse.SUPPRESS)


def _run(args: argparse.Namespace) -> dict:
    from md.jobs.sweep import check_checkpoint_every, export_lammps, run_sweep

    if not args.out:
        raise ParameterError("out", None, "a folder for the sweep's results (--out DIR)")
    base = scene_from_args(args, MDScene, N=args.N, steps=args.steps)
    seeds = check_int("seeds", args.seeds, 1, 10**6)
    first = check_seed("first-seed", args.first_seed)
    check_seed("first-seed + seeds - 1", first + seeds - 1)
    check_int("workers", args.workers, 1, 1024)
    check_real("connect-timeout", args.connect_timeout, 0.0, 86400.0, lo_open=True)
    grid = SweepGrid(
        densities=parse_axis("density", args.density if args.density is not None else base.density,
                             log_range=False, lo=0.0, hi=1.2, lo_open=True),
        shear_rates=parse_axis("shear-rate", args.shear_rate if args.shear_rate is not None
                               else base.shear_rate, hi=10.0),
        dissipations=parse_axis("dissipation", args.dissipation if args.dissipation is not None
                                else base.dissipation, hi=100.0),
        seeds=tuple(range(first, first + seeds)), base=base)
    total = len(grid.densities) * len(grid.shear_rates) * len(grid.dissipations) * seeds
    if total > 10**6:
        raise ParameterError("seeds", seeds, "a grid of at most 10^6 runs", f"{total} runs")
    if args.export_lammps:
        decks = export_lammps(grid, args.out)
        listing = Path(args.out).resolve() / "lammps_decks.txt"
        return {"decks": decks, "count": len(decks), "list": str(listing), "scene": base,
                "seeds": list(grid.seeds)}
    task = args.task
    if args.from_lammps:
        if task != "md":
            raise ParameterError("from-lammps", True, "not together with another task")
        task = "lammps"
    every = check_checkpoint_every(args.checkpoint_every)
    res = run_sweep(grid, args.out, scheduler=args.scheduler, workers=args.workers, task=task,
                    connect_timeout=args.connect_timeout,
                    task_options={"checkpoint_every": every} if every else None)
    if not args.no_figure:
        from md.jobs.phase_diagram import plot_phase_diagram

        png = Path(args.out) / "phase_diagram.png"
        c = res["counts"]
        plot_phase_diagram(res["points"], png, title=f"{c['total']} runs: {c['done'] + c['skipped']}"
                           f" done, {c['failed']} failed; N={base.N}, steps={base.steps}")
        res["figure"] = str(png)
    res["scene"] = base
    res["seeds"] = list(grid.seeds)
    res["task"] = task
    for e in res["runs"]:
        for w in e.get("warnings", []):
            print(f"md sweep: warning: {e['path']}: {w}", file=sys.stderr)
    c = res["counts"]
    if c["failed"]:  # the records and the figure are written; the exit status says it failed
        first = next(e for e in res["runs"] if e["status"] == "failed")
        res["exit_status"] = 2
        res["failure"] = (f"{c['failed']} of {c['total']} runs failed (first: {first['path']}: "
                          f"{first['message']})")
    return res


def _text(res: dict) -> str:
    if "decks" in res:
        return (f"{res['count']} LAMMPS decks written, listed in {res['list']}; run each from "
                "its folder (lmp -in deck.in), then repeat this command with --from-lammps")
    c = res["counts"]
    lines = [f"{c['total']} runs: {c['done']} done now, {c['skipped']} skipped (done before), "
             f"{c['failed']} failed", f"{'n*':>8} {'gamma-dot*':>11} {'zeta*':>9}  phase (per seed)"]
    for p in res["points"]:
        lines.append(f"{p['density']:8.4g} {p['shear_rate']:11.4g} {p['dissipation']:9.4g}  "
                     f"{p['phase']}  {p['phases']}")
    for e in res["runs"]:
        if e["status"] == "failed":
            lines.append(f"failed: {e['path']}: {e['message']}")
    if "figure" in res:
        lines.append(f"figure: {res['figure']}")
    return "\n".join(lines)


SWEEP = Command("sweep", "a resumable sweep of MD runs over (n*, gamma-dot*, zeta*) and seeds on "
                "Dask, with the phase-diagram figure", _add, _run, _text, scene_class=MDScene)
