"""``python -m kramers bench``: speed against error of the finite-element solver (docs/fem.md).

For (g, nu) = (0, 0), (1, 1), (10, 1) (and (5, 1) for solve(tol) only):

* **the path users call**: ``fem.solve(g, nu, tol=t)`` with everything chosen by the solver
  (radius, mesh, adaptation, error estimate); printed are the median wall time, the dofs, the
  true relative L2 error of f, the solver's own estimate and their ratio, and the largest true
  relative error of <|q|>, <q^2>, <q_y q_z>; and the first solve in a fresh interpreter (what
  ``python -m kramers solve`` reports);
* **the methods on fixed meshes** (no estimate, no adaptation; best of two runs below one
  second): the solver's element orders on its graded mesh, factored and plain;
* **the naive peer** (:func:`naive_p2`): the plain Galerkin P2 solve of f on a uniformly refined
  disk, written here with scikit-fem alone, with the textbook bordered system for the unit mass:
  what a first finite-element code for this equation does.

The true error is measured against the closed form exp(-|q|)/Z (g = 0; the moments against
the untruncated 2, 6, 0) or a much finer factored P8 solve on a larger domain (whose own
distance to a second fine solve is printed as its accuracy).

Each run returns a record (rows, summary, machine) that the command writes as JSON (atomic
write), and prints its solve(tol) rows beside those of a recorded run (by default the committed
record ``docs/benchmarks/kramers.json`` of the source tree), so that a change of speed or
accuracy shows against a fixed baseline.
"""

from __future__ import annotations

import io
import json
import math
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import matplotlib
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from skfem import Basis, BilinearForm, ElementTriP2, LinearForm, MeshTri
from skfem.helpers import dot, grad

from kramers import fem
from powdershear import atomic_write_bytes, atomic_write_json, result_metadata

__all__ = ["run", "naive_p2", "write_record", "load_record", "compare", "METHODS", "CASES", "TOLS",
           "RECORD"]

CASES = [(0.0, 0.0), (1.0, 1.0), (10.0, 1.0)]
# solve(tol=...) only (no fixed-mesh rows, no panel): a shear between 2 nu and 6 nu, on the
# ellipse (docs/fem.md, "Where the ellipse starts")
TOL_ONLY_CASES = [(5.0, 1.0)]
# tolerances asked of solve(tol=...) per case (at (10, 1) and tol <= 1e-7 the solver takes P8)
TOLS = {(0.0, 0.0): (1e-6, 1e-8, 1e-9), (1.0, 1.0): (1e-4, 1e-6, 1e-8),
        (10.0, 1.0): (1e-3, 1e-5, 1e-6, 1e-7, 1e-8), (5.0, 1.0): (1e-5, 1e-8)}
QUICK_TOLS = {(0.0, 0.0): (1e-8,), (1.0, 1.0): (1e-4, 1e-8), (10.0, 1.0): (1e-5, 1e-8),
              (5.0, 1.0): (1e-8,)}
_MOMENTS = ("mean_abs_q", "mean_q2", "mean_qy_qz")
# first solve in a fresh interpreter, as `python -m kramers solve --g G --nu NU --tol TOL` runs it
FRESH = [(1.0, 1.0, 1e-8), (10.0, 1.0, 1e-8)]
#: the committed record a run is printed beside (present in a source checkout)
RECORD = Path(__file__).resolve().parents[1] / "docs" / "benchmarks" / "kramers.json"
NAIVE = "naive peer: plain P2, uniform disk"
# h of the naive peer's uniform meshes (the quick run keeps the first two)
NAIVE_H = (2.0, 1.0, 0.5, 0.25)

# name -> (solve keywords, list of mesh scales); scales multiply h_max (uniform) or both
# h_max and grading (graded)
METHODS = {
    "P4 graded plain": (dict(order=4, formulation="plain", mesh="graded", tail=0.0), [1.0, 0.5]),
    "P2 graded factored": (dict(order=2), [1.0, 0.6, 0.35]),
    "P3 graded factored": (dict(order=3), [1.0, 0.6, 0.4]),
    "P4 graded factored": (dict(order=4), [1.5, 1.0, 0.7, 0.5]),
    "P6 graded factored": (dict(order=6), [2.0, 1.5, 1.0]),
    "P8 graded factored": (dict(order=8), [2.0, 1.5, 1.2]),
}
_BASE_H = {"uniform": 1.0, "graded": 0.7}
_BASE_GRADING = 0.3


