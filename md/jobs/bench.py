"""``python -m md bench``: our MD against LAMMPS on the interface scene, and time per step vs N.

Side by side in one process and one run (the machine is shared, so only ratios measured
together mean something): one start state is made by our set-up (random placement, overlap
removal, WCA equilibration, the switch to LJ + dashpot with the imposed profile); our engine
runs the ``steps`` sheared steps from it at each skin tried, and LAMMPS (``md.formats.lammps.
lammps_bench``, 2 OpenMP threads, its own skins) runs the same steps from the same frame.
With ``repeats`` > 1 the two codes alternate and medians are reported. Then the time per step
of our engine against N (``sizes``) is measured and plotted (PNG, Agg backend).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from pathlib import Path

import numpy as np

from md.engine import Simulation
from md.scene import MDScene
from powdershear import ParameterError, atomic_write_json

__all__ = ["run_bench", "time_ours"]


def _start(scene: MDScene, seed: int, equilibration_time: float) -> Simulation:
    sim = Simulation(dataclasses.replace(scene, equilibration_time=equilibration_time), seed)
    sim.equilibrate()
    return sim


def time_ours(start: Simulation, steps: int, skin: float | None = None) -> dict:
    """Run ``steps`` sheared steps from a copy of ``start`` (optionally with another skin)."""
    sim = copy.deepcopy(start)
    if skin is not None and skin != sim.scene.skin:
        sim.scene = dataclasses.replace(sim.scene, skin=float(skin))
        sim._configure("shear")  # a new list of radius r_c + skin; the state is unchanged
    sim.rebuilds = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    sim.run(steps)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {"code": "ours", "skin": sim.scene.skin, "N": sim.N, "steps": steps,
            "seconds": wall, "cpu_seconds": cpu, "atom_steps_per_s": sim.N * steps / wall,
            "neighbor_builds": sim.rebuilds, "steps_per_build": steps / max(sim.rebuilds, 1),
            "threads": sim.threads,
            "energy_budget_residual": sim.energy_budget()["relative_residual"]}


def run_bench(scene: MDScene, steps: int = 2000, sizes=(1000, 3000, 10000, 30000, 100000),
              size_steps: int = 200, equilibration_time: float = 5.0, skins=(0.4, 0.5, 0.7),
              lammps: bool = True, seed: int = 0, out=None, repeats: int = 1) -> dict:
    """The benchmark; returns the result dict (with a text ``table``) and writes bench.png."""
    t_all = time.perf_counter()
    start = _start(scene, seed, equilibration_time)
    frame = start.frame()
    have_lammps = False
    lammps_error = None
    if lammps:
        try:
            from md.formats.lammps import lammps_available, lammps_bench

            have_lammps = bool(lammps_available())
        except ImportError as e:
            lammps_error = str(e)
    ours_rows, lammps_rows = [], []
    for _ in range(max(1, repeats)):
        # our skins, then LAMMPS, alternating per repeat
        ours_rows.append([time_ours(start, steps, s) for s in skins])
        if have_lammps:
            try:
                try:
                    row = lammps_bench(scene, steps=steps, threads=2, seed=seed, frame=frame)
                    row["start"] = "our start frame"
                except ParameterError as e:
                    # md.formats.lammps refuses the frame (its exact-start fixed point not converging
                    # to 1e-15 at N = 10^4): the same frame without the exact start, which
                    # changes the first step only and not the speed
                    row = _lammps_plain_start(scene, frame, steps, seed)
                    row["start"] = f"our start frame, exact_start=False ({e})"
                lammps_rows.append(row)
            except Exception as e:  # LAMMPS failing must not hide our numbers
                lammps_error = f"{type(e).__name__}: {e}"
                have_lammps = False
    # best skin of ours by median over repeats
    by_skin = {}
    for rep in ours_rows:
        for r in rep:
            by_skin.setdefault(r["skin"], []).append(r)
    med = {s: float(np.median([r["atom_steps_per_s"] for r in rs])) for s, rs in by_skin.items()}
    best_skin = max(med, key=med.get)
    ours_best = dict(by_skin[best_skin][0], atom_steps_per_s=med[best_skin],
                     repeats=len(by_skin[best_skin]))
    res = {"scene": scene, "seed": seed, "N": scene.N, "steps": steps,
           "equilibration_time": equilibration_time, "ours": ours_best,
           "ours_by_skin": [dict(skin=s, atom_steps_per_s=v,
                                 steps_per_build=by_skin[s][0]["steps_per_build"])
                            for s, v in med.items()]}
    if lammps_rows:
        lm = float(np.median([r["atom_steps_per_s"] for r in lammps_rows]))
        res["lammps"] = dict(lammps_rows[0], atom_steps_per_s=lm, repeats=len(lammps_rows))
        res["ratio"] = ours_best["atom_steps_per_s"] / lm
    else:
        res["lammps"] = None
        res["ratio"] = None
        res["lammps_note"] = (lammps_error if lammps_error else
                              "lammps skipped (--no-lammps)" if not lammps else
                              "lammps not installed (pip install lammps mpich)")
    # time per step against N
    curve = []
    for n in sizes:
        sc = dataclasses.replace(scene, N=int(n), skin=best_skin)
        st = _start(sc, seed, min(equilibration_time, 1.0))
        r = time_ours(st, size_steps)
        curve.append({"N": int(n), "seconds_per_step": r["seconds"] / size_steps,
                      "atom_steps_per_s": r["atom_steps_per_s"], "threads": r["threads"],
                      "steps_per_build": r["steps_per_build"]})
    res["size_curve"] = curve
    res["table"] = _table(res)
    if out is not None:
        outdir = Path(out)
        res["plot"] = str(_plot(res, outdir / "bench.png"))
        atomic_write_json(outdir / "bench.json", {k: v for k, v in res.items() if k != "table"})
    res["timings"] = {"bench_seconds": time.perf_counter() - t_all}
    return res


def _lammps_plain_start(scene, frame, steps, seed, skins=(0.5, 0.8, 1.0, 1.3)) -> dict:
    """md.formats.lammps.lammps_bench's skin scan with ``run_lammps(..., exact_start=False)``."""
    from md.formats.lammps import run_lammps

    rows = []
    for s in skins:
        r = run_lammps(scene, frame, steps=steps, threads=2, seed=seed,
                       thermo_every=max(steps, 1), skin=s, exact_start=False)
        rows.append(dict(skin=s, atom_steps_per_s=r.atom_steps_per_s, seconds=r.loop_seconds,
                         neighbor_builds=r.neighbor_builds, dangerous_builds=r.dangerous_builds,
                         steps_per_build=steps / max(r.neighbor_builds, 1)))
    safe = [r for r in rows if r["dangerous_builds"] == 0] or rows
    best = max(safe, key=lambda r: r["atom_steps_per_s"])
    return dict(best, N=frame.N, steps=steps, threads=2, rows=rows, code="lammps")


