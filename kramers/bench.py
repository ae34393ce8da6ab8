"""``python -m kramers bench``: speed against error of the finite-element methods (docs/fem.md).

For (g, nu) = (0, 0), (1, 1), (10, 1):

* **the path users call**: ``fem.solve(g, nu, tol=t)`` with everything chosen by the solver
  (radius, mesh, adaptation, error estimate) for each requested tol, through the current code
  and the previous one (``fem.previous_path()``) alternately; printed are the two median wall
  times and their ratio, the dofs, the true relative L2 error of f, the solver's own estimate
  and their ratio, and the largest true relative error of <|q|>, <q^2>, <q_y q_z>; and the
  first solve in a fresh interpreter (what ``python -m kramers solve`` reports), both paths;
* **the methods on fixed meshes** (no estimate, no adaptation; best of two runs below one
  second), among them the naive baseline, uniform P1 on the disk with the plain f formulation.

The true error is measured against the closed form exp(-|q|)/Z (g = 0; the moments against
the untruncated 2, 6, 0) or a much finer factored P8 solve on a larger domain (whose own
distance to a second fine solve is printed as its accuracy). Everything runs in one process,
so the speed ratios against the baseline are side by side.
"""

from __future__ import annotations

import math
import statistics
import time
import warnings

from kramers import fem
from powdershear import atomic_write_bytes

__all__ = ["run", "METHODS", "CASES", "TOLS"]

CASES = [(0.0, 0.0), (1.0, 1.0), (10.0, 1.0)]
# solve(tol=...) only (no fixed-mesh rows, no panel): the shear between 2 nu and 6 nu, on the
# disk before this version and on the ellipse now (docs/fem.md, "Where the ellipse starts")
TOL_ONLY_CASES = [(5.0, 1.0)]
# tolerances asked of solve(tol=...) per case (at (10, 1) and tol <= 1e-7 the solver takes P8)
TOLS = {(0.0, 0.0): (1e-6, 1e-8, 1e-9), (1.0, 1.0): (1e-4, 1e-6, 1e-8),
        (10.0, 1.0): (1e-3, 1e-5, 1e-6, 1e-7, 1e-8), (5.0, 1.0): (1e-5, 1e-8)}
_MOMENTS = ("mean_abs_q", "mean_q2", "mean_qy_qz")
# first solve in a fresh interpreter, as `python -m kramers solve --g G --nu NU --tol TOL` runs it
FRESH = [(1.0, 1.0, 1e-8), (10.0, 1.0, 1e-8)]

# name -> (solve keywords, list of mesh scales); scales multiply h_max (uniform) or both
# h_max and grading (graded)
METHODS = {
    "baseline P1 uniform plain": (dict(order=1, formulation="plain", mesh="uniform"),
                                  [2.0, 1.0, 0.5, 0.25, 0.125]),
    "P2 uniform plain": (dict(order=2, formulation="plain", mesh="uniform"), [2.0, 1.0, 0.5]),
    "P4 graded plain": (dict(order=4, formulation="plain", mesh="graded", tail=0.0), [1.0, 0.5]),
    "P2 graded factored": (dict(order=2), [1.0, 0.6, 0.35]),
    "P3 graded factored": (dict(order=3), [1.0, 0.6, 0.4]),
    "P4 graded factored": (dict(order=4), [1.5, 1.0, 0.7, 0.5]),
    "P6 graded factored": (dict(order=6), [2.0, 1.5, 1.0]),
    "P8 graded factored": (dict(order=8), [2.0, 1.5, 1.2]),
}
_BASE_H = {"uniform": 1.0, "graded": 0.7}
_BASE_GRADING = 0.3


def _kwargs(method_kw: dict, scale: float) -> dict:
    kw = dict(method_kw)
    mesh = kw.get("mesh", "graded")
    kw["h_max"] = _BASE_H[mesh] * scale
    if mesh == "graded":
        kw["grading"] = min(0.6, _BASE_GRADING * scale)
    return kw


def _timed_solve(g, nu, radius, domain, kw):
    best, sol = math.inf, None
    for _ in range(2):
        t0 = time.perf_counter()
        s = fem.solve(g=g, nu=nu, radius=radius, adapt=False, estimate=False, study_radius=False,
                      domain=domain, **kw)
        dt = time.perf_counter() - t0
        if dt < best:
            best, sol = dt, s
        if dt > 1.0:
            break
    return sol, best