def _solve(g, nu, tol=1e-8, **kw) -> fem.FEMSolution:
    """fem.solve with the given SolveOptions fields; no time budget (the bench measures)."""
    return fem.solve(g, nu, tol=tol, options=fem.SolveOptions(**{"max_seconds": 1e9, **kw}))


def _kwargs(method_kw: dict, scale: float) -> dict:
    kw = dict(method_kw)
    mesh = kw.get("mesh", "graded")
    kw["h_max"] = _BASE_H[mesh] * scale
    if mesh == "graded":
        kw["grading"] = min(0.6, _BASE_GRADING * scale)
    return kw


def _best_of_two(fn):
    best, out = math.inf, None
    for _ in range(2):
        t0 = time.perf_counter()
        r = fn()
        dt = time.perf_counter() - t0
        if dt < best:
            best, out = dt, r
        if dt > 1.0:
            break
    return out, best


# ---- the naive peer --------------------------------------------------------------------------
@BilinearForm
def _plain_form(u, v, w):
    x = w.x
    r = np.sqrt(x[0] ** 2 + x[1] ** 2)
    r = np.where(r > 0, r, 1.0)
    b0 = x[0] / r + w.nu * x[0] + w.g * x[1]
    b1 = x[1] / r + w.nu * x[1]
    return dot(grad(u), grad(v)) + u * (b0 * grad(v)[0] + b1 * grad(v)[1])


@LinearForm
def _ones(v, w):
    return v


def naive_p2(g: float, nu: float, radius: float, h: float) -> dict:
    """The plain Galerkin P2 solution of the steady Kramers equation for f itself.

    ``div(grad f + (q/|q| + nu q + g q_z e_y) f) = 0`` on |q| <= ``radius`` with zero flux,
    on scikit-fem's disk refined uniformly until every edge is below ``h`` (boundary vertices
    moved onto the circle), the unit mass imposed by the bordered system
    ``[[K, m], [m^T, 0]] [f, lambda] = [0, 1]`` and one sparse LU.

    Parameters
    ----------
    g, nu : float
        Shear and drag.
    radius : float
        Radius of the disk.
    h : float
        Largest edge length of the mesh.

    Returns
    -------
    dict
        ``basis``, ``coeffs`` (f at the dofs) and ``dofs``.
    """
    m = MeshTri.init_circle(0)
    m = MeshTri(m.p * radius, m.t)
    while True:
        e = m.p[:, m.facets[0]] - m.p[:, m.facets[1]]
        if np.sqrt((e**2).sum(0)).max() <= h:
            break
        m = m.refined()
        b = m.boundary_nodes()
        p = m.p.copy()
        p[:, b] *= radius / np.sqrt((p[:, b] ** 2).sum(0))
        m = MeshTri(p, m.t)
    basis = Basis(m, ElementTriP2(), intorder=6)
    K = _plain_form.assemble(basis, g=g, nu=nu)
    mass = _ones.assemble(basis)
    A = sp.bmat([[K, sp.csr_matrix(mass[:, None])], [sp.csr_matrix(mass[None, :]), None]]).tocsc()
    rhs = np.zeros(basis.N + 1)
    rhs[-1] = 1.0
    u = spla.spsolve(A, rhs)[:-1]
    return {"basis": basis, "coeffs": u, "dofs": basis.N}


def _naive_error(sol: dict, ref) -> float:
    """Relative L2 error of the naive solution against ``ref`` at its own quadrature points."""
    b = sol["basis"]
    x = np.asarray(b.mapping.F(b.quadrature[0]))
    f1 = np.asarray(b.interpolate(sol["coeffs"]))
    ev = ref.evaluate if hasattr(ref, "evaluate") else ref
    f2 = ev(x[0], x[1])
    return float(np.sqrt(np.sum((f1 - f2) ** 2 * b.dx) / np.sum(f2**2 * b.dx)))


def _naive_rows(g, nu, R, ref, quick) -> list[dict]:
    rows, last = [], 0.0
    for h in NAIVE_H[:2] if quick else NAIVE_H:
        row = {"g": g, "nu": nu, "method": NAIVE, "scale": h, "dofs": 0, "seconds": math.nan,
               "error": math.nan, "note": ""}
        if 8 * (R / h) ** 2 > (4e4 if quick else 2.5e5) or last > 8.0:  # ~ P2 dofs of the disk
            rows.append(row | {"note": "skipped: too many dofs or too slow"})
            continue
        s, last = _best_of_two(lambda h=h: naive_p2(g, nu, R, h))
        rows.append(row | {"dofs": int(s["dofs"]), "seconds": last, "error": _naive_error(s, ref)})
    return rows