def _table(res: dict) -> str:
    o = res["ours"]
    lines = [f"interface scene, N = {res['N']}, {res['steps']} steps after shear onset, "
             f"dt = {res['scene'].dt:g}",
             f"{'code':<8} {'skin':>5} {'atom-steps/s':>14} {'steps/build':>12}",
             f"{'ours':<8} {o['skin']:>5.2f} {o['atom_steps_per_s']:>14.4g} "
             f"{o['steps_per_build']:>12.3g}   ({o['threads']} threads)"]
    lm = res.get("lammps")
    if lm:
        lines.append(f"{'lammps':<8} {lm['skin']:>5.2f} {lm['atom_steps_per_s']:>14.4g} "
                     f"{lm['steps_per_build']:>12.3g}   (2 OpenMP threads)")
        lines.append(f"ratio ours / lammps = {res['ratio']:.3g}   (LAMMPS from "
                     f"{lm.get('start', '?').split(' (')[0]})")
    else:
        lines.append(f"lammps: {res.get('lammps_note')}")
    lines.append("our skins: " + ", ".join(f"{r['skin']:g}: {r['atom_steps_per_s']:.3g}"
                                          for r in res["ours_by_skin"]))
    lines.append(f"{'N':>8} {'s/step':>10} {'atom-steps/s':>14}")
    for c in res["size_curve"]:
        lines.append(f"{c['N']:>8} {c['seconds_per_step']:>10.3g} {c['atom_steps_per_s']:>14.4g}")
    return "\n".join(lines)


def _plot(res: dict, path: Path) -> Path:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from powdershear import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(5.5, 4))
    n = np.array([c["N"] for c in res["size_curve"]])
    t = np.array([c["seconds_per_step"] for c in res["size_curve"]])
    ax.loglog(n, t, "o-", label="ours")
    if len(n):
        ax.loglog(n, t[0] * n / n[0], ":", color="gray", label="O(N)")
    lm = res.get("lammps")
    if lm:
        ax.loglog([res["N"]], [res["N"] / lm["atom_steps_per_s"]], "s", color="C3",
                  label="LAMMPS, 2 OpenMP threads")
        ax.loglog([res["N"]], [res["N"] / res["ours"]["atom_steps_per_s"]], "*", color="C0",
                  ms=10, label=f"ours, side by side (ratio {res['ratio']:.2g})")
    ax.set_xlabel("N")
    ax.set_ylabel("wall seconds per step")
    ax.set_title("interface scene (n* = 0.305)")
    ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