def _tol_row(g, nu, tol, ref, ref_moments, reps: int = 3) -> dict:
    """solve(g, nu, tol=tol) as a user calls it, alternately through the current code path and
    the previous one (``fem.previous_path()``: the code before the speed-up; same meshes and
    answers on the disk, the previous linear-image mesh on the ellipse), ``reps`` times each
    (once above 5 s), side by side: median times, dofs, the true error beside the solver's
    estimate, and the true relative error of the moments."""
    new_t, old_t, s, so = [], [], None, None
    for _ in range(reps):
        if not (new_t and max(new_t) > 5.0):  # a solve above 5 s is not repeated
            t0 = time.perf_counter()
            s = fem.solve(g=g, nu=nu, tol=tol)
            new_t.append(time.perf_counter() - t0)
        if not (old_t and max(old_t) > 5.0):
            with fem.previous_path():
                t0 = time.perf_counter()
                so = fem.solve(g=g, nu=nu, tol=tol)
                old_t.append(time.perf_counter() - t0)
    err = fem.relative_l2_difference(s, ref)
    err_old = fem.relative_l2_difference(so, ref)
    m = s.summary_moments()
    merr = math.nan
    if ref_moments is not None:  # <q_y q_z> relative to <q^2> (it vanishes at g = 0)
        merr = max(abs(m[k] - ref_moments[k]) / abs(ref_moments["mean_q2" if k == "mean_qy_qz"
                                                                  else k]) for k in _MOMENTS)
    return {"g": g, "nu": nu, "method": f"solve(tol={tol:.0e})", "scale": math.nan,
            "dofs": int(s.dofs), "seconds": statistics.median(new_t),
            "seconds_previous": statistics.median(old_t), "runs": (len(new_t), len(old_t)),
            "error": err, "error_previous": err_old, "dofs_previous": int(so.dofs), "tol": tol,
            "estimate": s.error_estimate, "moment_error": merr, "converged": s.converged,
            "levels": s.timings.get("levels", 0),
            "phases": {k: s.timings[k] for k in ("mesh", "assemble", "solve", "estimate", "finish")
                       if k in s.timings},
            "min_f_over_max": s.min_f / s.max_f, "note": "" if s.converged else "not converged"}


_FRESH = ("import json, sys, warnings, contextlib\n"
          "warnings.simplefilter('ignore')\n"
          "from kramers import fem\n"
          "ctx = fem.previous_path() if sys.argv[1] == 'previous' else contextlib.nullcontext()\n"
          "with ctx:\n"
          "    s = fem.solve(g=float(sys.argv[2]), nu=float(sys.argv[3]), tol=float(sys.argv[4]))\n"
          "print(json.dumps({'seconds': s.seconds, 'dofs': int(s.dofs)}))\n")


def _fresh_process_row(g, nu, tol, reps: int = 3) -> dict:
    """The first solve in a fresh interpreter (what ``python -m kramers solve`` reports as its
    seconds: lazy imports included), current and previous path alternately, ``reps`` each."""
    import json
    import subprocess
    import sys

    out = {"current": [], "previous": []}
    for _ in range(reps):
        for path in out:
            r = subprocess.run([sys.executable, "-c", _FRESH, path, str(g), str(nu), str(tol)],
                               capture_output=True, text=True, check=True)
            out[path].append(json.loads(r.stdout.strip().splitlines()[-1]))
    return {"g": g, "nu": nu, "tol": tol, "runs": reps, "dofs": out["current"][0]["dofs"],
            "seconds": statistics.median(d["seconds"] for d in out["current"]),
            "seconds_previous": statistics.median(d["seconds"] for d in out["previous"])}