# ---- the rows --------------------------------------------------------------------------------
def _tol_row(g, nu, tol, ref, ref_moments, reps: int = 3) -> dict:
    """solve(g, nu, tol=tol) as a user calls it, ``reps`` times (once above 5 s): median time,
    dofs, the true error beside the solver's estimate, the true relative error of the moments."""
    times, s = [], None
    for _ in range(reps):
        if times and max(times) > 5.0:
            break
        t0 = time.perf_counter()
        s = _solve(g, nu, tol)
        times.append(time.perf_counter() - t0)
    err = fem.relative_l2_difference(s, ref)
    m = s.summary_moments()
    merr = math.nan
    if ref_moments is not None:  # <q_y q_z> relative to <q^2> (it vanishes at g = 0)
        merr = max(abs(m[k] - ref_moments[k]) / abs(ref_moments["mean_q2" if k == "mean_qy_qz"
                                                                  else k]) for k in _MOMENTS)
    return {"g": g, "nu": nu, "method": f"solve(tol={tol:.0e})", "scale": math.nan,
            "dofs": int(s.dofs), "seconds": statistics.median(times), "runs": len(times),
            "error": err, "tol": tol, "estimate": s.error_estimate, "moment_error": merr,
            "converged": s.converged, "levels": s.timings.get("levels", 0),
            "phases": {k: s.timings[k] for k in ("mesh", "assemble", "solve", "estimate", "finish")
                       if k in s.timings},
            "min_f_over_max": s.min_f / s.max_f, "note": "" if s.converged else "not converged"}


_FRESH = ("import json, sys, warnings\n"
          "warnings.simplefilter('ignore')\n"
          "from kramers import fem\n"
          "s = fem.solve(g=float(sys.argv[1]), nu=float(sys.argv[2]), tol=float(sys.argv[3]))\n"
          "print(json.dumps({'seconds': s.seconds, 'dofs': int(s.dofs)}))\n")


def _fresh_process_row(g, nu, tol, reps: int = 3) -> dict:
    """The first solve in a fresh interpreter (what ``python -m kramers solve`` reports as its
    seconds), ``reps`` times."""
    out = []
    for _ in range(reps):
        r = subprocess.run([sys.executable, "-c", _FRESH, str(g), str(nu), str(tol)],
                           capture_output=True, text=True, check=True)
        out.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return {"g": g, "nu": nu, "tol": tol, "runs": reps, "dofs": out[0]["dofs"],
            "seconds": statistics.median(d["seconds"] for d in out)}


def run(png: str = "fem_bench.png", quick: bool = False, baseline: str | Path | None = RECORD,
        note: str = "") -> dict:
    """Run the benchmark.

    Parameters
    ----------
    png : str
        Where to write the plot of error against wall time.
    quick : bool
        Fewer tolerances, fewer mesh scales, one run each: minutes instead of tens of minutes.
    baseline : str, Path or None
        A record of an earlier run (:func:`write_record`) to print the solve(tol) rows beside;
        None or a missing file: no comparison.
    note : str
        Stored in the record (for example what else was running on the machine).

    Returns
    -------
    dict
        ``table`` (text), ``record`` (the JSON-able record: rows, summary, fresh-process rows,
        machine) and ``png``.
    """
    rows, summary = [], {}
    reps = 1 if quick else 3
    tols = QUICK_TOLS if quick else TOLS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for g, nu in CASES + TOL_ONLY_CASES:
            # factored methods use the solver's own domain choice (the ellipse at |g| > 2 nu);
            # the plain ones the disk; both truncate below 1e-12 of the mass and of <q^2>
            domain = "ellipse" if (nu > 0 and fem.strong_shear(g, nu)) else "disk"
            R = fem.choose_radius(g, nu, 1e-12, moment_order=2)
            ref, ref_moments, ref_acc, ref_name = _reference(g, nu, R, domain)
            summary[f"{g:g},{nu:g}"] = {"radius": R, "reference": ref_name,
                                        "reference_accuracy": ref_acc}
            for tol in tols[(g, nu)]:
                rows.append(_tol_row(g, nu, tol, ref, ref_moments, reps))
            if (g, nu) in CASES:
                rows += _naive_rows(g, nu, R, ref, quick)
                rows += _method_rows(g, nu, R, domain, ref, quick)
    fresh = [_fresh_process_row(g, nu, tol, reps) for g, nu, tol in FRESH]
    for key in summary:
        summary[key].update(_summarise(rows, *map(float, key.split(","))))
    record = {"kind": "kramers bench", "quick": bool(quick), "note": note, "rows": rows,
              "summary": summary, "fresh_process": fresh, "machine": result_metadata()}
    base = load_record(baseline) if baseline is not None else None
    table = _table(rows, summary, fresh)
    table += "\n\n" + (compare(record, base, str(baseline)) if base is not None else
                       f"no recorded baseline ({baseline} not found)")
    path = _plot(rows, png)
    return {"table": table, "record": record, "png": str(path)}


