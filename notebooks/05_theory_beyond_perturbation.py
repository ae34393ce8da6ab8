# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Analytic vs FEM vs Langevin, beyond the range of the perturbation theory
#
# The tracer model of Sec. III B in the units of docs/units.md (q = kappa p, tau = D kappa^2 t,
# shear g = gamma-dot/(D kappa^2), optional viscous drag nu, not in the paper):
#
#     dq = (-q/|q| - nu q - g q_z e_y) dtau + sqrt(2) dW
#
# Three solvers of its steady density:
#
# * **analytic** (`kramers.analytic.PerturbativeSolution`): the paper's first order in g
#   (Eq. (f_per), App. D-E, verified; nu = 0 only): <q^2> = 6, <q_y q_z> = -(15/2) g cos 2psi,
#   <q_y'^4>(theta) = 45 (1 - 7 g sin 2(theta - psi));
# * **FEM** (`kramers.fem.solve`): the full steady equation on a disk |q| <= R for any g;
# * **Langevin** (`langevin.ensemble.integrate`): ensembles with the exact-splitting scheme.
#
# Two regimes: nu = 1 (a steady state exists for every g; FEM and Langevin must agree within
# their errors, and the identity <|q|> + nu <q^2> + g <q_y q_z> = 2 holds), and nu = 0, the
# paper's model, where for g > 0 there is no steady state (docs/langevin.md, "Shear without viscous
# drag"): the FEM density depends on the disk radius R and says so (`steady = False`), the
# Langevin ensemble drifts, and the perturbation theory describes only a quasi-steady bulk at
# small g. We show where it fails: the relative error of <q_y q_z> against g, and the region
# where the truncated first-order density is negative, which grows towards the bulk as
# q_neg = 2/sqrt(g) (at psi = 0, a = 0: the bracket is 1 - (g/4) q^2 sin 2phi).
#
# Run: `python notebooks/05_theory_beyond_perturbation.py` (small: a few g, cheap FEM, about
# a minute; at g = 10, nu = 1 the cheap FEM is not converged, says so and is not compared) or `POWDERSHEAR_FULL=1 python notebooks/05_theory_beyond_perturbation.py`
# (13 values of g in [0.01, 10], order-4 FEM, larger ensembles; tens of minutes).

# %%
import math
import warnings

import _nbutil as nb
import matplotlib.pyplot as plt
import numpy as np

from kramers import fem
from kramers.analytic import PerturbativeSolution
from kramers.scene import TracerParams
from langevin.ensemble import integrate
from powdershear import Timer

SMALL = nb.SMALL
Z = 5.0  # agreement within 5 standard errors
if SMALL:
    G_NU1 = [0.01, 0.3, 3.0, 10.0]
    G_NU0 = [0.01, 0.1, 1.0]
    FEM_KW = dict(order=3, tol=1e-3, max_dofs=20_000)
    FEM_KW0 = dict(order=3, tol=1e-4, max_dofs=40_000)  # nu = 0: <q_y q_z> is small at small g
    LANGEVIN_KW = dict(tracers=20_000, steps=1000, dt=0.025)
    RADII = (8.0, 12.0, 16.0)
else:
    G_NU1 = list(np.round(np.logspace(-2, 1, 13), 6))
    G_NU0 = list(np.round(np.logspace(-2, 1, 13), 6))
    FEM_KW = dict(order=4, tol=1e-5, max_dofs=400_000)
    FEM_KW0 = FEM_KW
    LANGEVIN_KW = dict(tracers=100_000, steps=4000, dt=0.025)
    RADII = (8.0, 12.0, 16.0, 24.0, 32.0)
KEYS = ("mean_abs_q", "mean_q2", "mean_qy_qz")
timings = {"fem": 0.0, "langevin": 0.0, "analytic": 0.0}


