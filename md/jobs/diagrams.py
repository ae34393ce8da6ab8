"""The paper's phase diagrams as named sweeps (Fig. phasediagram, its zoom, App. A's flat walls).

Each sweep is a grid of (n*, gamma-dot*, zeta*) times seeds, run by md.jobs.sweep with the task
``settle`` (md.jobs.settle: until the pattern has held 200 t0 with steady series, cap 1000 t0),
under the paper's protocol (random placement, WCA 100 t0, boundary-driven onset) at ``N`` =
:data:`N` particles. ``python -m md.jobs.diagrams run NAME --out DIR`` runs (or resumes) one;
``collect`` copies the small per-run records (JSON) into the repository's record folder
(docs/phases/records), from which a sweep on a new machine starts (those runs are skipped);
``table1 NAME`` runs only the Table I points of the sweep (the finite-size check), into the same
records; ``table NAME`` prints a sweep's verdicts as a markdown grid and ``compare A B`` the
points where two sweeps on one grid differ (the flat walls against Lees-Edwards).

Grid: gamma-dot* = 10^-3 ... 10^0 and zeta* = 10^-2 ... 10^1 in half decades (7 x 7), which holds
every Table I point but (d) and (f); those two are added to their density's sweep as extra
points. The zoom at n* = 0.305: gamma-dot* = 10^-0.5 ... 10^-0.1 and zeta* = 10^-0.5 ... 10^0.5 in
tenths of a decade.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from md.analysis.phases import classify
from md.analysis.render import snapshot
from md.engine.driver import RunPlan
from md.engine.driver import run as run_md
from md.formats.xyz import read_xyz
from md.jobs.patterns import label_history
from md.jobs.phase_diagram import UNSETTLED, plot_phase_diagram
from md.jobs.settle import HEATING, HOLD
from md.jobs.sweep import run_sweep
from md.jobs.sweep_grid import SweepGrid, load_result, result_path
from md.scene import TABLE1, MDScene
from powdershear import ParameterError, atomic_write_json

__all__ = ["N", "CAP_T0", "SWEEPS", "Sweep", "base_scene", "grids", "run", "collect", "records",
           "diagram_points", "plot", "seed_from_records", "grid_table", "compare"]

#: particles per run (chosen for the budget: docs/phases.md)
N = 1000
#: cap of a run's sheared time, t0
CAP_T0 = 1000.0
SEEDS = (0, 1)


def _half_decades(lo: float, hi: float) -> tuple[float, ...]:
    return tuple(float(10.0**x) for x in np.arange(lo, hi + 1e-9, 0.5))


def _tenths(lo: float, hi: float) -> tuple[float, ...]:
    return tuple(float(10.0 ** round(x, 1)) for x in np.arange(lo, hi + 1e-9, 0.1))


SHEAR = _half_decades(-3, 0)
DISSIPATION = _half_decades(-2, 1)


@dataclass(frozen=True)
class Sweep:
    """One diagram: its density, boundary, main grid and extra (gamma-dot*, zeta*) points."""

    density: float
    boundary: str = "lees-edwards"
    shear_rates: tuple = SHEAR
    dissipations: tuple = DISSIPATION
    extra: tuple = ()


SWEEPS = {
    "le-0.0904": Sweep(0.0904),
    "le-0.156": Sweep(0.156, extra=((10**-1, 10**-0.75),)),          # Table I (f)
    "le-0.305": Sweep(0.305, extra=((10**-0.2, 10**0.2),)),          # Table I (d)
    "le-0.723": Sweep(0.723),
    "zoom-0.305": Sweep(0.305, shear_rates=_tenths(-0.5, -0.1), dissipations=_tenths(-0.5, 0.5)),
    "walls-0.305": Sweep(0.305, boundary="walls"),
}


def base_scene(boundary: str = "lees-edwards") -> MDScene:
    """The scene every run shares: N particles, the cap, the fastest exact list settings."""
    return MDScene().replace(N=N, steps=int(round(CAP_T0 / MDScene().dt)), boundary=boundary,
                             skin=0.5, rebuild_rule="adaptive")


def grids(name: str) -> list[SweepGrid]:
    """The product grid of a sweep and one single-point grid per extra point."""
    if name not in SWEEPS:
        raise ParameterError("sweep", name, "one of " + ", ".join(SWEEPS))
    sw = SWEEPS[name]
    base = base_scene(sw.boundary)
    out = [SweepGrid((sw.density,), sw.shear_rates, sw.dissipations, SEEDS, base)]
    out += [SweepGrid((sw.density,), (g,), (z,), SEEDS, base) for g, z in sw.extra]
    return out


def seed_from_records(name: str, out: Path, dest: Path) -> int:
    """Copy the committed records of ``dest / name`` into a sweep folder that lacks them (a new
    machine), so the sweep skips those runs; returns how many were copied."""
    n = 0
    for grid in grids(name):
        for scene, seed in grid.runs():
            src = result_path(Path(dest) / name, scene, seed)
            dst = result_path(Path(out) / name, scene, seed)
            if load_result(src, scene, seed) is not None and load_result(dst, scene, seed) is None:
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, dst)
                n += 1
    return n


def table1_grids(name: str) -> list[SweepGrid]:
    """Single-point grids of the Table I points that the sweep ``name`` holds (its density, its
    boundary Lees-Edwards), for the finite-size check against the N = 10^4 labels: run first,
    they give that check before the whole grid is done (their records are the grid's own)."""
    if name not in SWEEPS:
        raise ParameterError("sweep", name, "one of " + ", ".join(SWEEPS))
    sw = SWEEPS[name]
    if sw.boundary != "lees-edwards":
        return []
    def key(g, z):
        return round(math.log10(g), 6), round(math.log10(z), 6)

    # the grid's own (gamma-dot*, zeta*) of each point, so that a record path is the grid's
    held = {key(g, z): (g, z) for gr in grids(name) for _, g, z in gr.points()}
    base = base_scene(sw.boundary)
    out = []
    for n, g, z, _ in TABLE1.values():
        if abs(n - sw.density) < 1e-9 and key(g, z) in held:
            gg, zz = held[key(g, z)]
            out.append(SweepGrid((sw.density,), (gg,), (zz,), SEEDS, base))
    return out


def run(name: str, out: Path, workers: int = 2, dest: Path | None = None,
        only_table1: bool = False) -> dict:
    """Run (or resume) one sweep into ``out / name``; with ``dest`` the committed records there
    are taken as done first (:func:`seed_from_records`); ``only_table1``: only its Table I
    points (:func:`table1_grids`)."""
    if dest is not None:
        seed_from_records(name, out, dest)
    counts = {}
    for grid in (table1_grids(name) if only_table1 else grids(name)):
        res = run_sweep(grid, Path(out) / name, workers=workers, task="settle", show_progress=False)
        for k, v in res["counts"].items():
            counts[k] = counts.get(k, 0) + v
    return counts


def records(name: str, root: Path) -> list[dict]:
    """The complete records of a sweep under ``root / name`` (a sweep folder or a collected
    record folder, which has the same layout)."""
    out = []
    for grid in grids(name):
        for scene, seed in grid.runs():
            rec = load_result(result_path(Path(root) / name, scene, seed), scene, seed)
            if rec is not None:
                out.append(rec)
    return out


def diagram_points(recs: list[dict]) -> list[dict]:
    """Per state point: the seeds' labels and a verdict. A point with a run unsettled at its cap
    is ``unsettled:<its last label>``; else the common label of its seeds, or ``varies`` (a
    cross) when they disagree. A run that heats without bound (md.jobs.settle.HEATING, no
    steady state) counts as settled on ``heating``: every seed heating makes the point
    ``heating``, one heating beside a settled pattern makes a cross."""
    by = {}
    for r in recs:
        key = (r["point"]["density"], r["point"]["shear_rate"], r["point"]["dissipation"])
        by.setdefault(key, []).append(r)
    out = []
    for (n, g, z), rs in sorted(by.items()):
        done = [r for r in rs if r["status"] == "done"]
        labels = [r["phase"] for r in done]
        # a seed that heats without bound (HEATING) has a verdict, no steady state, as final
        # as a settled label: it takes part in the seeds' agreement like one
        unsettled = [r for r in done if not (r.get("summary") or {}).get("settled")
                     and r["phase"] != HEATING]
        if not done:
            phase = None
        elif unsettled:
            phase = UNSETTLED + unsettled[0]["phase"]
        elif len(set(labels)) == 1:
            phase = labels[0]
        else:
            phase = "varies"
        out.append({"density": n, "shear_rate": g, "dissipation": z, "phase": phase,
                    "seeds": {r["seed"]: r["phase"] for r in done},
                    "settled": {r["seed"]: bool((r.get("summary") or {}).get("settled")) for r in done},
                    "run_time_t0": {r["seed"]: (r.get("summary") or {}).get("run_time_t0") for r in done},
                    "held_t0": {r["seed"]: _held(r.get("summary") or {}) for r in done}})
    return out


def _held(summary: dict):
    """t0 the last label had held at the end of the run (None when unknown)."""
    t, since = summary.get("run_time_t0"), summary.get("since_t0")
    return None if t is None or since is None else float(t) - float(since)


def plot(name: str, root: Path, png: Path) -> list[dict]:
    """The figure of one sweep from its records under ``root``; returns the points."""
    pts = diagram_points(records(name, root))
    sw = SWEEPS[name]
    plot_phase_diagram(pts, png, title=f"{name}: N = {N}, {len(SEEDS)} seeds, {sw.boundary}\n"
                       f"settled: label held {HOLD:g} t0, steady series; cap {CAP_T0:g} t0")
    return pts


#: short names of the labels in the tables
ABBREV = {"uniform": "U", "droplet+gas": "D+g", "cylinder+gas": "C+g", "plate+gas": "P+g",
          "droplet": "D", "cylinder": "C", "plate": "P", "inverse-cylinder": "iC",
          "inverse-droplet": "iD", "unclear": "?", HEATING: "H"}


def _cell(p: dict) -> str:
    """One point: its label when every seed settled on it; ``x`` and the seeds' labels when
    settled seeds disagree; the seeds' labels with ``~`` for a seed unsettled at the cap."""
    if p["phase"] is None:
        return ""
    seeds = sorted(p["seeds"])

    def lab(k):
        name = ABBREV.get(p["seeds"][k], p["seeds"][k])
        if p["settled"][k] or p["seeds"][k] == HEATING:
            return name
        held = (p.get("held_t0") or {}).get(k)
        # an unsettled pattern label with the t0 it had held by the cap (an unclear one holds nothing)
        return "~" + name + (f" {held:.0f}" if held is not None and name != "?" else "")

    labs = [lab(k) for k in seeds]
    if p["phase"] == HEATING:
        return ABBREV[HEATING]
    if p["phase"] == "varies":
        return "x " + "/".join(labs)
    if not p["phase"].startswith(UNSETTLED):
        return f"**{ABBREV.get(p['phase'], p['phase'])}**"
    return "/".join(labs)


def _log(v: float) -> str:
    return f"{math.log10(v):.2g}"


def grid_table(name: str, root: Path) -> str:
    """A sweep's verdicts (:func:`diagram_points`) as a markdown grid, gamma-dot* down and zeta*
    across (log10), with the counts of each verdict; points off the grid listed below."""
    pts = diagram_points(records(name, root))
    sw = SWEEPS[name]
    at = {(round(math.log10(p["shear_rate"]), 6), round(math.log10(p["dissipation"]), 6)): p for p in pts}
    gs = [round(math.log10(g), 6) for g in sw.shear_rates]
    zs = [round(math.log10(z), 6) for z in sw.dissipations]
    lines = ["| log10 gamma-dot* \\ log10 zeta* | " + " | ".join(f"{z:g}" for z in zs) + " |",
             "|---" * (len(zs) + 1) + "|"]
    for g in gs:
        lines.append(f"| {g:g} | " + " | ".join(_cell(at[(g, z)]) if (g, z) in at else "" for z in zs) + " |")
    extra = [p for k, p in at.items() if k[0] not in gs or k[1] not in zs]
    for p in extra:
        lines.append(f"\nextra point ({_log(p['shear_rate'])}, {_log(p['dissipation'])}): {_cell(p)}")
    n_heat = sum(p["phase"] == HEATING for p in pts)
    n_set = sum(p["phase"] is not None and not p["phase"].startswith(UNSETTLED)
                and p["phase"] not in ("varies", HEATING) for p in pts)
    n_var = sum(p["phase"] == "varies" for p in pts)
    n_uns = sum(p["phase"] is not None and p["phase"].startswith(UNSETTLED) for p in pts)
    total = sum(len(g.runs()) for g in grids(name)) // len(SEEDS)
    lines.append(f"\n{len(pts)} of {total} points with records: {n_set} settled on one label, "
                 f"{n_var} crosses (settled seeds disagree), {n_uns} with a seed unsettled at the cap"
                 + (f", {n_heat} without a steady state (H)" if n_heat else "") + ". "
                 "**X**: settled, every seed; ~X h: that seed unsettled at the cap, its last label held "
                 "h t0; H: heats without bound (blew up on every rung of the time-step ladder); "
                 "x: a cross. " +
                 ", ".join(f"{v} {k}" for k, v in ABBREV.items()) + ".")
    return "\n".join(lines)


def compare(a: str, b: str, root: Path) -> dict:
    """Points of sweeps ``a`` and ``b`` with the same (gamma-dot*, zeta*): how many carry the same
    verdict, how many differ with both settled, and how many cannot be compared (a seed unsettled
    or a run missing in either); the differing points listed."""
    pa = {(p["shear_rate"], p["dissipation"]): p for p in diagram_points(records(a, root))}
    pb = {(p["shear_rate"], p["dissipation"]): p for p in diagram_points(records(b, root))}
    same, differ, open_ = [], [], []
    for k in sorted(set(pa) & set(pb)):
        va, vb = pa[k]["phase"], pb[k]["phase"]
        settled = all(v is not None and not v.startswith(UNSETTLED) for v in (va, vb))
        row = {"shear_rate": k[0], "dissipation": k[1], a: _cell(pa[k]), b: _cell(pb[k])}
        (same if settled and va == vb else differ if settled else open_).append(row)
    return {"same": len(same), "differ": differ, "not_comparable": len(open_),
            "open": open_, "compared": len(same) + len(differ)}


def collect(name: str, out: Path, dest: Path) -> int:
    """Copy the finished records (status ``done``) of ``out / name`` to ``dest / name`` (same
    layout, JSON only); returns how many were copied or updated. A failed run is not a result:
    its record stays in ``out`` and the next ``run`` retries it."""
    n = 0
    for grid in grids(name):
        for scene, seed in grid.runs():
            src = result_path(Path(out) / name, scene, seed)
            rec = load_result(src, scene, seed)
            if rec is None or rec.get("status") != "done":
                continue
            dst = result_path(Path(dest) / name, scene, seed)
            if dst.exists() and dst.read_bytes() == src.read_bytes():
                continue
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
            n += 1
    atomic_write_json(Path(dest) / name / "sweep.json",
                      {"sweep": name, "density": SWEEPS[name].density,
                       "boundary": SWEEPS[name].boundary, "N": N, "cap_t0": CAP_T0,
                       "seeds": list(SEEDS), "task": "settle"})
    return n


#: Fig. dependence: the point, the snapshot times (t0 after the onset) and the run length
DEPENDENCE = {"density": 0.0904, "shear_rate": 10**-1, "dissipation": 10**0.5,
              "snapshots": (0.0, 50.0, 100.0, 550.0), "time": 550.0, "N": 10000, "every": 10.0}


def dependence_run(out: Path, N: int | None = None, seed: int = 0, threads: int | None = None) -> dict:
    """Fig. dependence: the paper's protocol at (0.0904, 10^-1, 10^0.5) for 550 t0, a frame
    classified every 10 t0 (the label history) and written to the trajectory, and snapshots at
    t* = 0, 50, 100, 550 (md.analysis.render). Resumable; returns the record (also
    ``out / dependence.json``)."""
    d = DEPENDENCE
    N = d["N"] if N is None else N
    sc = MDScene().replace(N=N, density=d["density"], shear_rate=d["shear_rate"],
                           dissipation=d["dissipation"], skin=0.5, rebuild_rule="adaptive",
                           steps=int(round(d["time"] / MDScene().dt)))
    every = int(round(d["every"] / sc.dt))
    out = Path(out)

    def on_segment(frame):
        r = classify(frame, variants=False)
        return {"label": r.label, "gas_density": r.details.get("gas_density")}

    plan = RunPlan(sc, seed, out=out, resume=True, mismatch="restart", segment_every=every,
                   checkpoint_segments=True, trajectory_every=every, thermo_every=every,
                   on_segment=on_segment, threads=threads, log_header={"job": "dependence"})
    done = run_md(plan)
    times = [r["time"] for r in done.records]
    labels = [r["label"] for r in done.records]
    frames = {round(f.time, 6): f for f in read_xyz(plan.trajectory_path, shear_rate=sc.shear_rate)}
    snaps = {}
    for t in d["snapshots"]:
        f = frames.get(round(t, 6))
        if f is not None:
            lab = classify(f).label
            snaps[f"{t:g}"] = {"file": snapshot(f, out / f"dependence_t{t:g}.png",
                                                title=f"t* = {t:g}: {lab}").name, "label": lab}
    rec = {"scene": sc.to_dict(), "seed": seed, "times": times, "labels": labels,
           "gas_density": [r.get("gas_density") for r in done.records],
           "history": label_history(times, labels), "snapshots": snaps,
           "wall_seconds": done.wall_seconds, "atom_steps_per_s": done.summary.get("atom_steps_per_s")}
    atomic_write_json(out / "dependence.json", rec)
    return rec


def _main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m md.jobs.diagrams", description=__doc__.split("\n")[0])
    p.add_argument("action", choices=("run", "table1", "collect", "list", "plot", "table", "compare",
                                      "dependence"),
                   help="table1: run only the Table I points of the named sweeps (the finite-size "
                   "check), into the same records as run")
    p.add_argument("names", nargs="*", help="sweeps (default: all): " + ", ".join(SWEEPS))
    p.add_argument("--out", default="sweeps", help="folder of the sweeps' run files")
    p.add_argument("--dest", default="docs/phases/records", help="record folder (collect)")
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args(argv)
    names = a.names or list(SWEEPS)
    if a.action == "dependence":
        rec = dependence_run(Path(a.out) / "dependence")
        print(json.dumps(rec["history"]))
        return 0
    try:
        if a.action == "compare":
            if len(a.names) != 2:
                raise ParameterError("names", " ".join(a.names), "two sweeps to compare")
            r = compare(a.names[0], a.names[1], Path(a.dest))
            print(f"{r['compared']} points compared: {r['same']} the same, {len(r['differ'])} differ; "
                  f"{r['not_comparable']} not comparable (a seed unsettled or a run missing)")
            for d in r["differ"]:
                print(f"  ({_log(d['shear_rate'])}, {_log(d['dissipation'])}): " +
                      ", ".join(f"{n} {d[n]}" for n in a.names))
            return 0
        for name in names:
            if a.action in ("run", "table1"):
                print(name, json.dumps(run(name, Path(a.out), a.workers, Path(a.dest),
                                           only_table1=a.action == "table1")), flush=True)
            elif a.action == "plot":
                pts = plot(name, Path(a.dest), Path(a.dest) / name / "diagram.png")
                print(name, len(pts), "points drawn")
            elif a.action == "table":
                print(f"{name}\n\n{grid_table(name, Path(a.dest))}\n")
            elif a.action == "collect":
                print(name, collect(name, Path(a.out), Path(a.dest)), "records copied")
            else:
                print(name, sum(len(g.runs()) for g in grids(name)), "runs")
    except ParameterError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(_main())