def run(png: str = "fem_bench.png", quick: bool = False) -> dict:
    rows, summary = [], {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for g, nu in CASES + TOL_ONLY_CASES:
            # factored methods use the solver's own domain choice (the ellipse at |g| > 2 nu);
            # the plain ones the disk; both truncate below 1e-12 of the mass and of <q^2>
            domain = "ellipse" if (nu > 0 and fem._strong_shear(g, nu)) else "disk"
            R = fem.choose_radius(g, nu, 1e-12, moment_order=2)
            ref, ref_moments, ref_acc, ref_name = _reference(g, nu, R, domain)
            summary[f"{g:g},{nu:g}"] = {"radius": R, "reference": ref_name,
                                        "reference_accuracy": ref_acc}
            for tol in TOLS[(g, nu)]:
                rows.append(_tol_row(g, nu, tol, ref, ref_moments))
            if (g, nu) in CASES:
                rows += _method_rows(g, nu, R, domain, ref, quick)
    fresh = [_fresh_process_row(g, nu, tol) for g, nu, tol in FRESH]
    for key in summary:
        summary[key].update(_summarise(rows, *map(float, key.split(","))))
    table = _table(rows, summary, fresh)
    path = _plot(rows, png)
    return {"table": table, "rows": rows, "summary": summary, "fresh_process": fresh,
            "png": str(path)}


def _reference(g, nu, R, domain):
    """(reference f, its moments, its accuracy, its name): the closed form at g = 0, else a fine
    factored P8 solve checked against a second, coarser fine solve (P4 references of 187k dofs
    were good to only 2e-7 at (10, 1))."""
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
    ref = fem.solve(g=g, nu=nu, h_max=h1, grading=g1, **kw)
    ref2 = fem.solve(g=g, nu=nu, h_max=h2, grading=g2, **kw)
    acc = fem.relative_l2_difference(ref2, ref)
    name = f"factored P8, {ref.dofs} dofs ({time.perf_counter() - t0:.1f} s with its check)"
    return ref, ref.summary_moments(), acc, name


def _method_rows(g, nu, R, domain, ref, quick) -> list[dict]:
    """Every method of METHODS on its fixed meshes (the baseline among them)."""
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
            if kw.get("mesh") == "uniform":  # ~20 (R/h)^2 P1 dofs; keep below ~3e5
                per = 20 * (1 if kw["order"] == 1 else 4)
                if per * (R / kw["h_max"]) ** 2 > (4e4 if quick else 3e5) or last_dt > 8.0:
                    rows.append(row | {"note": "skipped: too many dofs or too slow"})
                    continue
            try:
                s, dt = _timed_solve(g, nu, R, dom, kw)
            except Exception as e:  # noqa: BLE001 - a failed method is a bench result
                rows.append(row | {"note": f"failed: {e}"})
                continue
            last_dt = dt
            rows.append(row | {"dofs": int(s.dofs), "seconds": dt,
                               "error": fem.relative_l2_difference(s, ref),
                               "min_f_over_max": s.min_f / s.max_f})
    return rows


def _summarise(rows, g, nu) -> dict:
    """Speed ratios at equal error against the baseline, the solve(tol) rows, time to 1e-8."""
    out = {}
    sel = [r for r in rows if r["g"] == g and r["nu"] == nu and math.isfinite(r["error"])]
    base = [r for r in sel if r["method"].startswith("baseline")]
    ours = [r for r in sel if "factored" in r["method"]]
    b = min(base, key=lambda r: r["error"]) if base else None
    out["solve_tol"] = [
        {k: r[k] for k in ("tol", "seconds", "seconds_previous", "dofs", "error", "estimate",
                           "moment_error", "converged")}
        | {"speedup_vs_baseline_best": b["seconds"] / r["seconds"] if b and r["error"] <= b["error"]
           else math.nan}
        for r in sel if r["method"].startswith("solve(")]
    ok = [r for r in ours if b and r["error"] <= b["error"]]
    if ok:
        f = min(ok, key=lambda r: r["seconds"])
        out["speedup_at_baseline_best_error"] = b["seconds"] / f["seconds"]
        out["baseline_best"] = {k: b[k] for k in ("error", "seconds", "dofs")}
        out["fastest_at_that_error"] = {k: f[k] for k in ("method", "error", "seconds", "dofs")}
    hit = [r for r in ours if r["error"] <= 1e-8]
    out["fastest_to_1e-8"] = ({k: min(hit, key=lambda r: r["seconds"])[k] for k in
                               ("method", "error", "seconds", "dofs")} if hit else None)
    out["best_error"] = min((r["error"] for r in ours + [r for r in sel if r["method"].startswith(
        "solve(")]), default=math.nan)  # the tol-only cases have no fixed-mesh rows
    return out


def _table(rows, summary, fresh=()) -> str:
    out = ["solve(tol=...) as users call it: the current code path and the previous one "
           "(fem.previous_path(): same meshes and answers on the disk; on the ellipse (|g| > 2 nu; "
           "the previous version: >= 6 nu), the previous mesh, its dofs and error in brackets) run "
           "alternately, medians of the runs",
           f"{'g':>4} {'nu':>3}  {'method':<27} {'dofs':>7} {'current':>8} {'previous':>8} {'ratio':>5} "
           f"{'rel L2 error':>12}  estimate (x the true error), moments' true error"]
    for r in rows:
        if r["method"].startswith("solve("):
            out.append(f"{r['g']:>4g} {r['nu']:>3g}  {r['method']:<27} {r['dofs']:>7d} "
                       f"{r['seconds']:>8.3f} {r['seconds_previous']:>8.3f} "
                       f"{r['seconds_previous'] / r['seconds']:>5.2f} {r['error']:>12.2e}  "
                       f"{r['estimate']:.2e} ({r['estimate'] / r['error']:.2g}x), "
                       f"{r['moment_error']:.1e}" + (f"  {r['note']}" if r["note"] else "")
                       + (f"  [previous path: {r['dofs_previous']} dofs, error {r['error_previous']:.2e}]"
                          if abs(math.log(r["error_previous"] / r["error"])) > math.log(1.5) else ""))
    for f in fresh:
        out.append(f"{f['g']:>4g} {f['nu']:>3g}  {'first solve, fresh process':<27} {f['dofs']:>7d} "
                   f"{f['seconds']:>8.3f} {f['seconds_previous']:>8.3f} "
                   f"{f['seconds_previous'] / f['seconds']:>5.2f}  (python -m kramers solve --g "
                   f"{f['g']:g} --nu {f['nu']:g} --tol {f['tol']:.0e}: its reported seconds)")
    out += ["", "methods on fixed meshes (no estimate, no adaptation; best of two runs below 1 s), "
            "the naive baseline among them",
            f"{'g':>4} {'nu':>3}  {'method':<27} {'scale':>5} {'dofs':>7} {'seconds':>8} "
            f"{'rel L2 error':>12} {'min f/max f':>11}"]
    for r in rows:
        if r["method"].startswith("solve("):
            continue
        out.append(f"{r['g']:>4g} {r['nu']:>3g}  {r['method']:<27} {r['scale']:>5g} {r['dofs']:>7d} "
                   f"{r['seconds']:>8.3f} {r['error']:>12.2e} {r.get('min_f_over_max', math.nan):>11.1e}"
                   + (f"  {r['note']}" if r["note"] else ""))
    out.append("")
    for k, s in summary.items():
        line = f"(g, nu) = ({k}): R = {s['radius']:.2f}, reference {s['reference']}"
        if s["reference_accuracy"]:
            line += f", its distance to a coarser fine solve {s['reference_accuracy']:.1e}"
        out.append(line)
        if "speedup_at_baseline_best_error" in s:
            b, f = s["baseline_best"], s["fastest_at_that_error"]
            out.append(f"   baseline best {b['error']:.2e} in {b['seconds']:.2f} s; {f['method']} "
                       f"{f['error']:.2e} in {f['seconds']:.3f} s: "
                       f"{s['speedup_at_baseline_best_error']:.0f}x less time")
        for t in s.get("solve_tol", []):
            sp = t["speedup_vs_baseline_best"]
            out.append(f"   solve(tol={t['tol']:.0e}): {t['seconds']:.3f} s (previous path "
                       f"{t['seconds_previous']:.3f} s), {t['dofs']} dofs, true error "
                       f"{t['error']:.2e}, estimate {t['estimate']:.2e}, moments {t['moment_error']:.1e}"
                       + (f"; {sp:.2g}x the speed of the baseline's best" if math.isfinite(sp) else ""))
        if tuple(map(float, k.split(","))) in TOL_ONLY_CASES:
            continue  # no fixed-mesh rows there
        f8 = s["fastest_to_1e-8"]
        out.append("   rel. L2 error <= 1e-8 on a fixed mesh: " + (
            f"{f8['method']} in {f8['seconds']:.3f} s ({f8['dofs']} dofs)" if f8 else
            f"not reached (best {s['best_error']:.1e})"))
    return "\n".join(out)


def _plot(rows, png):
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CASES), figsize=(5 * len(CASES), 4.2), squeeze=False)
    for ax, (g, nu) in zip(axes[0], CASES, strict=True):
        for i, name in enumerate(METHODS):  # one colour per method in every panel
            sel = [r for r in rows if r["g"] == g and r["nu"] == nu and r["method"] == name
                   and math.isfinite(r["error"]) and r["error"] > 0]
            if sel:
                ax.loglog([r["seconds"] for r in sel], [r["error"] for r in sel], "o-",
                          color=f"C{i}", label=name, lw=2 if name.startswith("baseline") else 1)
        sel = [r for r in rows if r["g"] == g and r["nu"] == nu and r["method"].startswith("solve(")
               and math.isfinite(r["error"]) and r["error"] > 0]
        if sel:
            ax.loglog([r["seconds_previous"] for r in sel], [r["error_previous"] for r in sel], "*",
                      color="0.6", ms=9, mfc="none", label="solve(tol=...), previous code path")
            for r in sel:  # each tol: previous -> current
                ax.plot([r["seconds_previous"], r["seconds"]], [r["error_previous"], r["error"]],
                        color="0.6", lw=0.8)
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
