# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # The interface scene: profiles, interface VDFs, moments, the fitted model (Sec. III B)
#
# The paper's interface point (n*, gamma-dot*, zeta*) = (0.305, 10^-0.2, 10^0.2) (preset
# `interface`, Table I (d), plate + gas). This notebook measures
#
# * **Fig. profile**: n(z), v_y(z), T(z) in the frame of the dense plate (`md.analysis.Profiles`);
# * **Fig. VDF_interface**: P(u_x), P(u_y), P(u_z) in slabs of width sigma around the
#   interface (`md.analysis.SlabVDF`, reference "interface": s > 0 is the gas side);
# * **Fig. moment**: <u_y'^n>(theta), <u_z'^n>(theta), n = 2, 3, 4 in the first slab on the gas
#   side (`md.analysis.RotatedMoments`);
# * the tracer-model fits of every forward model (first order, FEM with and without drag, on the
#   moments and on P(u_y), P(u_z); `md.analysis.analyse_interface`) beside the paper's
#   kappa = 1.3, D = 5.2, eps = 0.20, A = 0.088, psi = 2 pi/9 (the paper's "mu ~ 1.3" is kappa,
#   docs/errata.md row 3);
# * **Fig. prob**: the measured P(u_y), P(u_z) against the fitted model (analytic and FEM,
#   `md.analysis.fit.predicted_vdfs`), with chi^2 per bin.
#
# The run starts from a pre-formed plate plus gas (`md.engine.initial.plate_start`), so a
# short run already has an interface. Small (default): N = 1000, 4 t0 of shear, a noisy but
# complete chain. Full (`POWDERSHEAR_FULL=1`): N = 10^4 (the paper's), 300 t0, frames every
# t0 after the first 100 t0 (about a day on 2 cores).
#
# The fit itself is first checked on exact samples of the model (`md.analysis.synthetic.
# sample_tracer`), where the answer is known.

# %%
import math

import _nbutil as nb
import matplotlib.pyplot as plt
import numpy as np

from kramers.analytic import PerturbativeSolution
from md.analysis import Profiles, RotatedMoments, SlabVDF, analyse_interface
from md.analysis.fit import fit_tracer, predicted_vdfs
from md.analysis.phases import classify
from md.analysis.synthetic import sample_tracer
from md.engine import Simulation
from md.engine.initial import plate_start
from md.scene import MDScene
from powdershear import ParameterError, Timer

SMALL = nb.SMALL
PAPER = {"kappa": 1.3, "D": 5.2, "eps": 0.20, "A": 0.088, "psi": 2 * math.pi / 9}
GDOT = 10**-0.2
if SMALL:
    RUN = dict(N=1000, equilibration_time=0.5, time_units=4.0, skip_time=1.0, frame_every=20)
    N_SAMPLES = 200_000
else:
    RUN = dict(N=10_000, equilibration_time=0.5, time_units=300.0, skip_time=100.0, frame_every=200)
    N_SAMPLES = 2_000_000
Z = 5.0
print(f"size: {'small' if SMALL else 'full'}; {RUN}")

# %% [markdown]
# ## The fit on exact samples of the model
#
# Samples of the first-order density (`sample_tracer` draws from max(f, 0)); raw moments are
# fitted (`centered=False`). Where the truncated density is positive to high accuracy (a
# tenth of the paper's shear and gradient terms) the fit must return the true parameters
# within 5 standard errors. At the paper's own parameters the density is negative beyond
# q = 5.9 (negative weight 1.6e-3): the samples of max(f, 0) then differ from the model in
# the tails that the third and fourth moments weigh, and the fit is biased far beyond its
# errors -- one more place where the truncated theory stops being a probability density.

# %%
def synthetic_fit(kappa, D, epsA, psi, seed):
    p = sample_tracer(N_SAMPLES, kappa, D, epsA, psi, GDOT, seed=seed)
    rm = RotatedMoments(center=False)
    for blk in np.array_split(p, 16):  # each compute call is one block
        rm.compute(blk)
    return fit_tracer(rm, shear_rate=GDOT, centered=False)


cases = {"tenth of the paper's terms": (PAPER["kappa"], 10 * PAPER["D"], 0.1 * PAPER["eps"] * PAPER["A"]),
         "paper's parameters": (PAPER["kappa"], PAPER["D"], PAPER["eps"] * PAPER["A"])}
