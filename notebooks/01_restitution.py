# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Fig. 1: the restitution coefficient of the LJ + dashpot pair
#
# Paper Sec. II A, Fig. 1 (label `fig:COR`): the restitution coefficient e of a head-on
# collision of two particles interacting through the LJ potential truncated at r_c = 3 sigma
# (Eq. LJ) and the dashpot F = -zeta Theta(sigma - r)(v_ij . r_hat) r_hat (Eq. dashpot), against
# zeta* for the two incident relative speeds 4 sqrt(eps/(pi m)) and 4 sqrt(3 eps/(2 pi m)); and
# the paper's example "e = 0.994 for zeta = sqrt(eps/(m sigma^2)) and incident speed
# sqrt(eps/m)".
#
# `md.physics.restitution` integrates the relative coordinate event by event (DOP853, the dashpot switch
# at r = sigma as an event), so no time-step error enters. It reports three ratios of outgoing
# to incoming relative speed: at r >= r_c (`e`, what a far observer sees; the default), at
# contact r = sigma (`e_contact`) and at the LJ minimum (`e_well`). The velocity-Verlet
# integration of an MD engine (`restitution_verlet`) is an independent check.
#
# Run: `python notebooks/01_restitution.py` (small, seconds) or
# `POWDERSHEAR_FULL=1 python notebooks/01_restitution.py` (finer zeta grid, more Verlet checks).

# %%
import _nbutil as nb
import matplotlib.pyplot as plt
import numpy as np
from scipy.optimize import brentq

from md.physics.restitution import (
    FIG1_SPEEDS,
    first_order_loss,
    restitution_coefficient,
    restitution_verlet,
)

SMALL = nb.SMALL
ZETAS = np.linspace(0.0, 3.2, 17 if SMALL else 65)
print(f"size: {'small' if SMALL else 'full'}; incident speeds {FIG1_SPEEDS}")

# %% [markdown]
# ## The curves of Fig. 1

# %%
curves = {}
for v in FIG1_SPEEDS:
    cs = [restitution_coefficient(z, v) for z in ZETAS]
    curves[v] = {"e": np.array([c.e for c in cs]), "e_contact": np.array([c.e_contact for c in cs])}

fig, ax = plt.subplots(figsize=(4.8, 3.6))
for (v, c), ls in zip(curves.items(), ("-", "--"), strict=True):
    ax.plot(ZETAS, c["e"], "k" + ls, label=f"v = {v:.3f} (e at r >= r_c)")
    ax.plot(ZETAS, c["e_contact"], ls, color="tab:red", lw=0.8, label=f"v = {v:.3f} (at r = sigma)")
ax.set_xlabel(r"$\zeta^*$")
ax.set_ylabel("e")
ax.set_xlim(0, 3.2)
ax.legend(fontsize=7)
ax.set_title("Fig. 1: restitution coefficient")
nb.savefig(fig, "fig1_restitution.png")

# %% [markdown]
# Sanity checks of the curves: e = 1 exactly without the dashpot; e decreases with zeta*;
# the faster pair (dashed) is more inelastic, because it spends its contact time deeper in the
# dashpot region with a larger relative speed.

# %%
for v, c in curves.items():
    nb.check(abs(c["e"][0] - 1.0) < 1e-9, "elastic at zeta* = 0", speed=v, e=float(c["e"][0]))
    nb.check(bool(np.all(np.diff(c["e"]) < 0)), "e decreases with zeta*", speed=v)
slow, fast = (curves[v]["e"] for v in FIG1_SPEEDS)
nb.check(bool(np.all(fast[1:] < slow[1:])), "the faster pair is more inelastic at every zeta* > 0")
nb.record(fig1={"zeta": ZETAS, "speeds": list(FIG1_SPEEDS),
                "e": [curves[v]["e"] for v in FIG1_SPEEDS]})

# %% [markdown]
# ## Independent checks of the integration
#
# 1. A direct integration of the whole orbit, r_c -> contact -> r_c, with the force written
#    out here (LSODA, steps <= 1e-3, no event splitting) gives the same e.
# 2. Velocity Verlet with the dashpot's predicted velocity converges to the event-driven value
#    as dt -> 0; the force jumps at r = sigma (dashpot) and r = r_c (truncation), so the error
#    falls only about linearly and not monotonically.
# 3. For small zeta the loss 1 - e_contact^2 is zeta times the dashpot work on the undamped
#    orbit divided by the kinetic energy at contact (`first_order_loss`, a quadrature).

# %%
from scipy.integrate import solve_ivp


def direct_e(zeta, v0, rc=3.0):
    """|v_out/v_in| at r_c from one integration of m_r r'' = -U'(r) - zeta Theta(1 - r) r'."""
    def rhs(t, y):
        r, v = y
        f = 24.0 * (2.0 * r**-13 - r**-7) if r < rc else 0.0
        if r < 1.0:
            f -= zeta * v
        return [v, f / 0.5]

    def out(t, y):
        return y[0] - rc
    out.terminal, out.direction = True, 1.0
    sol = solve_ivp(rhs, (0.0, 200.0), [rc - 1e-12, -v0], method="LSODA", rtol=1e-12, atol=1e-13,
                    events=out, max_step=1e-3)
    return float(sol.y_events[0][0][1]) / v0


