"""The report's page and figures (md.jobs.report): report.md, index.html and the PNGs.

The page opens with the measurement window of every seed and the per-seed main-slab numbers
beside the pooled ones, before any model is fitted; then the MD, the fits, the agreement of
each prediction (chi^2 with the block covariance of md.analysis.covariance) and the speed of
each solver.
"""

from __future__ import annotations

import html
import io
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from md.analysis.joint import FLOOR_COUNTS
from md.analysis.series import SERIES
from powdershear import atomic_write_bytes, atomic_write_text

__all__ = ["figures", "series_figure", "savefig", "speed_table", "page", "window_lines", "joint_lines"]


def _subplots(nrows, ncols, figsize):
    # a Figure without pyplot: no global backend state, nothing to close
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols)

def figures(out: Path, frames, ana: dict, cmp: dict) -> dict:
    files = {}
    f = frames[-1]
    fig, axs = _subplots(1, 2, figsize=(9, 4.2))
    for ax, (i, j, lab) in zip(axs, ((1, 2, "y (flow)"), (0, 2, "x (vorticity)")), strict=True):
        ax.scatter(f.positions[:, i], f.positions[:, j], s=2, c=f.positions[:, 2], cmap="viridis")
        ax.set_xlabel(lab)
        ax.set_ylabel("z (gradient)")
        ax.set_aspect("equal")
    fig.suptitle(f"t = {f.time:.1f} t0, phase: {ana['phase']}")
    files["snapshot"] = savefig(fig, out / "snapshot.png")
    pr = ana["profiles"]
    fig, axs = _subplots(1, 3, figsize=(12, 3.6))
    z = pr.bin_centers
    for ax, (val, err, lab) in zip(axs, ((pr.density, pr.density_stderr, "n*(z)"),
                                         (pr.velocity[:, 1] if pr.velocity.ndim == 2 else pr.velocity,
                                          pr.velocity_stderr[:, 1] if pr.velocity_stderr.ndim == 2
                                          else pr.velocity_stderr, "v_y(z)"),
                                         (pr.temperature, pr.temperature_stderr, "T(z)")),
                                   strict=True):
        ax.errorbar(z, val, yerr=err, fmt=".-", ms=3)
        ax.set_xlabel("z - z_cluster")
        ax.set_ylabel(lab)
    files["profiles"] = savefig(fig, out / "profiles.png")
    fig, axs = _subplots(1, 2, figsize=(10, 4))
    for ax, axis in zip(axs, ("y", "z"), strict=True):
        d = cmp["vdf"][axis]
        use = d["used"]
        ax.errorbar(d["u"][use], d["measured"][use], yerr=d["stderr"][use], fmt="k.", label="MD")
        for name, st in zip(cmp["names"], ("-", "--", "-.", ":"), strict=False):
            ax.plot(d["u"], np.maximum(d[name], 1e-8), st, label=name)
        ax.set_yscale("log")
        ax.set_ylim(1e-4, None)
        ax.set_xlabel(f"u_{axis}")
        ax.set_ylabel(f"P(u_{axis})")
        ax.legend(fontsize=8)
    files["vdf"] = savefig(fig, out / "vdf.png")
    mo = cmp["moments"]
    th = np.degrees(mo["theta"])
    fig, axs = _subplots(1, 3, figsize=(13, 3.8))
    for ax, n in zip(axs, (2, 3, 4), strict=True):
        for axis, mk in (("y", "o"), ("z", "^")):
            key = f"{axis}{n}"
            ax.errorbar(th, mo["measured"][key], yerr=mo["stderr"][key], fmt=mk, ms=3,
                        label=f"MD {axis}'", mfc="none")
            for name, st in zip(cmp["names"], ("-", "--", "-.", ":"), strict=False):
                ax.plot(th, mo["predicted"][name][key], st, lw=1, label=f"{name} {axis}'")
        ax.set_xlabel("theta [deg]")
        ax.set_ylabel(f"<u'^{n}>")
    axs[0].legend(fontsize=6, ncol=2)
    files["moments"] = savefig(fig, out / "moments.png")
    return files


