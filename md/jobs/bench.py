"""``python -m md bench``: our MD against LAMMPS on the interface scene in two states, and time
per step vs N.

Side by side in one process and one run (the machine is shared, so only ratios measured
together mean something), in each of two states of the interface scene (Table I (d)):

* ``onset``: our set-up (random placement, overlap removal, WCA equilibration, the switch to LJ +
  dashpot with the paper's boundary-driven start) and the ``steps`` sheared steps after it;
* ``plate+gas``: the same start run for ``plate_time`` (150 t0 by default) until the plate+gas
  pattern has formed, then ``steps`` timed steps. The formed state is cached as a checkpoint in
  the output folder (``plate-gas-N<N>-seed<seed>-t<time>.npz``) so that repeats do not redo it.

In each state our engine runs at each skin tried with each rebuild rule (``rules``: the affine
baseline, the streaming-profile rule and the adaptive skins, md/core/neighbors.py), and LAMMPS
(``md.formats.lammps.lammps_bench``, 2 OpenMP threads, its own skins) runs the same steps from the same frame
(positions and velocities through its data file). Every engine is reported at its fastest skin,
with its list builds per step beside the speed. With ``repeats`` > 1 the codes alternate and
medians are reported. Then the time per step of our engine against N (``sizes``, the onset
state) is measured and plotted (PNG, Agg backend).

The result is also a record (bench.json in the output folder, atomic write), and the table ends
with this run's rows beside those of a recorded run: by default the committed record
``docs/benchmarks/md.json`` of the source tree (:data:`RECORD`), the baseline of the last release.
Speeds from two runs are only comparable on the same machine and load; the LAMMPS column of each
record says how loaded the machine was.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from md.core import _kernels as K
from md.core.neighbors import REBUILD_RULES, NeighborList
from md.engine.driver import RunFiles, RunPlan, run
from md.engine.simulation import Simulation
from md.formats.lammps import lammps_available, lammps_bench, run_lammps
from md.jobs._bench_classifier import bench_classifier, table
from md.scene import MDScene
from powdershear import ParameterError, atomic_write_bytes, atomic_write_json, check_choice

__all__ = ["run_bench", "time_ours", "plate_gas_state", "STATES", "RECORD", "load_record",
           "compare"]

#: the committed record of the last release's bench run (the baseline a new run is printed beside)
RECORD = Path(__file__).resolve().parents[2] / "docs" / "benchmarks" / "md.json"

#: the bench's states: right after the shear onset, and the plate+gas pattern formed from a
#: random start
STATES = ("onset", "plate+gas")


def _start(scene: MDScene, seed: int, equilibration_time: float) -> Simulation:
    sim = Simulation(dataclasses.replace(scene, equilibration_time=equilibration_time), seed)
    sim.equilibrate()
    return sim


def plate_gas_state(scene: MDScene, seed: int, equilibration_time: float, time_units: float,
                    cache_dir=None, progress=False) -> Simulation:
    """The bench's plate+gas state: the bench's start, then ``time_units`` t0 of shear (the
    boundary-driven start forms plate+gas at the interface point by t ~ 10 at N = 10^4), run
    through the run driver. With ``cache_dir`` the driver keeps the state there as a checkpoint
    (``plate-gas-N<N>-seed<seed>-t<time>.ckpt.npz``) and a rerun resumes or reuses it; the skin
    and the rebuild rule do not matter for the state and are fixed for it."""

    sc = dataclasses.replace(scene, equilibration_time=equilibration_time, skin=0.5,
                             rebuild_rule="affine")
    steps = int(round(time_units / sc.dt))
    files = RunFiles(checkpoint=f"plate-gas-N{sc.N}-seed{seed}-t{time_units:g}.ckpt.npz",
                     thermo=False, trajectory=None, log=None, final=None, summary=None)
    plan = RunPlan(sc, seed, steps=steps, out=None if cache_dir is None else Path(cache_dir),
                   resume=True, mismatch="restart", checkpoint_every=max(steps // 10, 1),
                   files=files)
    sim = run(plan, progress=progress).sim
    return sim.set_neighbor_list(scene.skin, scene.rebuild_rule)  # the scene's own list


def time_ours(start: Simulation, steps: int, skin: float | None = None,
              rule: str | None = None) -> dict:
    """Run ``steps`` sheared steps from a copy of ``start`` (optionally with another skin or
    rebuild rule; the state is unchanged, only the list is built anew)."""
    sim = copy.deepcopy(start)
    if (skin is not None and skin != sim.scene.skin) or (rule is not None
                                                          and rule != sim.scene.rebuild_rule):
        sim.set_neighbor_list(skin, rule)
    sim.rebuilds = 0
    builds = [0, 0.0]  # list builds timed inside the run: count, seconds
    build = sim.nlist.build

    def timed_build(*a, **k):
        t = time.perf_counter()
        try:
            return build(*a, **k)
        finally:
            builds[0] += 1
            builds[1] += time.perf_counter() - t

    sim.nlist.build = timed_build
    t0 = time.perf_counter()
    c0 = time.process_time()
    sim.run(steps)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {"code": "ours", "rule": sim.scene.rebuild_rule, "skin": sim.scene.skin, "N": sim.N,
            "steps": steps, "seconds": wall, "cpu_seconds": cpu,
            "build_seconds": builds[1], "seconds_per_build": builds[1] / max(builds[0], 1),
            "atom_steps_per_s": sim.N * steps / wall,
            "neighbor_builds": sim.rebuilds, "steps_per_build": steps / max(sim.rebuilds, 1),
            "builds_per_step": sim.rebuilds / steps, "pairs": sim.nlist.pairs,
            "threads": sim.threads,
            "energy_budget_residual": sim.energy_budget()["relative_residual"]}


def list_build_baseline(start: Simulation, repeats: int = 3) -> dict:
    """One list build of the engine against the naive baseline, the O(N^2) loop over all pairs
    with the same acceptance test, on the frame of ``start`` at its skin: the best of
    ``repeats`` wall times of each, and whether both list the same pairs.

    Parameters
    ----------
    start : Simulation
        A sheared state (its positions are copied, not changed).
    repeats : int
        Builds timed of each; the fastest counts.

    Returns
    -------
    dict
        ``seconds``, ``naive_seconds``, ``speedup``, ``same_pairs``, ``pairs``, ``method``,
        ``skin``, ``N``.
    """
    box, sc = start.box, start.scene
    nl = NeighborList(start.N, start.rc, sc.skin, density=max(sc.density, 0.9))
    best, pos = np.inf, None
    for _ in range(max(1, repeats)):
        pos = start.pos.copy()
        t = time.perf_counter()
        nl.build(pos, box)
        best = min(best, time.perf_counter() - t)
    nl_all = np.zeros((start.N, nl.capacity), np.int32)
    cnt = np.zeros(start.N, np.int64)
    naive = np.inf
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        longest = K.build_all_pairs(pos, box.L, box.offset, box.mode, nl.cutoff, nl.sk, nl_all,
                                    cnt)
        naive = min(naive, time.perf_counter() - t)
    same = longest <= nl.capacity
    if same:  # both lists hold i < j in the sorted order: compare them as sorted pair codes
        naive_rows = np.repeat(np.arange(start.N), cnt)
        naive_cols = np.concatenate([nl_all[i, :c] for i, c in enumerate(cnt)])
        mine = nl.pair_array()
        same = np.array_equal(np.sort(mine[:, 0] * start.N + mine[:, 1]),
                              np.sort(naive_rows * start.N + naive_cols))
    return {"method": nl.method, "skin": sc.skin, "N": start.N, "pairs": nl.pairs,
            "seconds": best, "naive_seconds": naive, "speedup": naive / best,
            "same_pairs": bool(same)}


def _lammps_row(scene, frame, steps, seed, skins):
    try:
        row = lammps_bench(scene, steps=steps, threads=2, seed=seed, frame=frame, skin=skins)
        row["start"] = "our start frame"
    except ParameterError as e:
        # md.formats.lammps refuses the frame (its exact-start fixed point not converging to 1e-15 at
        # N = 10^4): the same frame without the exact start, which changes the first step only
        # and not the speed
        row = _lammps_plain_start(scene, frame, steps, seed, skins)
        row["start"] = f"our start frame, exact_start=False ({e})"
    row["builds_per_step"] = row["neighbor_builds"] / steps
    return row


def _best(rows: list[dict]) -> dict:
    """The fastest skin by median over repeats, with the medians of its speed and builds."""
    by_skin = {}
    for r in rows:
        by_skin.setdefault(r["skin"], []).append(r)
    med = {s: float(np.median([r["atom_steps_per_s"] for r in rs])) for s, rs in by_skin.items()}
    best = max(med, key=med.get)
    rs = by_skin[best]
    return dict(rs[0], atom_steps_per_s=med[best], repeats=len(rs),
                builds_per_step=float(np.median([r["builds_per_step"] for r in rs])),
                steps_per_build=float(np.median([r["steps_per_build"] for r in rs])),
                seconds_per_build=float(np.median([r["seconds_per_build"] for r in rs])),
                by_skin=[dict(skin=s, atom_steps_per_s=v,
                              builds_per_step=float(np.median([r["builds_per_step"]
                                                               for r in by_skin[s]])),
                              seconds_per_build=float(np.median([r["seconds_per_build"]
                                                                 for r in by_skin[s]])))
                         for s, v in med.items()])


def run_bench(scene: MDScene, steps: int = 2000, sizes=(1000, 3000, 10000, 30000, 100000),
              size_steps: int = 200, equilibration_time: float = 5.0, skins=(0.5, 0.7, 1.0),
              lammps: bool = True, seed: int = 0, out=None, repeats: int = 1,
              rules=("affine", "profile", "adaptive"), states=STATES, plate_time: float = 150.0,
              lammps_skins=(0.5, 0.8, 1.0, 1.3), classifier_sizes=(10_000, 100_000),
              progress=False, baseline=RECORD) -> dict:
    """The benchmark; returns the result dict (with a text ``table``) and writes bench.png and
    bench.json (and the cached plate+gas checkpoint) into ``out``. In each state the engine's
    list build is also timed against the naive O(N^2) pair search on the same frame
    (:func:`list_build_baseline`). ``baseline`` is a record (bench.json of an earlier run) that
    the table prints this run beside (:func:`compare`); None skips it."""
    t_all = time.perf_counter()
    rules = [check_choice("rule", r, REBUILD_RULES) for r in rules]
    states = [check_choice("state", s, STATES) for s in states]
    if not rules or not states:
        raise ParameterError("rules", rules, "at least one rule and one state")
    have_lammps = False
    lammps_error = None
    if lammps:
        have_lammps = bool(lammps_available())
    res = {"scene": scene, "seed": seed, "N": scene.N, "steps": steps,
           "equilibration_time": equilibration_time, "plate_time": plate_time,
           "rules": rules, "states": {}}
    timings = {}
    for state in states:
        t_state = time.perf_counter()
        if state == "onset":
            start = _start(scene, seed, equilibration_time)
        else:
            start = plate_gas_state(scene, seed, equilibration_time, plate_time, out,
                                    progress=progress)
        timings[f"{state}_start_seconds"] = time.perf_counter() - t_state
        frame = start.frame()
        ours = {r: [] for r in rules}
        lrows = []
        for rule in rules:  # compile (or load) every kernel the timed runs use, untimed
            time_ours(start, 2, skins[0], rule)
        for _ in range(max(1, repeats)):
            for rule in rules:  # our rules and skins, then LAMMPS, alternating per repeat
                ours[rule] += [time_ours(start, steps, s, rule) for s in skins]
            if have_lammps:
                try:
                    lrows.append(_lammps_row(scene, frame, steps, seed, lammps_skins))
                except Exception as e:  # LAMMPS failing must not hide our numbers
                    lammps_error = f"{type(e).__name__}: {e}"
                    have_lammps = False
        st = {"time": start.time, "ours": {r: _best(rows) for r, rows in ours.items()},
              "list_build": list_build_baseline(start)}
        if lrows:
            lm = dict(lrows[0], atom_steps_per_s=float(np.median([r["atom_steps_per_s"]
                                                                  for r in lrows])),
                      repeats=len(lrows))
            st["lammps"] = lm
            st["ratio"] = {r: b["atom_steps_per_s"] / lm["atom_steps_per_s"]
                           for r, b in st["ours"].items()}
        else:
            st["lammps"] = None
            st["ratio"] = None
        res["states"][state] = st
    first = res["states"][states[0]]
    main_rule = scene.rebuild_rule if scene.rebuild_rule in rules else rules[0]
    res["main_rule"] = main_rule
    res["ours"] = first["ours"][main_rule]  # the first state, the scene's rule (the default one)
    res["lammps"] = first["lammps"]
    res["ratio"] = first["ratio"][main_rule] if first["ratio"] else None
    if not first["lammps"]:
        res["lammps_note"] = (lammps_error if lammps_error else
                              "lammps skipped (--no-lammps)" if not lammps else
                              "lammps not installed (pip install lammps mpich)")
    # time per step against N (onset state, the last rule at its best skin of the first state),
    # from the imposed-profile start: with the boundary-driven start the boundary layer at
    # N = 10^5 (gamma-dot L = 44) flings particles faster than half the skin per step, which
    # the engine's blow-up guard stops
    curve = []
    best_skin = res["ours"]["skin"]
    for n in sizes:
        sc = dataclasses.replace(scene, N=int(n), skin=best_skin, rebuild_rule=main_rule,
                                 impose_profile=True)
        stn = _start(sc, seed, min(equilibration_time, 1.0))
        r = time_ours(stn, size_steps)
        curve.append({"N": int(n), "seconds_per_step": r["seconds"] / size_steps,
                      "atom_steps_per_s": r["atom_steps_per_s"], "threads": r["threads"],
                      "steps_per_build": r["steps_per_build"],
                      "builds_per_step": r["builds_per_step"]})
    res["size_curve"] = curve
    if classifier_sizes:  # the phase classifier, compiled against the flood-fill baseline

        res["classifier"] = bench_classifier(tuple(classifier_sizes), "plate+gas")
    timings["bench_seconds"] = time.perf_counter() - t_all
    res["timings"] = timings
    res["table"] = _table(res)
    if baseline is not None:
        base = load_record(baseline)
        res["baseline"] = str(baseline)
        res["table"] += "\n" + (compare(res, base, str(baseline)) if base is not None
                                 else f"no recorded baseline ({baseline} not found)")
    if out is not None:
        outdir = Path(out)
        res["plot"] = str(_plot(res, outdir / "bench.png"))
        # the record names its files without this machine's paths (it may be committed as the
        # next baseline): the plot beside it, the baseline relative to the source tree
        rec = {k: v for k, v in res.items() if k != "table"}
        rec["plot"] = "bench.png"
        if baseline is not None:
            rec["baseline"] = _tree_relative(baseline)
        atomic_write_json(outdir / "bench.json", rec)
    return res


def _tree_relative(path) -> str:
    """``path`` relative to the source tree when it lies inside it, else as given."""
    p, root = Path(path).resolve(), RECORD.parents[2]
    return str(p.relative_to(root)) if p.is_relative_to(root) else str(path)


def load_record(path) -> dict | None:
    """A bench record (the bench.json that :func:`run_bench` writes), or None if there is none."""
    p = Path(path)
    if not p.is_file():
        return None
    return json.loads(p.read_text())


def compare(res: dict, base: dict, name: str = "the recorded run") -> str:
    """This run's rows beside those of ``base`` (a record): per state, our speed per rule and
    LAMMPS's (atom-steps/s now, recorded, now/recorded), the ratio to LAMMPS now and recorded, and
    the time per step against N. The ratio to LAMMPS, measured side by side in each run, is the
    figure that survives a change of machine load; the absolute speeds do not."""
    out = [f"against {name} (N = {base.get('N')}, {base.get('steps')} steps, "
           f"bench {base.get('timings', {}).get('bench_seconds', float('nan')):.0f} s"
           + (f"; {base['note']}" if base.get("note") else "") + ")",
           f"{'state':<10} {'code':<20} {'atom-steps/s':>13} {'recorded':>10} {'speed':>8} "
           f"{'vs lammps':>10} {'recorded':>9}"]
    if res.get("N") != base.get("N") or res.get("steps") != base.get("steps"):
        out.append(f"(not the same bench: N {res.get('N')} vs {base.get('N')}, steps "
                   f"{res.get('steps')} vs {base.get('steps')})")

    def row(state, code, now, rec, rnow, rrec):
        def f(x, fmt):
            return format(x, fmt) if x is not None else "-"
        ratio = f(now / rec, ".2f") + "x" if (now and rec) else "-"
        out.append(f"{state:<10} {code:<20} {f(now, '13.4g'):>13} {f(rec, '10.4g'):>10} "
                   f"{ratio:>8} {f(rnow, '.3g'):>10} {f(rrec, '.3g'):>9}")

    for state, st in res.get("states", {}).items():
        bst = base.get("states", {}).get(state, {})
        for rule, o in st["ours"].items():
            bo = bst.get("ours", {}).get(rule)
            row(state, "ours/" + rule, o["atom_steps_per_s"],
                bo["atom_steps_per_s"] if bo else None,
                (st.get("ratio") or {}).get(rule), (bst.get("ratio") or {}).get(rule))
        lm, blm = st.get("lammps"), bst.get("lammps")
        if lm or blm:
            row(state, "lammps", lm["atom_steps_per_s"] if lm else None,
                blm["atom_steps_per_s"] if blm else None, 1.0 if lm else None,
                1.0 if blm else None)
    old = {c["N"]: c for c in base.get("size_curve", [])}
    if res.get("size_curve"):
        out.append(f"{'N':>8} {'s/step':>10} {'recorded':>10} {'speed':>8}")
        for c in res["size_curve"]:
            o = old.get(c["N"])
            rec = (f"{o['seconds_per_step']:>10.3g} {o['seconds_per_step'] / c['seconds_per_step']:>7.2f}x"
                   if o else f"{'-':>10} {'-':>8}")
            out.append(f"{c['N']:>8} {c['seconds_per_step']:>10.3g} {rec}")
    return "\n".join(out)


def _lammps_plain_start(scene, frame, steps, seed, skins=(0.5, 0.8, 1.0, 1.3)) -> dict:
    """md.formats.lammps.lammps_bench's skin scan with ``run_lammps(..., exact_start=False)``."""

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
    sc = res["scene"]
    lines = [f"interface scene, N = {res['N']}, {res['steps']} timed steps, dt = {sc.dt:g}; "
             "each engine at its fastest skin"]
    head = (f"{'state':<10} {'code':<20} {'skin':>5} {'atom-steps/s':>13} {'builds/step':>12} "
            f"{'ms/build':>9} {'ratio':>6}")
    lines.append(head)
    for name, st in res["states"].items():
        lm = st["lammps"]
        for rule, o in st["ours"].items():
            ratio = f"{st['ratio'][rule]:>6.3g}" if st["ratio"] else f"{'-':>6}"
            lines.append(f"{name:<10} {'ours/' + rule:<20} {o['skin']:>5.2f} "
                         f"{o['atom_steps_per_s']:>13.4g} {o['builds_per_step']:>12.3g} "
                         f"{1e3 * o['seconds_per_build']:>9.3g} {ratio}")
        if lm:
            lines.append(f"{name:<10} {'lammps':<20} {lm['skin']:>5.2f} "
                         f"{lm['atom_steps_per_s']:>13.4g} {lm['builds_per_step']:>12.3g} "
                         f"{'-':>9} {'1':>6}   (2 OpenMP threads, from "
                         f"{lm.get('start', '?').split(' (')[0]})")
        for rule, o in st["ours"].items():
            lines.append(f"{'':<10} ours/{rule} by skin: " + ", ".join(
                f"{r['skin']:g}: {r['atom_steps_per_s']:.3g} ({r['builds_per_step']:.2g}/step, "
                f"{1e3 * r['seconds_per_build']:.3g} ms/build)" for r in o["by_skin"]))
        lb = st.get("list_build")
        if lb:
            lines.append(f"{'':<10} one list build, skin {lb['skin']:g}: {lb['method']} "
                         f"{1e3 * lb['seconds']:.3g} ms, naive O(N^2) pair search "
                         f"{1e3 * lb['naive_seconds']:.3g} ms ({lb['speedup']:.3g}x), "
                         f"same pairs: {lb['same_pairs']}")
        if lm and lm.get("rows"):
            lines.append(f"{'':<10} lammps by skin: " + ", ".join(
                f"{r['skin']:g}: {r['atom_steps_per_s']:.3g} ({r['steps_per_build']:.2g} steps/build"
                + (f", {r['dangerous_builds']} dangerous" if r.get("dangerous_builds") else "")
                + ")" for r in lm["rows"]))
    if not res.get("lammps"):
        lines.append(f"lammps: {res.get('lammps_note')}")
    lines.append(f"time per step against N (onset of the imposed-profile start, rule "
                 f"{res['main_rule']}, skin {res['ours']['skin']:g}):")
    lines.append(f"{'N':>8} {'s/step':>10} {'atom-steps/s':>14} {'builds/step':>12}")
    for c in res["size_curve"]:
        lines.append(f"{c['N']:>8} {c['seconds_per_step']:>10.3g} {c['atom_steps_per_s']:>14.4g} "
                     f"{c['builds_per_step']:>12.3g}")
    if res.get("classifier"):
        lines.append("phase classifier (five variants per frame, synthetic plate+gas), and its "
                     "compiled steps against pure-Python and NumPy baselines, medians per frame:")
        lines.append(table(res["classifier"]))
    return "\n".join(lines)


