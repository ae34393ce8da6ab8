"""The benchmark of ``python -m langevin bench``: speed against error of the schemes, side by side in one run.

Measured at g = nu = 0, where the truth is exact (<q^2> = 6) and the bias of each scheme's
stationary <q^2> is known without sampling noise from the exact discrete chain
(:mod:`langevin.chain`). For each scheme and step size a short Monte Carlo run gives the wall
time per tracer-step and the standard error per sqrt(second) of the plain and of the
control-variate estimator; the error after t seconds is then |bias| + 2 SE(t), SE(t) =
s1 / sqrt(t). The table lists the time to reach a relative error of 1e-3 (1e-3 of the truth,
i.e. 6e-3 in <q^2>), and one verification run of the best configuration checks that claim
directly. Speed: tracer-steps/s of each kernel on 1 and 2 threads, the ziggurat against the
Box-Muller normals and the naive numba Euler-Maruyama with np.random (the
baseline), in the same run. The machine is shared: only ratios within one run mean much.

Each run's result is also a record (JSON, :func:`write_record`), and the table prints this run's
speeds and biases beside those of the committed record ``docs/benchmarks/langevin.json``
(:data:`RECORD`), the baseline of the last release.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from langevin import _kernels
from langevin.chain import stationary_chain_moments
from langevin.ensemble import Save, integrate
from powdershear import atomic_write_bytes, atomic_write_json, result_metadata

__all__ = ["run_bench", "table", "write_record", "load_record", "compare", "RECORD"]

TARGET = 1e-3
#: the committed record of the last release's bench run (the baseline a new run is printed beside)
RECORD = Path(__file__).resolve().parents[1] / "docs" / "benchmarks" / "langevin.json"


def write_record(path: str | Path, res: dict) -> Path:
    """Write the result of :func:`run_bench` as a JSON record (atomic)."""
    rec = {k: res[k] for k in ("speed_tracer_steps_per_s", "normal_pair_ns", "rows", "verification",
                               "target_relative_error", "seconds", "quick")}
    rec["kind"] = "langevin bench"
    rec["machine"] = result_metadata()
    return atomic_write_json(path, rec)


def load_record(path: str | Path) -> dict | None:
    """A record written by :func:`write_record`, or None if there is none."""
    p = Path(path)
    return json.loads(p.read_text()) if p.is_file() else None


def compare(res: dict, base: dict, name: str = "the recorded run") -> str:
    """This run's speeds and biases beside those of ``base`` (a record), row by row."""
    lines = [f"beside {name} ({'quick' if base.get('quick') else 'full'} run):",
             f"  {'kernel':<40}{'now':>10}{'recorded':>10}{'ratio':>7}"]
    for k, v in res["speed_tracer_steps_per_s"].items():
        old = base.get("speed_tracer_steps_per_s", {}).get(k)
        if old:
            lines.append(f"  {k:<40}{v:10.3g}{old:10.3g}{v / old:7.2f}")
    oldrows = {(r["scheme"], r["dt"]): r for r in base.get("rows", [])}
    lines.append(f"  {'scheme, dt':<40}{'bias now':>10}{'recorded':>10}")
    for r in res["rows"]:
        o = oldrows.get((r["scheme"], r["dt"]))
        if o is not None:
            lines.append(f"  {r['scheme'] + ', ' + format(r['dt'], 'g'):<40}{r['rel_bias_q2']:10.2e}"
                         f"{o['rel_bias_q2']:10.2e}")
    return "\n".join(lines)