def write_record(path: str | Path, record: dict) -> Path:
    """Write a bench record as JSON (atomic: a reader never sees half a file).

    Parameters
    ----------
    path : str or Path
        The JSON file.
    record : dict
        ``run(...)["record"]``.

    Returns
    -------
    Path
    """
    return atomic_write_json(path, record)


def load_record(path: str | Path) -> dict | None:
    """A record written by :func:`write_record`, or None if there is no such file.

    Parameters
    ----------
    path : str or Path
        The JSON file.

    Returns
    -------
    dict or None
    """
    p = Path(path)
    if not p.is_file():
        return None
    return json.loads(p.read_text())


def compare(record: dict, base: dict, name: str = "the recorded run") -> str:
    """The solve(tol) and fresh-process rows of ``record`` beside the same rows of ``base``:
    seconds (and this run's speed relative to the recorded one), dofs, true error.

    Parameters
    ----------
    record : dict
        This run's record.
    base : dict
        The recorded run's.
    name : str
        How to call the recorded run.

    Returns
    -------
    str
        The table.
    """
    def key(r):
        return (r["g"], r["nu"], r.get("tol"))

    old = {key(r): r for r in base.get("rows", []) if r["method"].startswith("solve(")}
    oldf = {key(r): r for r in base.get("fresh_process", [])}
    m = base.get("machine", {})
    out = [f"against {name} ({m.get('created', '?')}, {m.get('cpus', '?')} cpus"
           + (f"; {base['note']}" if base.get("note") else "") + ")",
           f"{'g':>4} {'nu':>3}  {'row':<27} {'seconds':>8} {'recorded':>8} {'speed':>6} "
           f"{'dofs':>7} {'recorded':>8} {'error':>9} {'recorded':>9}"]
    for r in [x for x in record["rows"] if x["method"].startswith("solve(")]:
        o = old.get(key(r))
        if o is None:
            out.append(f"{r['g']:>4g} {r['nu']:>3g}  {r['method']:<27} {r['seconds']:>8.3f}  "
                       "(not in the record)")
            continue
        out.append(f"{r['g']:>4g} {r['nu']:>3g}  {r['method']:<27} {r['seconds']:>8.3f} "
                   f"{o['seconds']:>8.3f} {o['seconds'] / r['seconds']:>5.2f}x {r['dofs']:>7d} "
                   f"{o['dofs']:>8d} {r['error']:>9.2e} {o['error']:>9.2e}")
    for f in record["fresh_process"]:
        o = oldf.get(key(f))
        rec = f"{o['seconds']:>8.3f} {o['seconds'] / f['seconds']:>5.2f}x" if o else "       -      -"
        out.append(f"{f['g']:>4g} {f['nu']:>3g}  {'first solve, fresh process':<27} "
                   f"{f['seconds']:>8.3f} {rec} {f['dofs']:>7d}")
    return "\n".join(out)


def _reference(g, nu, R, domain):
    """(reference f, its moments, its accuracy, its name): the closed form at g = 0, else a fine
    factored P8 solve checked against a second, coarser fine solve."""
    if g == 0:
        ref = (lambda n, r: (lambda y, z: fem.exact_g0(y, z, n, r)))(nu, R)
        exact = {"mean_abs_q": 2.0, "mean_q2": 6.0, "mean_qy_qz": 0.0} if nu == 0 else None
        return ref, exact, 0.0, "closed form on the disk"
    t0 = time.perf_counter()
    kw = dict(radius=R, adapt=False, estimate=False, study_radius=False, domain=domain, order=8,
              max_dofs=10**6)
    # solver's default tail; on the ellipse the (isotropic) spacing is in q
    (h1, g1), (h2, g2) = ((0.7, 0.3), (0.9, 0.3)) if domain == "ellipse" else \
        ((0.35, 0.15), (0.5, 0.2))
    ref = _solve(g, nu, h_max=h1, grading=g1, **kw)
    ref2 = _solve(g, nu, h_max=h2, grading=g2, **kw)
    acc = fem.relative_l2_difference(ref2, ref)
    name = f"factored P8, {ref.dofs} dofs ({time.perf_counter() - t0:.1f} s with its check)"
    return ref, ref.summary_moments(), acc, name