synth = {}
for i, (name, (k, D, eA)) in enumerate(cases.items()):
    f = synthetic_fit(k, D, eA, PAPER["psi"], seed=11 + i)
    sol = PerturbativeSolution(g=GDOT / (D * k**2), a=eA / k**4, psi=PAPER["psi"])
    zs = {"kappa": (f.kappa - k) / f.kappa_err, "D": (f.D - D) / f.D_err,
          "epsA": (f.epsA - eA) / f.epsA_err, "psi": (f.psi - PAPER["psi"]) / f.psi_err}
    synth[name] = {"true": {"kappa": k, "D": D, "epsA": eA, "psi": PAPER["psi"]},
                   "fit": {"kappa": f.kappa, "D": f.D, "epsA": f.epsA, "psi": f.psi},
                   "z": zs, "chi2_dof": f.chi2_dof, "negative_mass": sol.negative_mass()}
    print(f"{name}: negative weight {synth[name]['negative_mass']:.1e}, chi2/dof {f.chi2_dof:.2f}, "
          + ", ".join(f"{key} z = {z:+.1f}" for key, z in zs.items()))
ok_case = synth["tenth of the paper's terms"]
nb.check(all(abs(z) < Z for z in ok_case["z"].values()), "fit recovers the parameters of exact samples",
         **{f"z_{k}": v for k, v in ok_case["z"].items()})
bad = synth["paper's parameters"]
print("at the paper's parameters the largest |z| is "
      f"{max(abs(z) for z in bad['z'].values()):.1f}: biased by the negative tails of the truncated density")

# %% [markdown]
# ## MD of the interface scene

# %%
scene = MDScene.preset("interface").replace(N=RUN["N"], equilibration_time=RUN["equilibration_time"])
steps = int(round(RUN["time_units"] / scene.dt))
skip = int(round(RUN["skip_time"] / scene.dt))


class Keep:
    every = RUN["frame_every"]

    def __init__(self):
        self.frames = []

    def __call__(self, sim):
        if sim.step > skip:
            self.frames.append(sim.frame())


with Timer() as t_md:
    sim = Simulation(scene, seed=0)
    sim.set_configuration(plate_start(scene.N, scene.box_length, 0.8, seed=0), name="plate")
    sim.equilibrate(progress=nb.PROGRESS)
    keep = Keep()
    sim.run(steps, observers=[keep], progress=nb.PROGRESS)
frames = keep.frames
budget = sim.energy_budget()
phase = classify(frames[-1])
print(f"N = {scene.N}, L = {scene.box_length:.2f}, {steps} steps in {t_md.seconds:.1f} s; "
      f"{len(frames)} frames analysed; last frame: {phase.label} ({phase.reason})")
nb.check(len(frames) >= 4, "enough frames for block errors", frames=len(frames))
nb.check(all(np.all(np.isfinite(f.velocities)) for f in frames), "finite velocities (no blow-up)")

# %% [markdown]
# ## Fig. profile: n(z), v_y(z), T(z) in the frame of the plate

# %%
prof = Profiles(bin_width=1.0, reference="cluster")
for f in frames:
    prof.compute(f)
z = prof.bin_centers
dz = np.diff(prof.bin_edges)
n_total = float(np.sum(prof.density * dz) * scene.box_length**2)
nb.check(abs(n_total - scene.N) < 1e-6 * scene.N, "the profile integrates to N", integral=n_total, N=scene.N)
try:
    itf = prof.interface()
    eps, eps_err = itf.eps, itf.eps_err
    print(f"interface: n_l = {itf.n_liquid:.3f}, n_g = {itf.n_gas:.4f}, half thickness "
          f"{itf.half_thickness:.2f}, lambda = {itf.lam:.3f} +- {itf.lam_err:.3f}, eps = {eps:.3f} "
          f"(paper 0.20)")
    reference = "interface"
except ParameterError as e:
    itf, eps, eps_err, reference = None, None, None, "cluster"
    print(f"no interface fit ({e}); VDFs in the cluster frame")

fig, axs = plt.subplots(1, 3, figsize=(11, 3.2))
axs[0].errorbar(z, prof.density, prof.density_stderr, fmt="o", ms=3)
if itf is not None:
    from md.analysis._common import tanh_plate

    zz = np.linspace(z[0], z[-1], 400)
    axs[0].plot(zz, tanh_plate(zz, itf.n_liquid, itf.n_gas, itf.half_thickness, itf.width), "k-", lw=0.8,
                label=f"tanh fit, eps = {eps:.2f}")
    axs[0].legend(fontsize=7)