def _plot(res: dict, path: Path) -> Path:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    fig, ax = plt.subplots(figsize=(5.5, 4))
    n = np.array([c["N"] for c in res["size_curve"]])
    t = np.array([c["seconds_per_step"] for c in res["size_curve"]])
    ax.loglog(n, t, "o-", label="ours")
    if len(n):
        ax.loglog(n, t[0] * n / n[0], ":", color="gray", label="O(N)")
    marks = {"onset": ("*", "s"), "plate+gas": ("P", "D")}
    for name, st in res.get("states", {}).items():
        mo, ml = marks.get(name, ("o", "x"))
        for k, (rule, o) in enumerate(st["ours"].items()):
            ax.loglog([res["N"]], [res["N"] / o["atom_steps_per_s"]], mo, color=f"C{k}", ms=8,
                      alpha=0.8, label=f"{name}: ours/{rule}"
                      + (f" (ratio {st['ratio'][rule]:.2g})" if st["ratio"] else ""))
        if st["lammps"]:
            ax.loglog([res["N"]], [res["N"] / st["lammps"]["atom_steps_per_s"]], ml, color="k",
                      label=f"{name}: LAMMPS, 2 OpenMP threads")
    ax.set_xlabel("N")
    ax.set_ylabel("wall seconds per step")
    ax.set_title("interface scene (n* = 0.305)")
    ax.legend(fontsize=6)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