def _speed(kernel, reps: int = 3) -> float:
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        kernel()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def run_bench(quick: bool = False, png: str | Path | None = None, seed: int = 0) -> dict:
    import numba

    t_start = time.perf_counter()
    n_tr = 20000 if not quick else 4000
    dts = (0.4, 0.2, 0.1, 0.05) if not quick else (0.4, 0.2)
    schemes = ("em", "lie", "strang")
    threads0 = numba.get_num_threads()

    # ---- speed ---------------------------------------------------------------------------
    speed = {}
    n_sp = 20000 if not quick else 5000
    st = 500 if not quick else 200
    for nt in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
        numba.set_num_threads(nt)
        try:
            for sch in schemes:
                r = [integrate({"g": 0.0}, sch, tracers=n_sp, steps=st, dt=0.1, seed=seed,
                               burn_in=0, warn=False, save=Save(histograms=False))
                     for _ in range(3)]
                speed[f"{sch}, {nt} thread(s)"] = float(np.median([x.tracer_steps_per_s
                                                                    for x in r]))
            r = [integrate({"g": 0.0}, "strang", tracers=n_sp, steps=st, dt=0.1, seed=seed,
                           burn_in=0, warn=False) for _ in range(3)]
            speed[f"strang + histograms, {nt} thread(s)"] = float(np.median(
                [x.tracer_steps_per_s for x in r]))
            _kernels.naive_em_baseline(np.zeros(2), np.zeros(2), 0.1, 0.0, 2)
            t = _speed(lambda: _kernels.naive_em_baseline(np.zeros(n_sp), np.zeros(n_sp), 0.1,
                                                          0.0, st))
            speed[f"baseline EM np.random, {nt} thread(s)"] = n_sp * st / t
        finally:
            numba.set_num_threads(threads0)
    stream = np.zeros((1, 2), dtype=np.uint64)
    _kernels.seed_streams(seed, 0, stream)
    npair = 2_000_000 if not quick else 200_000
    _kernels.draw_normals(stream, 10)
    _kernels.draw_normals_box_muller(stream, 10)
    rng_ns = {"ziggurat": _speed(lambda: _kernels.draw_normals(stream, npair)) / npair * 1e9,
              "box_muller": _speed(lambda: _kernels.draw_normals_box_muller(stream, npair))
              / npair * 1e9}

    # ---- error against time ---------------------------------------------------------------
    rows = []
    for sch in schemes:
        for dt in dts:
            ch = stationary_chain_moments(dt, sch, k=2)
            steps = int(round((40.0 if not quick else 20.0) / dt))
            r = integrate({"g": 0.0}, sch, tracers=n_tr, steps=steps, dt=dt, seed=seed + 1,
                          burn_in=0, warn=False, save=Save(histograms=False))
            wall = r.seconds
            row = {"scheme": r.scheme, "dt": dt, "bias_q2": ch["mean_q2"] - 6.0,
                   "rel_bias_q2": (ch["mean_q2"] - 6.0) / 6.0,
                   "bias_abs_q": ch["mean_abs_q"] - 2.0,
                   "tracer_steps_per_s": r.tracer_steps_per_s}
            beta = r.statistics["mean_q2_cv"]["beta"]
            row["bias_q2_cv"] = row["bias_q2"] - beta * row["bias_abs_q"]
            for est, key in (("plain", "mean_q2"), ("cv", "mean_q2_cv")):
                s1 = r.moments[key + "_stderr"] * math.sqrt(wall)
                b = abs(row["bias_q2"] if est == "plain" else row["bias_q2_cv"])
                room = TARGET * 6.0 - b
                row[f"se_sqrt_s_{est}"] = s1
                row[f"seconds_to_1e-3_{est}"] = (2 * s1 / room) ** 2 if room > 0 else math.inf
                # MC check of the chain's bias (5 sigma)
                row[f"mc_{est}"] = r.moments[key]
                row[f"mc_{est}_stderr"] = r.moments[key + "_stderr"]
            rows.append(row)

    # ---- verification of the best configuration -------------------------------------------
    best = min(rows, key=lambda x: min(x["seconds_to_1e-3_plain"], x["seconds_to_1e-3_cv"]))
    est = "cv" if best["seconds_to_1e-3_cv"] <= best["seconds_to_1e-3_plain"] else "plain"
    t_need = best[f"seconds_to_1e-3_{est}"]
    verify = {"scheme": best["scheme"], "dt": best["dt"], "estimator": est,
              "predicted_seconds": t_need}
    if math.isfinite(t_need) and t_need < (60 if not quick else 5):
        rate = best["tracer_steps_per_s"]
        total = 1.3 * t_need * rate
        n_v = 50000 if not quick else 5000
        steps = max(64, int(total / n_v))
        r = integrate({"g": 0.0}, best["scheme"], tracers=n_v, steps=steps, dt=best["dt"],
                      seed=seed + 2, burn_in=0, warn=False, save=Save(histograms=False))
        key = "mean_q2_cv" if est == "cv" else "mean_q2"
        err = abs(r.moments[key] - 6.0)
        verify.update({"seconds": r.seconds, "tracers": n_v, "steps": steps,
                       "estimate": r.moments[key], "stderr": r.moments[key + "_stderr"],
                       "abs_error": err, "bias_plus_2se": abs(best["bias_q2" if est == "plain"
                                                                   else "bias_q2_cv"])
                       + 2 * r.moments[key + "_stderr"],
                       "tracer_steps_per_s": r.tracer_steps_per_s})
    out = {"speed_tracer_steps_per_s": speed, "normal_pair_ns": rng_ns, "rows": rows,
           "verification": verify, "target_relative_error": TARGET,
           "seconds": time.perf_counter() - t_start, "quick": bool(quick)}
    base = load_record(RECORD)
    out["baseline"] = (compare(out, base, str(RECORD)) if base is not None
                       else f"no recorded baseline ({RECORD} not found)")
    if png is not None:
        out["png"] = str(_plot(rows, Path(png)))
    return out