def savefig(fig, path: Path) -> str:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())
    return path.name


def speed_table(md_sum: dict, th: dict) -> list[dict]:
    fem, lan = th["fem"], th["langevin"]
    mq2 = lan.statistics.get("mean_q2", {}) if isinstance(lan.statistics, dict) else {}
    fa = th["fits"]["first-order"]
    return [
        {"solver": "MD (md.engine)", "speed": md_sum["atom_steps_per_s"], "speed_unit": "atom-steps/s",
         "seconds": md_sum["timings"].get("run_seconds"),
         "error": md_sum["energy_budget_residual"], "error_kind": "relative energy-budget residual"},
        {"solver": "FEM (kramers.fem.AffineSolver)", "speed": fem.dofs, "speed_unit": "dofs",
         "seconds": th["fem_seconds"], "error": 2e-4,
         "error_kind": "relative error of <q_y^4> against the adaptive solver (md.analysis.models)"},
        {"solver": "Langevin (langevin)", "speed": lan.tracer_steps_per_s, "speed_unit": "tracer-steps/s",
         "seconds": th["langevin_seconds"],
         "error": (mq2.get("stderr", math.nan) / mq2.get("mean", math.nan)) if mq2 else math.nan,
         "error_kind": "relative standard error of <q^2>"},
        {"solver": "analytic (kramers.analytic)", "speed": 101 / th["analytic_seconds"],
         "speed_unit": "marginal points/s",
         "seconds": th["analytic_seconds"], "error": abs(fa.g) ** 2 + abs(fa.a) ** 2,
         "error_kind": "truncation O(g^2 + a^2)"},
    ]


def _f(v, spec: str = ".3g") -> str:
    """Format a number of the summary (None stands for a non-finite value)."""
    return "n/a" if v is None else format(v, spec)


def protocol_line(s: dict) -> str:
    """How the MD ran: placement, onset, WCA time, the seeds and the run lengths."""
    p = s.get("protocol") or {}
    seeds = p.get("seeds") or []
    runs = ", ".join(f"seed {d['seed']}: {_f(d.get('run_time_t0'), '.4g')} t0"
                     + (" (stopped when steady)" if d.get("stopped_early") else " (cap)")
                     for d in seeds)
    return (f"Protocol: {p.get('placement')} placement, WCA {_f(p.get('equilibration_time_t0'), 'g')}"
            f" t0, {p.get('onset')} onset, a frame sampled every {_f(p.get('sample_every_t0'), 'g')} t0 "
            f"(written every {_f(p.get('frame_every_t0'), 'g')} t0), cap "
            f"{_f(p.get('max_time_t0'), 'g')} t0; {runs}; {p.get('analysed_frames')} frames analysed "
            f"from {p.get('steady_seeds')} steady seed(s).")


