"""``python -m md export-lammps``: write a LAMMPS input deck for a scene (see :mod:`md.formats.lammps`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from md.scene import MDScene
from powdershear import Command, ParameterError, check_int, check_real, check_seed, scene_from_args

__all__ = ["EXPORT_LAMMPS"]


def _add(p: argparse.ArgumentParser) -> None:
    p.add_argument("--N", type=int, default=None, help="number of particles (default: the scene's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the placement and velocities")
    p.add_argument("--steps", type=int, default=None,
                   help="sheared steps of the deck's run (default: the scene's)")
    p.add_argument("--start", choices=("lammps", "engine"), default="lammps",
                   help="lammps: the deck places the particles and equilibrates itself (default); "
                   "engine: our set-up (placement, WCA equilibration) runs now and its final "
                   "frame becomes the deck's data file start.data")
    p.add_argument("--from", dest="from_file", metavar="TRAJECTORY", default=None,
                   help="start from the last frame of this trajectory (.xyz, .dump/.lammpstrj, "
                   ".gsd) instead")
    p.add_argument("--thermo-every", type=int, default=100, help="thermo output interval (steps)")
    p.add_argument("--dump-every", type=int, default=0,
                   help="also dump id type x y z vx vy vz to traj.lammpstrj every K steps (0: no)")
    p.add_argument("--skin", type=float, default=1.0,
                   help="neighbour skin for LAMMPS (default 1.0, near LAMMPS's fastest on the "
                   "interface scene, see docs/lammps.md; the scene's skin is our engine's)")


def _run(args: argparse.Namespace) -> dict:
    from md.formats.lammps_input import write_lammps_deck

    if not args.out:
        raise ParameterError("out", None, "a folder for deck.in (--out DIR)")
    scene = scene_from_args(args, MDScene, N=args.N, steps=args.steps)
    seed = check_seed("seed", args.seed)
    check_int("thermo-every", args.thermo_every, 1, 10**9)
    check_int("dump-every", args.dump_every, 0, 10**9)
    check_real("skin", args.skin, 0.0, 5.0, lo_open=True)
    frame = None
    source = "deck (create_atoms random + WCA equilibration in LAMMPS)"
    if args.from_file is not None:
        from md.formats.trajectory import iter_trajectory

        for f in iter_trajectory(args.from_file, shear_rate=scene.shear_rate):
            frame = f
        if frame is None:
            raise ParameterError("from", args.from_file, "a trajectory with at least one frame")
        if frame.N != scene.N:
            raise ParameterError("N", scene.N, f"the trajectory's N = {frame.N}",
                                 f"from {args.from_file}")
        if abs(frame.box_length / scene.box_length - 1.0) > 1e-9:
            raise ParameterError("density", scene.density,
                                 f"the trajectory's density {frame.N / frame.box_length**3:.6g}",
                                 f"from {args.from_file}")
        source = f"last frame of {args.from_file} (step {frame.step})"
    elif args.start == "engine":
        from md.engine import Simulation

        sim = Simulation(scene, seed).equilibrate()
        frame = sim.frame()
        source = "our set-up (md.engine.Simulation.equilibrate)"
    paths = write_lammps_deck(scene, seed, Path(args.out) / "deck.in", frame=frame,
                              thermo_every=args.thermo_every, dump_every=args.dump_every,
                              skin=args.skin)
    res = {"deck": str(paths["deck"]), "start": source,
           "run": f"cd {Path(args.out)} && lmp -in deck.in   (OpenMP: lmp -sf omp -pk omp 2 "
                  "-in deck.in; MPI: mpirun -np 4 lmp -in deck.in)",
           "scene": scene, "seed": seed}
    if "data" in paths:
        res["data"] = str(paths["data"])
    return res


EXPORT_LAMMPS = Command(
    "export-lammps",
    "write a LAMMPS input deck (lj/cut + dpd/ext/tstat dashpot, fix deform yz erate remap v, "
    "fix nve) reproducing the scene",
    _add, _run, scene_class=MDScene)