for z, v in [(1.0, 1.0), (3.2, FIG1_SPEEDS[1])] if SMALL else [(1.0, 1.0), (3.2, FIG1_SPEEDS[1]),
                                                               (0.5, FIG1_SPEEDS[0]), (2.0, 0.4)]:
    e_dir, e_ev = direct_e(z, v), restitution_coefficient(z, v).e
    nb.check(abs(e_dir - e_ev) < 1e-7, "direct LSODA orbit agrees with the event-driven e",
             zeta=z, speed=v, e_direct=e_dir, e_event=e_ev)

ref = restitution_coefficient(1.0, 1.0).e
dts = [1e-3, 1e-4] if SMALL else [1e-3, 3e-4, 1e-4, 3e-5, 1e-5]
errs = [abs(restitution_verlet(1.0, 1.0, dt) - ref) for dt in dts]
for dt, e in zip(dts, errs, strict=True):
    print(f"velocity Verlet dt = {dt:.1e}: |e - e_event| = {e:.2e}")
nb.check(errs[-1] < 2e-4 and errs[-1] < errs[0] / 5, "velocity Verlet converges to the event-driven e",
         error_largest_dt=errs[0], error_smallest_dt=errs[-1])

slope = first_order_loss(1.0)
z_small = 1e-3
num = (1 - restitution_coefficient(z_small, 1.0).e_contact ** 2) / z_small
nb.check(abs(num - slope) < 0.02 * slope, "first-order loss d(1 - e_contact^2)/d zeta at zeta = 0",
         numerical=float(num), quadrature=float(slope))
num_err = abs(direct_e(1.0, 1.0) - ref)

# %% [markdown]
# ## The paper's example: e = 0.994 at zeta* = 1 and speed sqrt(eps/m)
#
# Measured with the model as printed (Eqs. LJ and dashpot, relative speed 1 at r >= r_c), e is
# 0.976, four times further from 1 than the paper says. No definition of e or of "incident
# speed" gives 0.994 exactly; the table below lists the readings tried. The nearest are the
# ratio measured at the well minimum (0.995) and a four times smaller dashpot, zeta* = 1/4
# (0.9938). The Fig. 1 curves above use the model as printed.

# %%
c = restitution_coefficient(1.0, 1.0)
readings = {
    "relative speed 1, e at r >= r_c (default)": c.e,
    "relative speed 1, e at contact r = sigma": c.e_contact,
    "relative speed 1, e at the LJ minimum": c.e_well,
    "each particle at speed 1 (relative speed 2), e at r >= r_c": restitution_coefficient(1.0, 2.0).e,
    "relative speed 1, zeta* = 1/2 (dashpot on the full mass)": restitution_coefficient(0.5, 1.0).e,
    "relative speed 1, zeta* = 1/4": restitution_coefficient(0.25, 1.0).e,
}
for k, v in readings.items():
    print(f"  {k:62s} e = {v:.4f}")
zeta_match = brentq(lambda z: restitution_coefficient(z, 1.0).e - 0.994, 1e-3, 1.0)
speed_match = brentq(lambda v: restitution_coefficient(1.0, v).e - 0.994, 0.16, 1.0)
print(f"e = 0.994 at speed 1 needs zeta* = {zeta_match:.4f}; at zeta* = 1 it needs speed {speed_match:.3f}")
# the discrepancy is far outside the numerical error of the measurement (direct orbit above)
nb.check(abs(c.e - 0.994) > 1e4 * max(num_err, 1e-9), "paper's e = 0.994 (zeta* = 1, speed 1) not reproduced "
         "by the model as printed (erratum, docs/notebooks.md)", e=c.e, paper=0.994,
         numerical_error=num_err)
nb.record(example={"e": c.e, "e_contact": c.e_contact, "e_well": c.e_well, "paper": 0.994,
                   "zeta_for_0.994": zeta_match, "speed_for_0.994": speed_match,
                   "readings": readings})

fig, ax = plt.subplots(figsize=(4.8, 3.4))
vs = np.linspace(0.2, 3.0, 15 if SMALL else 57)
for z, ls in ((0.25, ":"), (1.0, "-"), (3.2, "--")):
    ax.plot(vs, [restitution_coefficient(z, v).e for v in vs], "k" + ls, label=rf"$\zeta^*$ = {z:g}")
ax.plot([1.0], [0.994], "r*", ms=10, label="paper: 0.994")
ax.plot([1.0], [c.e], "ko", ms=5, label=f"measured: {c.e:.3f}")
ax.set_xlabel(r"incident relative speed $v/\sqrt{\varepsilon/m}$")
ax.set_ylabel("e")
ax.legend(fontsize=7)
ax.set_title("e against incident speed")
nb.savefig(fig, "restitution_speed.png")
nb.write_summary("01_restitution")