def _method_rows(g, nu, R, domain, ref, quick) -> list[dict]:
    """Every method of METHODS on its fixed meshes."""
    rows = []
    for name, (mkw, scales) in METHODS.items():
        scales = scales[:2] if quick else scales
        last_dt = 0.0
        dom = domain if "factored" in name else "disk"
        if dom == "disk" and domain == "ellipse" and "P4" in name:
            continue  # plain P4 on the disk of radius ~46: minutes, skipped
        for sc in scales:
            row = {"g": g, "nu": nu, "method": name, "scale": sc, "dofs": 0,
                   "seconds": math.nan, "error": math.nan, "note": ""}
            kw = _kwargs(mkw, sc)
            if quick and last_dt > 10.0:  # --quick: no finer mesh after a 10 s solve
                rows.append(row | {"note": "skipped: the coarser mesh took > 10 s (--quick)"})
                continue
            try:
                s, dt = _best_of_two(lambda kw=kw, dom=dom: _solve(
                    g, nu, radius=R, adapt=False, estimate=False, study_radius=False,
                    domain=dom, **kw))
            except Exception as e:  # noqa: BLE001 - a failed method is a bench result
                rows.append(row | {"note": f"failed: {e}"})
                continue
            last_dt = dt
            rows.append(row | {"dofs": int(s.dofs), "seconds": dt,
                               "error": fem.relative_l2_difference(s, ref),
                               "min_f_over_max": s.min_f / s.max_f})
    return rows


def _summarise(rows, g, nu) -> dict:
    """Speed ratios at equal error against the naive peer, the solve(tol) rows, time to 1e-8."""
    out = {}
    sel = [r for r in rows if r["g"] == g and r["nu"] == nu and math.isfinite(r["error"])]
    base = [r for r in sel if r["method"] == NAIVE]
    ours = [r for r in sel if "factored" in r["method"]]
    b = min(base, key=lambda r: r["error"]) if base else None
    out["solve_tol"] = [
        {k: r[k] for k in ("tol", "seconds", "dofs", "error", "estimate", "moment_error",
                           "converged")}
        | {"speedup_vs_naive_best": b["seconds"] / r["seconds"] if b and r["error"] <= b["error"]
           else math.nan}
        for r in sel if r["method"].startswith("solve(")]
    ok = [r for r in ours if b and r["error"] <= b["error"]]
    if ok:
        f = min(ok, key=lambda r: r["seconds"])
        out["speedup_at_naive_best_error"] = b["seconds"] / f["seconds"]
        out["naive_best"] = {k: b[k] for k in ("error", "seconds", "dofs")}
        out["fastest_at_that_error"] = {k: f[k] for k in ("method", "error", "seconds", "dofs")}
    hit = [r for r in ours if r["error"] <= 1e-8]
    out["fastest_to_1e-8"] = ({k: min(hit, key=lambda r: r["seconds"])[k] for k in
                               ("method", "error", "seconds", "dofs")} if hit else None)
    out["best_error"] = min((r["error"] for r in ours + [r for r in sel if r["method"].startswith(
        "solve(")]), default=math.nan)  # the tol-only cases have no fixed-mesh rows
    return out