def _plot(rows: list[dict], path: Path) -> Path:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    t = np.logspace(-2, 3, 200)
    colors = {"EulerMaruyama": "tab:red", "LieSplitting": "tab:orange",
              "ExactSplitting": "tab:blue"}
    dts = sorted({r["dt"] for r in rows})
    styles = dict(zip(dts, ["-", "--", "-.", ":", (0, (1, 3))], strict=False))
    for ax, est in zip(axes, ("plain", "cv"), strict=True):
        for r in rows:
            b = abs(r["bias_q2"] if est == "plain" else r["bias_q2_cv"]) / 6.0
            err = b + 2 * r[f"se_sqrt_s_{est}"] / np.sqrt(t) / 6.0
            ax.loglog(t, err, color=colors[r["scheme"]], ls=styles[r["dt"]],
                      label=f"{r['scheme']} dt={r['dt']:g}")
        ax.axhline(TARGET, color="k", lw=0.8)
        ax.axvline(5.0, color="k", lw=0.8, ls=":")
        ax.set_xlabel("wall time [s] (this machine, this run)")
        ax.set_title("<q^2>, " + ("plain time average" if est == "plain" else
                                  "energy-balance control variate"))
        ax.set_ylim(1e-4, 1.0)
    axes[0].set_ylabel("relative error |bias| + 2 SE of <q^2>")
    axes[1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def table(res: dict) -> str:
    """The result of :func:`run_bench` as text."""
    lines = ["speed (tracer-steps/s, median of 3; the machine is shared):"]
    for k, v in res["speed_tracer_steps_per_s"].items():
        lines.append(f"  {k:<40} {v:10.3g}")
    lines.append("normal pair: ziggurat {ziggurat:.1f} ns, Box-Muller {box_muller:.1f} ns".format(
        **res["normal_pair_ns"]))
    lines.append("")
    lines.append(f"{'scheme':<15}{'dt':>6}{'rel bias <q2>':>15}{'MC <q2>':>18}{'steps/s':>10}"
                 f"{'t(1e-3) plain':>15}{'t(1e-3) cv':>12}")
    for r in res["rows"]:
        mc = f"{r['mc_plain']:.4f}+-{r['mc_plain_stderr']:.4f}"
        lines.append(f"{r['scheme']:<15}{r['dt']:>6g}{r['rel_bias_q2']:>15.2e}{mc:>18}"
                     f"{r['tracer_steps_per_s']:>10.3g}{r['seconds_to_1e-3_plain']:>15.3g}"
                     f"{r['seconds_to_1e-3_cv']:>12.3g}")
    v = res["verification"]
    lines.append("")
    lines.append(f"verification: {v['scheme']} dt={v['dt']:g} ({v['estimator']} estimator), "
                 f"predicted {v['predicted_seconds']:.3g} s")
    if "seconds" in v:
        lines.append(f"  ran {v['seconds']:.3g} s: <q^2> = {v['estimate']:.5f} +- {v['stderr']:.5f}"
                     f", |error| = {v['abs_error']:.2e}, bias + 2 SE = {v['bias_plus_2se']:.2e} "
                     f"(target {TARGET * 6:.1e})")
    if res.get("baseline"):
        lines += ["", res["baseline"]]
    if "png" in res:
        lines.append(f"plot: {res['png']}")
    if "record" in res:
        lines.append(f"record: {res['record']}")
    return "\n".join(lines)