axs[0].set_ylabel("n(z)")
axs[1].errorbar(z, prof.velocity[:, 1], prof.velocity_stderr[:, 1], fmt="o", ms=3)
axs[1].set_ylabel(r"$v_y(z)$ (plate frame)")
axs[2].errorbar(z, prof.temperature, prof.temperature_stderr, fmt="o", ms=3)
axs[2].set_ylabel("T(z)")
for a in axs:
    a.set_xlabel(r"$z - z_c$")
fig.suptitle("Fig. profile")
nb.savefig(fig, "04_profiles.png")

# %% [markdown]
# ## Fig. VDF_interface: slab VDFs around the interface

# %%
vdf = SlabVDF(width=1.0, reference=reference, bins=60, range=(-6.0, 6.0))
for f in frames:
    vdf.compute(f)
pdf, err = vdf.pdf()
u = vdf.bin_centers
du = u[1] - u[0]
centers = vdf.slab_centers
want = [-1.5, -0.5, 0.5, 1.5] if reference == "interface" else [0.5, 2.5, 4.5]
slabs = [vdf.slab_of(s) for s in want if centers[0] <= s <= centers[-1]]
for s in slabs:
    if vdf.slab_counts[s] > 0:
        mass = pdf[s].sum(axis=1) * du
        nb.check(bool(np.all(mass <= 1 + 1e-9) and np.all(mass > 0.9)), "slab VDFs normalised (within range)",
                 slab=float(centers[s]), mass_x=float(mass[0]), mass_y=float(mass[1]), mass_z=float(mass[2]))
fig, axs = plt.subplots(1, 3, figsize=(11, 3.2), sharey=True)
for i, (a, comp) in enumerate(zip(axs, "xyz", strict=True)):
    for s in slabs:
        a.errorbar(u, pdf[s, i], err[s, i], fmt=".-", ms=3, lw=0.6, label=f"s = {centers[s]:+.1f}")
    a.set_yscale("log")
    a.set_ylim(1e-4, 1.0)
    a.set_xlabel(f"$u_{comp}$")
    a.set_title(f"$P(u_{comp})$")
axs[0].legend(fontsize=7)
fig.suptitle(f"Fig. VDF_interface (reference: {reference}; s > 0 gas side)")
nb.savefig(fig, "04_vdf_interface.png")

# %% [markdown]
# ## Fig. moment: rotated moments in the first slab on the gas side, and the fit

# %%
rm = RotatedMoments(slab=(0.0, 1.0), reference=reference)
for f in frames:
    rm.compute(f)
mom, mse = rm.moments, rm.stderr
inv = mom["y2"] + mom["z2"]
nb.check(float(np.ptp(inv)) < 1e-9 * float(np.mean(inv)), "<u_y'^2> + <u_z'^2> independent of theta",
         spread=float(np.ptp(inv)))
fit = None
an = None
try:
    # the one interface analysis of the toolkit (the report and `md analyze` call it too); the
    # small run fits the main slab only
    with Timer() as t_an:
        an = analyse_interface(frames, shear_rate=GDOT, per_slab=not SMALL, spatial=not SMALL)
    fit = an.fits["first-order"]
    print(f"analyse_interface: {t_an.seconds:.1f} s")
    for name, f in an.fits.items():
        print(f"  {name:16s} kappa {f.kappa:.3f} g {f.g:.3f} a {f.a:.4f} psi {f.psi:.3f} nu {f.nu:.3f} "
              f"chi2/dof {f.chi2_dof:.2f} ({f.dof}) {f.extra.get('seconds', 0):.1f} s")
    for kind, d in an.drag.items():
        print(f"  drag ({kind}): nu = {d['nu']:.3g} +- {d['nu_err']:.2g}, delta chi2 = {d['delta_chi2']:.3g}")
    for row in an.per_slab:
        print("  slab", row["slab"], row["samples"], {m: (round(v["P(u_y)"], 2), round(v["P(u_z)"], 2))
                                                   for m, v in row["models"].items()})
except (ParameterError, np.linalg.LinAlgError, RuntimeError) as e:
    print(f"fit failed: {e}")
paper_fit = None
if fit is not None:
    nb.check(all(math.isfinite(x) for x in (fit.kappa, fit.D, fit.epsA, fit.psi)), "finite fitted parameters")
    # the paper's parameters as a TracerFit-like model for the curves
    from dataclasses import replace as _replace

    paper_fit = _replace(fit, kappa=PAPER["kappa"], D=PAPER["D"], epsA=PAPER["eps"] * PAPER["A"],
                         psi=PAPER["psi"], psi_grad=None)