def theory_lines(s: dict) -> list[str]:
    """The fitted parameters of every model, the agreement table, the drag and the per-slab table."""
    fits = s["fit"].get("fits") or {}
    lines = ["Each forward model is fitted on its own (md.analysis.analyse_interface) and each "
             "prediction is drawn with its own parameters. first-order: the paper's solution "
             "(kramers.analytic); fem: the full equation (kramers.fem, nonlinear in g, gradient "
             "source a, drag nu) on |q| <= 20; '-vdf' fits P(u_y) and P(u_z) jointly instead of the "
             "moments; '+drag' frees nu. The Langevin ensemble runs at the (g, nu) of the FEM fit "
             "with drag; it has no gradient source (a = 0).", "",
             "| fit | kappa | g | a | psi | nu | chi2/dof (dof) | converged | seconds |",
             "|---|---|---|---|---|---|---|---|---|"]
    for k, f in fits.items():
        nu = "0 (held)" if f.get("nu_err") is None else f"{_f(f['nu'], '.3g')} +- {_f(f['nu_err'], '.2g')}"
        conv = {True: "yes", None: "-"}.get(f.get("converged"), f"**no**: {f.get('reason')} (not a result)")
        lines.append(f"| {k} | {_f(f['kappa'], '.4g')} +- {_f(f['kappa_err'], '.2g')} | "
                     f"{_f(f['g'], '.3g')} +- {_f(f.get('g_err'), '.2g')} | {_f(f['a'], '.3g')} | "
                     f"{_f(f['psi'], '.3g')} +- {_f(f['psi_err'], '.2g')} | {nu} | "
                     f"{_f(f['chi2_dof'])} ({f['dof']}) | {conv} | {_f(f.get('seconds'))} |")
    drag = s.get("drag") or {}
    if drag:
        lines += [""]
        for kind, d in drag.items():
            lines.append(f"Drag, {kind} fit: nu = {_f(d['nu'], '.3g')} +- {_f(d['nu_err'], '.2g')}; "
                         f"chi2 {_f(d['chi2_without'], '.4g')} ({d['dof_without']} dof) without, "
                         f"{_f(d['chi2_with'], '.4g')} ({d['dof_with']} dof) with: delta chi2 = "
                         f"{_f(d['delta_chi2'], '.4g')}.")
    ag = s["agreement"]
    names = list(ag.get("predictions") or ("analytic", "fem", "langevin"))
    cv = ag.get("covariance") or {}
    lines += ["", "## Agreement (main slab)", "",
              "chi^2 per point with the block covariance of the pooled steady windows "
              f"({_f(cv.get('blocks'), 'g')} blocks over time and seeds; shrinkage toward the "
              f"diagonal {_f(cv.get('shrinkage_y'), '.2g')} for P(u_y), "
              f"{_f(cv.get('shrinkage_z'), '.2g')} for P(u_z), "
              f"{_f(cv.get('shrinkage_moments'), '.2g')} for the moments): P(u_y), P(u_z) on the bins "
              "with >= 10 counts; moments of order n on the n + 1 Cartesian moments "
              "<u_y^a u_z^b>, a + b = n (the rotated curves are linear images of them).", "",
              "| quantity | " + " | ".join(names) + " |",
              "|" + "---|" * (len(names) + 1)]
    for axis in ("y", "z"):
        lines.append(f"| chi2/dof P(u_{axis}) | " + " | ".join(
            _f(ag["vdf_chi2_per_dof"].get(f"{n}_{axis}")) for n in names) + " |")
    for n in (2, 3, 4):
        lines.append(f"| chi2/dof moments order {n} | " + " | ".join(
            _f(ag["moments_chi2_per_dof"].get(f"{m}_order{n}")) for m in names) + " |")
    lines += [""] + [f"* {n}: {ag['predictions'][n]}" for n in names if ag.get("predictions")]
    fd = ((s.get("fit") or {}).get("fits") or {}).get("fem-vdf+drag") or {}
    lan_joint = "joint" in str((s.get("theory") or {}).get("langevin_source", ""))
    cols = [c for c in ("fem_drag", "langevin") if c in names and not (c == "langevin" and lan_joint)]
    if fd.get("converged") is False and cols:
        what = " and ".join(cols)
        lines += ["", f"The {what} column{'s come' if len(cols) > 1 else ' comes'} from the fit "
                  f"fem-vdf+drag, which {fd.get('reason', 'did not converge')}: not a result (the "
                  "joint fit with drag below is the converged one)."]
    ps = s.get("per_slab") or []
    if ps:
        lines += ["", "## Per slab (s = distance from the interface, > 0 gas)", "",
                  "chi2/dof of P(u_y), P(u_z) (per used bin) and of the moments of order 2, 3, 4 "
                  "(full covariance per order). first-order: the paper's model fitted to the slab's "
                  "moments; fem-vdf+drag (when listed): the full equation with drag fitted to the "
                  "slab's P(u_y), P(u_z); spatial: tracers moving through the measured profiles (one "
                  "closure for all slabs, no per-slab parameters; langevin.profile). The FEM with "
                  "drag per slab is fitted to the joint P(u_y, u_z) (the joint section below).", "",
                  "| slab | samples | blocks | model | P(u_y) | P(u_z) | mom. 2 | mom. 3 | mom. 4 |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for row in ps:
            for m, d in row.get("models", {}).items():
                lines.append(f"| [{row['slab'][0]:g}, {row['slab'][1]:g}) | {row['samples']} | "
                             f"{row['blocks']} | {m} | {_f(d.get('P(u_y)'))} | {_f(d.get('P(u_z)'))} | "
                             f"{_f(d.get('moments2'))} | {_f(d.get('moments3'))} | {_f(d.get('moments4'))} |")
    return lines


def page(out: Path, summary: dict, files: dict) -> None:
    s = summary
    seeds = ", ".join(str(x) for x in s["meta"].get("seeds", [s["meta"]["seed"]]))
    lines = [f"# powdershear report: {s['scene_name']}", "",
             f"toolkit {s['meta']['toolkit_version']}, seeds {seeds}, size {s['size']}, "
             f"start {s['start']}, total {s['timings']['total_seconds']:.1f} s", ""]
    lines += window_lines(s)
    lines += ["## MD", "",
              f"N = {s['md']['N']}, {s['md']['steps']} sheared steps in all seeds (longest "
              f"t = {s['md']['time']:.1f} t0), {_f(s['md']['atom_steps_per_s'])} atom-steps/s per "
              f"seed, energy-budget residual {_f(s['md']['energy_budget_residual'], '.2e')} (worst "
              "seed).", "",
              protocol_line(s), "",
              *([f"**Fit refused**: {s['fit_refused']}.", ""] if s.get("fit_refused") else []),
              f"Phase: **{s['analysis']['phase']}** (agreement over frames "
              f"{s['analysis']['phase_agreement']:.2f}; {s['analysis']['phase_reason']}).", "",
              f"![snapshot]({files['snapshot']})", "", f"![profiles]({files['profiles']})", "",
              "## Tracer model", "", f"Parameters from: {s['fit']['source']}.", ""]
    lines += theory_lines(s)
    lines += joint_lines(s)
    lines += ["", f"![vdf]({files['vdf']})", "", f"![moments]({files['moments']})", "",
              "## Speed against error", "", "| solver | speed | seconds | error | error measure |",
              "|---|---|---|---|---|"]
    for r in s["speed_vs_error"]:
        lines.append(f"| {r['solver']} | {_f(r['speed'])} {r['speed_unit']} | {_f(r['seconds'])} | "
                     f"{_f(r['error'], '.2e')} | {r['error_kind']} |")
    fse = s.get("fit_speed_vs_error") or []
    if fse:
        lines += ["", "Fits: seconds against the relative parameter uncertainty (this machine, "
                  "shared):", "", "| fit | seconds | FEM solves | rel. err. kappa | rel. err. g | "
                  "chi2/dof |", "|---|---|---|---|---|---|"]
        for r in fse:
            lines.append(f"| {r['fit']} | {_f(r['seconds'])} | {r['solves']} | "
                         f"{_f(r['relative_error_kappa'], '.2g')} | {_f(r['relative_error_g'], '.2g')} | "
                         f"{_f(r['chi2_dof'])} |")
    md = "\n".join(lines) + "\n"
    atomic_write_text(out / "report.md", md)
    body = []
    for ln in lines:
        if ln.startswith("# "):
            body.append(f"<h1>{html.escape(ln[2:])}</h1>")
        elif ln.startswith("## "):
            body.append(f"<h2>{html.escape(ln[3:])}</h2>")
        elif ln.startswith("!["):
            src = ln[ln.index("(") + 1:-1]
            body.append(f'<p><img src="{html.escape(src)}" style="max-width:100%"></p>')
        elif ln.startswith("|---"):
            continue
        elif ln.startswith("|"):
            cells = [html.escape(c.strip()) for c in ln.strip("|").split("|")]
            body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        elif ln:
            body.append(f"<p>{html.escape(ln).replace('**', '')}</p>")
    text = "\n".join(body)
    text = text.replace("</p>\n<tr>", "</p>\n<table border=1 cellpadding=3><tr>")
    text = close_tables(text)
    atomic_write_text(out / "index.html", "<!doctype html><meta charset=utf-8><title>powdershear "
                      "report</title><body style='font-family:sans-serif;max-width:1100px'>\n"
                      + text + "\n</body>\n")


def close_tables(text: str) -> str:
    out, in_table = [], False
    for ln in text.split("\n"):
        is_row = ln.startswith("<tr>") or ln.startswith("<table")
        if is_row and not in_table and not ln.startswith("<table"):
            ln = "<table border=1 cellpadding=3>" + ln
        if ln.startswith("<table") or is_row:
            in_table = True
        elif in_table:
            out.append("</table>")
            in_table = False
        out.append(ln)
    if in_table:
        out.append("</table>")
    return "\n".join(out)




_SERIES_LABELS = {"dense_density": "dense-phase density", "gas_density": "gas density",
                  "gas_temperature": "gas T_yy", "potential_energy_per_particle": "U/N"}


def series_figure(out: Path, seeds: list[dict]) -> str:
    """The four series of the steady-window rule against time, one line per seed, each seed's
    window shaded in its colour (``seeds``: dicts with ``seed``, ``records``, ``window``)."""
    fig, axs = _subplots(2, 2, figsize=(11, 6.5))
    colours = [f"C{i}" for i in range(10)]
    for i, sd in enumerate(seeds):
        t = np.array([r["time"] for r in sd["records"]])
        c = colours[i % 10]
        w = sd["window"]
        for ax, name in zip(axs.flat, SERIES, strict=True):
            y = np.array([r.get(name, math.nan) for r in sd["records"]], dtype=float)
            ax.plot(t, y, ".-", ms=2, lw=0.8, color=c, label=f"seed {sd['seed']}")
            if w.get("start") is not None:
                ax.axvspan(w["start"], w["end"], color=c, alpha=0.12 if w.get("steady") else 0.04)
    for ax, name in zip(axs.flat, SERIES, strict=True):
        ax.set_xlabel("t [t0] after the onset of shear")
        ax.set_ylabel(_SERIES_LABELS[name])
    axs.flat[0].legend(fontsize=7)
    fig.suptitle("series of the steady-window rule; shaded: each seed's window (pale: not steady)")
    return savefig(fig, out / "series.png")


def window_lines(s: dict) -> list[str]:
    """The first table: each seed's window and main-slab numbers beside the pooled ones."""
    en = s.get("ensemble") or {}
    st = en.get("seed_table") or {}
    per = st.get("per_seed") or []
    q = ["<u_y^2>", "<u_z^2>", "<u_y u_z>", "<u_y^4>", "<u_z^4>"]
    lines = ["## Steady window and seeds", "",
             f"{len(per)} independent seeds, run in parallel. Each seed is measured only in its "
             "steady window: from the latest start found by automated equilibration detection on "
             "the four series below (dense-phase and gas density, gas T_yy, U/N), inside the last "
             f"unbroken {en.get('pattern', 'plate+gas')} stretch, with no drift of any series "
             f"(|slope / error| < {en.get('rule', {}).get('max_trend_t', 3):g} over "
             f"{en.get('rule', {}).get('blocks', 8)} blocks) and at least "
             f"{_f(en.get('window_t0'), 'g')} t0 long. Errors: {st.get('blocks_per_seed')} "
             "blocks per seed window; the pooled errors add the variance between the seeds "
             "(DerSimonian-Laird tau^2, zero where the seeds agree within their block errors).", "",
             "| seed | window [t0] | length | frames | steady | " + " | ".join(q) + " |",
             "|---|---|---|---|---|" + "---|" * len(q)]

    def row(name, w, nums):
        if w is not None:
            win = (f"{_f(w.get('start'), '.4g')} .. {_f(w.get('end'), '.4g')}"
                   if w.get("start") is not None else "none")
            head = f"| {name} | {win} | {_f(w.get('length'), '.3g')} | {nums['frames'] if nums else 0} | " \
                   f"{'yes' if w.get('steady') else 'no: ' + str(w.get('reason'))} | "
        else:
            head = f"| {name} | | | {nums['frames'] if nums else 0} | | "
        if not nums:
            return head + " | ".join("" for _ in q) + " |"
        return head + " | ".join(f"{nums['values'][k]:.4g} +- {nums['errors'][k]:.2g}" for k in q) + " |"

    for p in per:
        lines.append(row(str(p["seed"]), p["window"], p["numbers"]))
    if st.get("pooled"):
        lines.append(row("**pooled**", None, st["pooled"]))
    tot = st.get("spread_total")
    if tot:
        lines += ["", f"Seed spread against the block errors: chi^2 = {tot['chi2']:.3g} for "
                  f"{tot['dof']} dof (chi^2/dof {tot['chi2_dof']:.2f}, p = {tot['p']:.2g}; the "
                  "quantities are correlated, so p is indicative), per quantity:"]
        lines.append("")
        lines.append("| quantity | chi^2 (dof) | p | seed std | rms block error | pooled block "
                     "error | tau^2 | pooled error (with tau^2) | error from the seed means |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        po = st.get("pooled") or {}
        pe, pb, tau = po.get("errors", {}), po.get("block_errors", {}), po.get("tau2", {})
        for k, d in (st.get("spread") or {}).items():
            lines.append(f"| {k} | {d['chi2']:.3g} ({d['dof']}) | {d['p']:.2g} | {d['seed_std']:.3g} | "
                         f"{d['block_error_rms']:.3g} | {_f(pb.get(k), '.3g')} | {_f(tau.get(k), '.3g')} | "
                         f"{_f(pe.get(k), '.3g')} | {_f(d.get('seed_mean_error'), '.3g')} |")
        if any(d["p"] < 1e-2 for d in (st.get("spread") or {}).values()):
            lines += ["", "Where the seeds differ by more than their block errors allow (p < 0.01), "
                      "their steady states differ (or wander on times longer than a window): the "
                      "pooled error there holds tau^2, estimated from only as many seeds as ran."]
    pooled = st.get("pooled")
    if pooled:
        rel = {k: pooled["errors"][k] / abs(pooled["values"][k]) for k in ("<u_y^4>", "<u_z^4>")}
        lines += ["", f"Pooled: {pooled['frames']} frames, {pooled['samples']} samples in the main "
                  f"slab, {pooled['blocks']} blocks (shrinkage {_f(pooled.get('shrinkage'), '.2g')}); "
                  "relative error of the fourth moments (with tau^2): "
                  + ", ".join(f"{k} {100 * v:.1f} %" for k, v in rel.items())
                  + (" (from the seed means: " + ", ".join(
                      f"{k} {100 * st['spread'][k]['seed_mean_error'] / abs(pooled['values'][k]):.1f} %"
                      for k in rel if k in (st.get("spread") or {})) + ")"
                     if st.get("spread") else "") + "."]
    lines += ["", "![series](series.png)", ""]
    return lines


def _dispersion_text(d) -> str:
    """The two estimates behind phi: between blocks and between seeds, each with its spread."""
    if not d:
        return "no block estimate"
    parts = []
    for key, what in (("blocks", "between blocks"), ("groups", "between seeds")):
        v = d.get(key)
        if v:
            parts.append(f"{what} {_f(v['phi'], '.3f')} +- {_f(v['sigma'], '.3f')} "
                         f"({v['blocks']} {'blocks' if key == 'blocks' else 'seeds'}, {v['cells']} cells)")
    return "; ".join(parts) + "; the larger of them and 1 is used"


def joint_lines(s: dict) -> list[str]:
    """The joint P(u_y, u_z) fits: the ranking, the honesty fields, the parameters beside the
    paper's, each model's shear stress and its moments against the MD."""
    j = s.get("joint")
    if not j:
        return []
    rk = j["main"]["ranking"]
    fits = j["main"]["fits"]
    lines = ["", "## Joint fit of P(u_y, u_z) (main slab)", "",
             "Each named model is fitted to the 2D histogram of (u_y, u_z) (40 x 40 bins on [-6, 6]^2) "
             "by the multinomial likelihood (md.analysis.joint), its errors inflated by the "
             f"dispersion phi = {_f(rk.get('dispersion'), '.3g')} "
             f"({_dispersion_text(j['main'].get('dispersion'))}); "
             "ranked by AIC and BIC "
             f"(k free parameters; {rk.get('n_samples')} samples). Flagged (negative mass > 1e-3) "
             "or unconverged fits are not eligible as the best. 'Below floor': cells with data where "
             f"the model expects under {FLOOR_COUNTS:g} counts, whose log-likelihood is a continuation "
             "(the value and errors of such a fit depend on it; docs/joint-fit.md).", "",
             "| model | k | -2 log L | dAIC | dBIC | converged | at bounds | degenerate | negative mass | "
             "below floor | Pearson chi2/dof | seconds |", "|" + "---|" * 12]
    for r in rk["table"]:
        f = fits.get(r["model"], {})
        conv = "yes" if r["converged"] else "no: " + str(f.get("reason"))
        lines.append(f"| {r['model']} | {r['k']} | {_f(r['minus2logL'], '.6g')} | "
                     f"{_f(r.get('daic'), '.3g')} | {_f(r.get('dbic'), '.3g')} | {conv} | "
                     f"{', '.join(f.get('at_bounds') or []) or '-'} | {', '.join(r['degenerate']) or '-'} | "
                     f"{_f(f.get('negative_mass'), '.2g')}{' (flagged)' if r['flagged'] else ''} | "
                     f"{f.get('floor_cells', '-')} | "
                     f"{_f(r.get('pearson_dof'), '.3g')} | {_f(r.get('seconds'), '.3g')} |")
    for nd in rk.get("nested", []):
        lines.append(f"* {nd['small']} within {nd['big']} ({nd['constraint']}): delta(-2 log L) = "
                     f"{_f(nd['delta_minus2logL'], '.4g')}, p = {_f(nd['p_value'], '.2g')}")
    lines += [f"* {n}" for n in rk.get("notes", [])]
    lines += [f"* best by AIC: {rk.get('best_aic')}, by BIC: {rk.get('best_bic')}", "",
              "Parameters beside the paper's (kappa 1.3, D 5.2, eps 0.20, A 0.088, psi 2 pi / 9 = 0.698):",
              "", "| model | kappa | D | eps A | A | b_n (density gradient) | psi (shear) | psi_grad | nu | "
              "r_D, chi_D (anisotropic bath) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, f in fits.items():
        v, e = f["values"], f["errors"]

        def pe(key, v=v, e=e):
            return "-" if key not in v else f"{v[key]:.4g} +- {_f(e.get(key), '.2g')}"
        tag = " (flagged: not a result)" if f["flagged"] else ("" if f["converged"] else " (not converged)")
        lines.append(f"| {name}{tag} | {pe('kappa')} | {_f(f['D'], '.4g')} +- {_f(f['D_err'], '.2g')} | "
                     f"{pe('epsA')} | {_f(f['A'], '.3g')} | {pe('b_n')} | "
                     f"{pe('psi') if 'psi' in v else pe('psi_shear')} | "
                     f"{pe('psi_grad')} | {pe('nu')} | "
                     f"{pe('r_D') + ', ' + pe('chi_D') if 'r_D' in v else '-'} |")
    st = j["shear_stress"]
    lines += ["", f"Shear stress <u_y u_z> measured {st['measured']:.4g} +- {st['error']:.2g}; predicted: "
              + ", ".join(f"{n} {d['M_11']:.4g}" + ("" if d["sign_ok"] else " (wrong sign)")
                          for n, d in st["models"].items()) + ".", "",
              "Moments of each fit against the MD (chi^2 / dof with the block covariance; 'robust' "
              "leaves out the moments that the density's negative part moves by more than half "
              "their error):", "", "| model | order 2 | order 3 | order 4 | all | robust |",
              "|---|---|---|---|---|---|"]
    for name, m in j["main"]["moments"].items():
        def c(key, m=m):
            d = m.get(key) or {}
            return f"{d['chi2'] / d['dof']:.3g} ({d['dof']})" if d.get("dof") else "-"
        lines.append(f"| {name} | {c('order 2')} | {c('order 3')} | {c('order 4')} | {c('all')} | "
                     f"{c('robust')} |")
    res = j["main"].get("residuals") or {}
    if res:
        shells = next(iter(res.values()))["shells"]
        lines += ["", "Where each fit misses (md.analysis.joint_residuals): its Pearson chi^2 per cell in "
                  "shells of |u|, the ratio data / model of the counts there, and the angular modes "
                  "|c_k| of the normalised residuals in 1 <= |u| < 3 (k = 0 radial shape, 1 gradient, "
                  "2 shear; noise gives ~1):", "",
                  "| model | " + " | ".join(f"\\|u\\| {sh['from']:g}-{sh['to']:g}" for sh in shells)
                  + " | c_0 | c_1 | c_2 | c_3 |", "|---" * (len(shells) + 5) + "|"]
        for name, rs in res.items():
            cells = " | ".join(f"{_f(sh['chi2_per_cell'], '.3g')} ({_f(sh['data_over_model'], '.3f')})"
                               for sh in rs["shells"])
            lines.append(f"| {name} | {cells} | " + " | ".join(f"{c:.3g}" for c in rs["modes"][:4]) + " |")
    ps = [r for r in j.get("per_slab", []) if r.get("ranking")]
    if ps:
        lines += ["", "Per slab (the named models of the per-slab list on the joint histogram of each "
                  "slab, ranked within the slab; best = best eligible by AIC; s > 0 gas):", "",
                  "| slab | samples | phi between blocks / seeds | best (AIC) | model | kappa | g | nu | "
                  "dAIC | negative mass | Pearson chi2/dof | converged |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in ps:
            d = r.get("dispersion") or {}
            phis = " / ".join(_f((d.get(k) or {}).get("phi"), ".3f") for k in ("blocks", "groups"))
            for name, f in r["fits"].items():
                row = next(x for x in r["ranking"]["table"] if x["model"] == name)
                neg = f"{_f(f.get('negative_mass'), '.2g')}{' (flagged)' if f.get('flagged') else ''}"
                lines.append(f"| [{r['slab'][0]}, {r['slab'][1]}) | {r['samples']} | {phis} | "
                             f"{r['ranking'].get('best_aic')} | {name} | {f['values']['kappa']:.3g} | "
                             f"{f['values']['g']:.3g} | "
                             f"{_f(f['values']['nu'], '.3g') if 'nu' in f['values'] else '-'} | "
                             f"{_f(row.get('daic'), '.3g')} | {neg} | "
                             f"{_f(row.get('pearson_dof'), '.3g')} | {'yes' if f['converged'] else 'no'} |")
    return lines