def _table(rows, summary, fresh=()) -> str:
    out = ["solve(tol=...) as users call it (median of the runs)",
           f"{'g':>4} {'nu':>3}  {'method':<27} {'dofs':>7} {'seconds':>8} "
           f"{'rel L2 error':>12}  estimate (x the true error), moments' true error"]
    for r in rows:
        if r["method"].startswith("solve("):
            out.append(f"{r['g']:>4g} {r['nu']:>3g}  {r['method']:<27} {r['dofs']:>7d} "
                       f"{r['seconds']:>8.3f} {r['error']:>12.2e}  "
                       f"{r['estimate']:.2e} ({r['estimate'] / r['error']:.2g}x), "
                       f"{r['moment_error']:.1e}" + (f"  {r['note']}" if r["note"] else ""))
    for f in fresh:
        out.append(f"{f['g']:>4g} {f['nu']:>3g}  {'first solve, fresh process':<27} {f['dofs']:>7d} "
                   f"{f['seconds']:>8.3f}  (python -m kramers solve --g {f['g']:g} --nu {f['nu']:g} "
                   f"--tol {f['tol']:.0e}: its reported seconds)")
    out += ["", "fixed meshes (no estimate, no adaptation; best of two runs below 1 s); the naive "
            "peer's scale is its h",
            f"{'g':>4} {'nu':>3}  {'method':<34} {'scale':>5} {'dofs':>7} {'seconds':>8} "
            f"{'rel L2 error':>12} {'min f/max f':>11}"]
    for r in rows:
        if r["method"].startswith("solve("):
            continue
        out.append(f"{r['g']:>4g} {r['nu']:>3g}  {r['method']:<34} {r['scale']:>5g} {r['dofs']:>7d} "
                   f"{r['seconds']:>8.3f} {r['error']:>12.2e} {r.get('min_f_over_max', math.nan):>11.1e}"
                   + (f"  {r['note']}" if r["note"] else ""))
    out.append("")
    for k, s in summary.items():
        line = f"(g, nu) = ({k}): R = {s['radius']:.2f}, reference {s['reference']}"
        if s["reference_accuracy"]:
            line += f", its distance to a coarser fine solve {s['reference_accuracy']:.1e}"
        out.append(line)
        if "speedup_at_naive_best_error" in s:
            b, f = s["naive_best"], s["fastest_at_that_error"]
            out.append(f"   naive peer's best {b['error']:.2e} in {b['seconds']:.2f} s; {f['method']} "
                       f"{f['error']:.2e} in {f['seconds']:.3f} s: "
                       f"{s['speedup_at_naive_best_error']:.0f}x less time")
        for t in s.get("solve_tol", []):
            sp_ = t["speedup_vs_naive_best"]
            out.append(f"   solve(tol={t['tol']:.0e}): {t['seconds']:.3f} s, {t['dofs']} dofs, true "
                       f"error {t['error']:.2e}, estimate {t['estimate']:.2e}, moments "
                       f"{t['moment_error']:.1e}"
                       + (f"; {sp_:.2g}x the speed of the naive peer's best" if math.isfinite(sp_)
                          else ""))
        if tuple(map(float, k.split(","))) in TOL_ONLY_CASES:
            continue  # no fixed-mesh rows there
        f8 = s["fastest_to_1e-8"]
        out.append("   rel. L2 error <= 1e-8 on a fixed mesh: " + (
            f"{f8['method']} in {f8['seconds']:.3f} s ({f8['dofs']} dofs)" if f8 else
            f"not reached (best {s['best_error']:.1e})"))
    return "\n".join(out)


def _plot(rows, png):
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after choosing the backend

    fig, axes = plt.subplots(1, len(CASES), figsize=(5 * len(CASES), 4.2), squeeze=False)
    for ax, (g, nu) in zip(axes[0], CASES, strict=True):
        for i, name in enumerate([NAIVE, *METHODS]):  # one colour per method in every panel
            sel = [r for r in rows if r["g"] == g and r["nu"] == nu and r["method"] == name
                   and math.isfinite(r["error"]) and r["error"] > 0]
            if sel:
                ax.loglog([r["seconds"] for r in sel], [r["error"] for r in sel], "o-",
                          color=f"C{i}", label=name, lw=2 if name == NAIVE else 1)
        sel = [r for r in rows if r["g"] == g and r["nu"] == nu and r["method"].startswith("solve(")
               and math.isfinite(r["error"]) and r["error"] > 0]
        if sel:
            ax.loglog([r["seconds"] for r in sel], [r["error"] for r in sel], "k*", ms=11,
                      label="solve(tol=...): the path users call")
            for r in sel:
                ax.annotate(f"tol {r['tol']:.0e}", (r["seconds"], r["error"]), fontsize=7,
                            xytext=(4, 4), textcoords="offset points")
        ax.axhline(1e-8, color="k", ls=":", lw=0.8)
        ax.axvline(1.0, color="k", ls=":", lw=0.8)
        ax.set_title(f"g = {g:g}, nu = {nu:g}")
        ax.set_xlabel("wall time of the solve [s]")
        ax.set_ylabel("relative L2 error of f")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(png, buf.getvalue())