th = rm.thetas
fig, axs = plt.subplots(1, 3, figsize=(12, 3.4))
for a, n in zip(axs, (2, 3, 4), strict=True):
    for comp, mk in (("y", "o"), ("z", "^")):
        key = f"{comp}{n}"
        a.errorbar(th, mom[key], mse[key], fmt=mk, ms=3, mfc="none", label=f"MD $u_{{{comp}'}}$")
        if fit is not None:
            a.plot(th, fit.rotated(n, th, comp), "-" if comp == "y" else "--", label=f"fit {comp}'")
            a.plot(th, paper_fit.rotated(n, th, comp), ":", lw=1, label=f"paper {comp}'")
    a.set_xlabel(r"$\theta$")
    a.set_title(f"n = {n}")
axs[0].legend(fontsize=6)
fig.suptitle("Fig. moment (first slab on the gas side)")
nb.savefig(fig, "04_moments.png")

# %% [markdown]
# ## The fitted parameters beside the paper's

# %%
rows = []
if fit is not None:
    vals = {"kappa": (fit.kappa, fit.kappa_err), "D": (fit.D, fit.D_err),
            "eps": (eps, eps_err) if eps is not None else (math.nan, math.nan),
            "A": (fit.A, fit.A_err) if fit.A is not None else (math.nan, math.nan),
            "psi": (fit.psi, fit.psi_err)}
    for k, (v, e) in vals.items():
        rows.append((k, v, e, PAPER[k]))
        print(f"  {k:6s} fit {v:10.4g} +- {e:<10.3g} paper {PAPER[k]:.4g}")
    print(f"  chi2/dof of the moment fit: {fit.chi2_dof:.2f} ({fit.dof} dof)")
fig, ax = plt.subplots(figsize=(6, 2.2))
ax.set_axis_off()
if rows:
    ax.table(cellText=[[k, f"{v:.4g} +- {e:.2g}", f"{p:.4g}"] for k, v, e, p in rows],
             colLabels=["parameter", f"fit (N = {scene.N}, {RUN['time_units']:g} t0)", "paper"], loc="center")
else:
    ax.text(0.5, 0.5, "no fit at this size", ha="center")
ax.set_title(f"tracer-model parameters (chi2/dof = {fit.chi2_dof:.2f})" if fit is not None else "")
nb.savefig(fig, "04_parameters.png")

# %% [markdown]
# ## Fig. prob: measured VDFs against the fitted model

# %%
pred = None
if fit is not None:
    use_fem = abs(fit.g) < 2.0 and abs(fit.a) < 0.5
    with Timer() as t_pred:
        pred = predicted_vdfs(fit, vdf=rm, slab=0, fem=use_fem, fem_tol=1e-4 if SMALL else 1e-6)
    print("chi2 per bin:", {k: round(v, 2) for k, v in pred.get("chi2_dof", {}).items()},
          f"({t_pred.seconds:.1f} s)")
    for ax_ in ("y", "z"):
        mass = float(np.sum(pred["analytic"][ax_]) * (pred["u"][1] - pred["u"][0]))
        nb.check(abs(mass - 1) < 0.05, "model marginal normalised over the histogram range",
                 axis=ax_, mass=mass)
fig, axs = plt.subplots(1, 2, figsize=(9, 3.4))
for a, comp in zip(axs, "yz", strict=True):
    if pred is not None:
        m = pred["measured"][comp]
        a.errorbar(pred["u"], m["pdf"], m["stderr"], fmt="x", ms=3, label="MD")
        a.plot(pred["u"], pred["analytic"][comp], "-", label="analytic (fit)")
        if "fem" in pred:
            a.plot(pred["u"], pred["fem"][comp], "--", label="FEM (fit)")
    a.set_yscale("log")
    a.set_ylim(1e-4, 1.0)
    a.set_xlabel(f"$u_{comp}$")
    a.set_title(f"$P(u_{comp})$")
    a.legend(fontsize=7)
fig.suptitle("Fig. prob: first slab on the gas side")
nb.savefig(fig, "04_prob.png")

nb.record(run=RUN, N=scene.N, steps=steps, frames=len(frames), md_seconds=t_md.seconds,
          energy_budget_relative_residual=budget.get("relative_residual"), phase_last_frame=phase.label,
          interface=None if itf is None else {"eps": eps, "eps_err": eps_err, "lambda": itf.lam},
          fit=None if fit is None else fit.to_dict(), paper=PAPER,
          interface_analysis=None if an is None else an.summary(),
          vdf_chi2=None if pred is None else pred.get("chi2_dof"), synthetic_fit=synth)
nb.write_summary("04_interface")