def fem_solve(g, nu, **kw):
    """FEM solve with the notebook's settings; convergence warnings are recorded, not printed."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with Timer() as t:
            o = {**FEM_KW, **kw}
            s = fem.solve(g, nu, tol=o.pop("tol"), options=fem.SolveOptions(**o))
    timings["fem"] += t.seconds
    return s


def langevin_run(g, nu, seed):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        with Timer() as t:
            r = integrate(TracerParams(g=g, nu=nu), "strang", seed=seed, **LANGEVIN_KW)
    timings["langevin"] += t.seconds
    return r


def fem_moment_error(sol, key):
    """An error bar for an FEM moment: its relative L2 error estimate times the moment's scale
    (sqrt(<q^2> <q^2>) for the second moments, sqrt(<q^2>) for <|q|>), plus the boundary term."""
    m = sol.summary_moments()
    scale = m["mean_q2"] if key != "mean_abs_q" else math.sqrt(m["mean_q2"])
    e = sol.error_estimate if math.isfinite(sol.error_estimate) else 1.0
    return e * scale


print(f"size: {'small' if SMALL else 'full'}; g at nu = 1: {G_NU1}; g at nu = 0: {G_NU0}")

# %% [markdown]
# ## nu = 1: a steady state for every g
#
# FEM and Langevin against each other (within 5 combined standard errors; the FEM's error bar
# is its own a-posteriori estimate), the energy identity for both, and the exact limit
# g -> 0: f = exp(-|q| - nu q^2/2) / Z.

# %%
rows1, sols1 = [], {}
for i, g in enumerate(G_NU1):
    s = fem_solve(g, 1.0)
    r = langevin_run(g, 1.0, seed=100 + i)
    sols1[g] = s
    fm = s.summary_moments()
    rows1.append({"g": g, "fem": fm, "fem_error_estimate": s.error_estimate,
                  "fem_converged": s.converged, "fem_dofs": s.dofs,
                  "fem_identity_residual": s.identity_residual,
                  "fem_error_bar": {k: fem_moment_error(s, k) for k in KEYS},
                  "langevin": {k: r.moments[k] for k in KEYS},
                  "langevin_stderr": {k: r.moments[k + "_stderr"] for k in KEYS},
                  "langevin_stationary": r.stationary, "energy_balance_z": r.energy_balance["z"]})
    print(f"g = {g:7.3g}: FEM <q^2> = {fm['mean_q2']:.5f} (est. err {s.error_estimate:.1e}, "
          f"{s.dofs} dofs), Langevin {r.moments['mean_q2']:.5f} +- {r.moments['mean_q2_stderr']:.5f}")

for row in rows1:
    g = row["g"]
    nb.check(row["langevin_stationary"], "Langevin ensemble stationary at nu = 1", g=g)
    nb.check(abs(row["energy_balance_z"]) < Z, "Langevin: <|q|> + nu <q^2> + g <q_y q_z> = 2",
             g=g, z=row["energy_balance_z"])
    if row["fem_converged"]:
        nb.check(abs(row["fem_identity_residual"]) < 1e-6, "FEM: <|q|> + nu <q^2> + g <q_y q_z> = 2 - B",
                 g=g, residual=row["fem_identity_residual"])
    else:
        # the cheap FEM is not converged here: its estimate must not claim the tolerance, and
        # it is not compared
        nb.check(not row["fem_error_estimate"] <= FEM_KW["tol"], "FEM reports that it is not converged",
                 g=g, error_estimate=row["fem_error_estimate"])
        print("  " + ", ".join(f"{k}: FEM {row['fem'][k]:.4g} vs Langevin {row['langevin'][k]:.4g}"
                               for k in KEYS) + " (Langevin is the reference here)")
        continue
    for k in KEYS:
        diff = row["langevin"][k] - row["fem"][k]
        sigma = math.hypot(row["langevin_stderr"][k], row["fem_error_bar"][k])
        nb.check(abs(diff) < Z * sigma, f"FEM and Langevin agree on {k} at nu = 1", g=g,
                 fem=row["fem"][k], langevin=row["langevin"][k], z=diff / sigma)

# the exact isotropic limit g = 0: the FEM against exp(-|q| - nu q^2/2) / Z on its disk
s0 = fem_solve(0.0, 1.0)
qy = np.linspace(-4, 4, 41)
exact = fem.exact_g0(qy, 0 * qy, nu=1.0, radius=s0.radius)
err0 = float(np.max(np.abs(s0.evaluate(qy, 0 * qy) - exact)) / exact.max())
nb.check(err0 < 10 * FEM_KW["tol"], "FEM at g = 0, nu = 1 equals exp(-|q| - q^2/2)/Z",
         max_rel_error=err0)

fig, axs = plt.subplots(1, 3, figsize=(11, 3.3))
gs = np.array(G_NU1)
for ax, k, lab in zip(axs, KEYS, (r"$\langle|q|\rangle$", r"$\langle q^2\rangle$",
                                  r"$-\langle q_y q_z\rangle$"), strict=True):
    sign = -1 if k == "mean_qy_qz" else 1
    ax.errorbar(gs, [sign * r["fem"][k] for r in rows1], yerr=[r["fem_error_bar"][k] for r in rows1],
                fmt="s-", ms=4, label="FEM")
    ax.errorbar(gs, [sign * r["langevin"][k] for r in rows1],
                yerr=[Z * r["langevin_stderr"][k] for r in rows1], fmt="o", mfc="none", label="Langevin (5 s.e.)")
    ax.set_xscale("log")
    ax.set_xlabel("g")
    ax.set_title(lab + r"  ($\nu$ = 1)")
    if k == "mean_qy_qz":
        ax.set_yscale("log")
axs[0].legend(fontsize=8)
nb.savefig(fig, "05_moments_nu1.png")

# %% [markdown]
# ## nu = 0 (the paper's model): where the perturbation theory fails
#
# The analytic solution at psi = 0 against the FEM on the automatically chosen disk and the
# Langevin ensemble (started from exp(-|q|)/(2 pi), burn-in tau = 20, window tau = 25 small /
# 100 full). None of them has a steady state to converge to for g > 0; the FEM reports the
# change of <q^2> when R grows by 1.5 (its `radius_study`), the ensemble its drift between the
# halves of the window.

# %%
rows0 = []
for i, g in enumerate(G_NU0):
    with Timer() as t:
        an = PerturbativeSolution(g=g)
        am = an.closed_form_summary()
        neg = an.negative_region(nphi=90)
        neg_mass = an.negative_mass()
        y4 = an.closed_form_moment(4, np.array([math.pi / 4, 3 * math.pi / 4]), "y")
    timings["analytic"] += t.seconds
    s = fem_solve(g, 0.0, **FEM_KW0)
    r = langevin_run(g, 0.0, seed=200 + i)
    fm = s.summary_moments()
    fy4 = s.moment(4, np.array([math.pi / 4, 3 * math.pi / 4]), "y")
    study = s.radius_study
    dq2 = (abs(study[1]["mean_q2"] - study[0]["mean_q2"]) / study[0]["mean_q2"]) if study else math.nan
    rows0.append({
        "g": g, "analytic": am, "fem": fm, "langevin": {k: r.moments[k] for k in KEYS},
        "langevin_stderr": {k: r.moments[k + "_stderr"] for k in KEYS},
        "rel_error_qyqz": abs(am["mean_qy_qz"] - fm["mean_qy_qz"]) / abs(fm["mean_qy_qz"]),
        "rel_error_q2": abs(am["mean_q2"] - fm["mean_q2"]) / fm["mean_q2"],
        "y4_modulation": {"analytic": float(y4[1] - y4[0]) / 2, "fem": float(fy4[1] - fy4[0]) / 2},
        "q_neg_min": neg.q_neg_min, "negative_mass": neg_mass,
        "fem_steady": s.steady, "fem_radius": s.radius, "fem_q2_change_R_to_1.5R": dq2,
        "fem_error_estimate": s.error_estimate,
        "langevin_no_drift_seen": r.drift["no_drift_seen"], "langevin_drift_z": r.drift["max_abs_z"],
        "langevin_stationary": r.stationary, "langevin_steady_state_exists": r.steady_state_exists,
    })
    print(f"g = {g:7.3g}: <q_y q_z> analytic {am['mean_qy_qz']:.4f}, FEM {fm['mean_qy_qz']:.4f} "
          f"(R = {s.radius:.1f}, <q^2> changes {dq2:.1e} for R -> 1.5 R), Langevin "
          f"{r.moments['mean_qy_qz']:.4f} +- {r.moments['mean_qy_qz_stderr']:.4f} "
          f"(drift z = {r.drift['max_abs_z']:.1f}); negative density beyond q = {neg.q_neg_min:.2f}")

for row in rows0:
    g = row["g"]
    nb.check(not row["fem_steady"] and not row["langevin_steady_state_exists"]
             and not row["langevin_stationary"], "nu = 0, g > 0: both solvers say there is no steady state", g=g)
    nb.check(abs(row["q_neg_min"] - 2 / math.sqrt(g)) < 1e-6 * row["q_neg_min"],
             "negative region of the first-order density starts at q = 2/sqrt(g) (psi = a = 0)",
             g=g, q_neg_min=row["q_neg_min"])
rel = np.array([r["rel_error_qyqz"] for r in rows0])
rel2 = np.array([r["rel_error_q2"] for r in rows0])
# a first-order theory has a relative error O(g): at the smallest g it must be well below 1
nb.check(rel[0] < 10 * G_NU0[0], "at the smallest g the analytic <q_y q_z> agrees with the FEM to O(g)",
         g=G_NU0[0], rel_error=float(rel[0]))
nb.check(bool(np.all(np.diff(rel2) > 0)), "relative error of the analytic <q^2> grows with g",
         rel_errors=[float(x) for x in rel2])
nb.check(rows0[-1]["fem"]["mean_q2"] > 2 * 6.0, "at g = 1 the truncated-disk <q^2> is already several times the analytic 6 "
         "(and grows with R): the perturbation theory has failed", g=G_NU0[-1], fem_q2=rows0[-1]["fem"]["mean_q2"])
negm = np.array([r["negative_mass"] for r in rows0])
nb.check(bool(np.all(np.diff(negm) > 0)), "negative weight of the truncated density grows with g",
         negative_mass=[float(x) for x in negm])
# quasi-steady bulk at small g: the FEM (R-independent there) and the ensemble agree
small = rows0[0]
nb.check(small["fem_q2_change_R_to_1.5R"] < 1e-2, "at small g the FEM moments barely depend on R",
         g=small["g"], rel_change=small["fem_q2_change_R_to_1.5R"])
nb.check(small["langevin_no_drift_seen"], "at small g the ensemble shows no drift (quasi-steady)",
         g=small["g"], z=small["langevin_drift_z"])
for k in KEYS:
    d = small["langevin"][k] - small["fem"][k]
    se = small["langevin_stderr"][k]
    nb.check(abs(d) < Z * se, f"quasi-steady {k}: FEM and Langevin agree at small g", g=small["g"],
             fem=small["fem"][k], langevin=small["langevin"][k], z=d / se)
big = rows0[-1]
nb.check(not big["langevin_no_drift_seen"], "at g = 1 and beyond the ensemble drifts (runaway)",
         g=big["g"], z=big["langevin_drift_z"])
nb.check(big["fem_q2_change_R_to_1.5R"] > 0.1, "at g = 1 and beyond the FEM moments follow R",
         g=big["g"], rel_change=big["fem_q2_change_R_to_1.5R"])

fig, axs = plt.subplots(1, 3, figsize=(11, 3.3))
gs = np.array(G_NU0)
axs[0].loglog(gs, [-r["analytic"]["mean_qy_qz"] for r in rows0], "k-", label="analytic, 1st order")
axs[0].loglog(gs, [-r["fem"]["mean_qy_qz"] for r in rows0], "s-", ms=4, label="FEM (disk, R auto)")
axs[0].errorbar(gs, [-r["langevin"]["mean_qy_qz"] for r in rows0],
                yerr=[Z * r["langevin_stderr"]["mean_qy_qz"] for r in rows0], fmt="o", mfc="none",
                label="Langevin (window)")
axs[0].set_title(r"$-\langle q_y q_z\rangle$  ($\nu$ = 0)")
axs[1].loglog(gs, [r["analytic"]["mean_q2"] for r in rows0], "k-", label="analytic")
axs[1].loglog(gs, [r["fem"]["mean_q2"] for r in rows0], "s-", ms=4, label="FEM")
axs[1].errorbar(gs, [r["langevin"]["mean_q2"] for r in rows0],
                yerr=[Z * r["langevin_stderr"]["mean_q2"] for r in rows0], fmt="o", mfc="none", label="Langevin")
axs[1].set_title(r"$\langle q^2\rangle$  ($\nu$ = 0)")
axs[2].semilogx(gs, [r["y4_modulation"]["analytic"] for r in rows0], "k-", label="analytic: 315 g")
axs[2].semilogx(gs, [r["y4_modulation"]["fem"] for r in rows0], "s-", ms=4, label="FEM")
axs[2].set_title(r"$[\langle q_{y'}^4\rangle(3\pi/4) - \langle q_{y'}^4\rangle(\pi/4)]/2$")
axs[2].set_yscale("log")
for ax in axs:
    ax.set_xlabel("g")
    ax.legend(fontsize=7)
nb.savefig(fig, "05_moments_nu0.png")

fig, axs = plt.subplots(1, 2, figsize=(8.5, 3.3))
axs[0].loglog(gs, rel, "o-", label=r"$\langle q_y q_z\rangle$")
axs[0].loglog(gs, [r["rel_error_q2"] for r in rows0], "s-", label=r"$\langle q^2\rangle$")
axs[0].set_xlabel("g")
axs[0].set_ylabel("|analytic - FEM| / |FEM|")
axs[0].set_title("failure of the first-order theory")
axs[0].legend(fontsize=8)
gg = np.logspace(-2, 1, 50)
axs[1].loglog(gg, 2 / np.sqrt(gg), "k-", lw=0.8, label=r"$2/\sqrt{g}$")
axs[1].loglog(gs, [r["q_neg_min"] for r in rows0], "o", label=r"$q_{neg}$ (f < 0 beyond)")
axs[1].loglog(gs, negm, "s-", label="negative weight")
axs[1].axhline(2.0, color="grey", ls=":", lw=0.8)
axs[1].text(gs[0], 2.2, r"$\langle|q|\rangle$ = 2", fontsize=7)
axs[1].set_xlabel("g")
axs[1].set_title("negative-density region")
axs[1].legend(fontsize=7)
nb.savefig(fig, "05_relative_error.png")
slope = float(np.polyfit(np.log(gs), np.log(rel2), 1)[0])
print(f"relative error of <q^2> grows like g^{slope:.2f} over g in [{gs[0]:g}, {gs[-1]:g}]")

# %% [markdown]
# ## The FEM at nu = 0 depends on the disk radius; the ensemble drifts
#
# At small g the moments are independent of R (the quasi-steady bulk); at g ~ 1 they grow with
# R: the density is a property of the truncated domain, which is what `steady = False` says.

# %%
study = {}
G_RUNAWAY = 1.0  # the whole distribution runs away here (docs/langevin.md); larger g only costs more dofs
for g in (G_NU0[0], G_RUNAWAY):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with Timer() as t:
            study[g] = fem.radius_study(g, 0.0, radii=RADII, tol=FEM_KW0["tol"],
                                            options=fem.SolveOptions(order=FEM_KW0["order"]))
    timings["fem"] += t.seconds
fig, ax = plt.subplots(figsize=(4.6, 3.4))
for g, rs in study.items():
    ax.plot([x["radius"] for x in rs], [x["mean_q2"] for x in rs], "o-", label=f"g = {g:g}")
ax.axhline(6.0, color="k", lw=0.8, ls=":", label="analytic 6")
ax.set_yscale("log")
ax.set_xlabel("disk radius R")
ax.set_ylabel(r"FEM $\langle q^2\rangle$")
ax.set_title(r"$\nu$ = 0: truncation dependence")
ax.legend(fontsize=8)
nb.savefig(fig, "05_radius_dependence.png")


def q2_g0_disk(R):
    """Exact <q^2> of exp(-|q|) restricted to the disk |q| <= R (the g = 0 truncation effect)."""
    return (6 - math.exp(-R) * (R**3 + 3 * R**2 + 6 * R + 6)) / (1 - math.exp(-R) * (R + 1))


# at small g the only R dependence is that of truncating a normalisable density
q2_small = [x["mean_q2"] / q2_g0_disk(x["radius"]) for x in study[G_NU0[0]]]
q2_big = [x["mean_q2"] for x in study[G_RUNAWAY]]
nb.check(max(q2_small) / min(q2_small) - 1 < 1e-2, "g small: <q^2>(R) / <q^2>_{g=0}(R) independent of R",
         g=G_NU0[0], spread=max(q2_small) / min(q2_small) - 1)
nb.check(bool(np.all(np.diff(q2_big) > 0)) and q2_big[-1] > 1.5 * q2_big[0],
         "g large: <q^2> grows with R (no steady state)", g=G_RUNAWAY, q2=q2_big)

fig, ax = plt.subplots(figsize=(4.6, 3.4))
ax.semilogx(gs, [r["langevin_drift_z"] for r in rows0], "o-", label="nu = 0")
ax.semilogx(np.array(G_NU1), [np.nan] * len(G_NU1), alpha=0)
ax.axhline(Z, color="r", ls="--", lw=0.8, label="drift threshold |z| = 5")
ax.set_yscale("log")
ax.set_xlabel("g")
ax.set_ylabel("max |z| of the drift between window halves")
ax.set_title("Langevin stationarity at nu = 0")
ax.legend(fontsize=8)
nb.savefig(fig, "05_langevin_stationarity.png")

nb.record(nu1=rows1, nu0=rows0, radius_study={str(k): v for k, v in study.items()},
          rel_error_slope=slope, timings=timings,
          settings={"fem_nu1": FEM_KW, "fem_nu0": FEM_KW0, "langevin": LANGEVIN_KW, "radii": RADII})
nb.write_summary("05_theory_beyond_perturbation")
print("timings [s]:", {k: round(v, 1) for k, v in timings.items()})
