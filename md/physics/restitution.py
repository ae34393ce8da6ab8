"""Restitution coefficient of a head-on two-body collision (paper Sec. II A, Fig. 1).

Two particles of mass m interact through the LJ potential truncated (not shifted) at r_c
(Eq. LJ) and the dashpot F = -zeta Theta(sigma - r) (v_ij . r_hat) r_hat (Eq. dashpot). In a
head-on collision the relative coordinate r obeys, with the reduced mass m_r = m / 2,

    m_r dv/dt = -U'(r) - zeta Theta(sigma - r) v,      v = dr/dt.

The force vanishes for r >= r_c, so the speed there is the speed "at infinity". Because the
potential is truncated without a shift the dynamics feel U_eff(r) = U(r) - U(r_c) (the step at
r_c exerts no force). The pair falls into the well (depth 1 - |U(r_c)| below the r_c level),
reaches r = sigma with

    v_sigma^2 = v_inf^2 - 2 U_eff(sigma) / m_r,    U_eff(sigma) = -U(r_c) = 0.00548 eps,

is damped only inside r < sigma, and leaves. Consequences measured here (docs/analysis.md):

* a pair whose v_inf^2 < 2 U_eff(sigma) / m_r (v_inf < 0.148 sqrt(eps/m)) turns back before
  sigma: the collision is exactly elastic (e = 1);
* a pair cannot be captured: it leaves r = sigma with energy U_eff(sigma) > 0 above the r_c
  level, so it always escapes (no bound pair in a two-body collision);
* two definitions of e are reported: ``e`` = |v_out| / |v_in| at r >= r_c (the default, what
  a far-field observer sees) and ``e_contact`` = the same ratio at r = sigma, where the dashpot
  switches on.

The integration is an adaptive Runge-Kutta (DOP853) with the dashpot switch at r = sigma as an
event, so no time-step error enters; :func:`restitution_verlet` repeats the measurement with the
velocity-Verlet scheme of an MD engine for comparison.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import quad, solve_ivp

from md.core.pair import dashpot, lj_energy, lj_pair
from powdershear import ParameterError, check_real

__all__ = ["Collision", "restitution_coefficient", "restitution_verlet", "lj_potential",
           "first_order_loss", "FIG1_SPEEDS"]

#: The two incident relative speeds of Fig. 1: 4 sqrt(eps/(pi m)) and 4 sqrt(3 eps/(2 pi m)),
#: the mean relative speeds of Maxwell gases at T = 1 and T = 3/2.
FIG1_SPEEDS = (4.0 * math.sqrt(1.0 / math.pi), 4.0 * math.sqrt(3.0 / (2.0 * math.pi)))


def lj_potential(r, cutoff: float = 3.0):
    """U(r) = 4 (r^-12 - r^-6) for r < r_c, 0 beyond (Eq. LJ, reduced units)."""
    r = np.asarray(r, dtype=float)
    return np.where(r < cutoff, lj_energy(r), 0.0)


def _lj_force(r: float) -> float:
    """-dU/dr for r < r_c (md.core.pair.lj_radial_force, one call less on this hot path)."""
    return lj_pair(r * r)[1] * r


def _dashpot_force(r: float, v: float, zeta: float) -> float:
    """The dashpot force along r_hat for the relative coordinate r with radial velocity v
    (md.core.pair.dashpot with v_ij . r_ij = v r): -zeta v inside sigma."""
    return dashpot(v * r, r * r, zeta)[0] * r


@dataclass(frozen=True)
class Collision:
    """Result of one head-on collision; speeds are relative speeds in sqrt(eps/m)."""

    zeta: float
    speed: float  # incident relative speed at r >= r_c
    e: float  # |v_out| / |v_in| at r >= r_c
    e_contact: float  # the same ratio at r = sigma
    e_well: float  # the same ratio at the LJ minimum r = 2^(1/6) sigma (outside the dashpot)
    speed_contact_in: float
    speed_contact_out: float
    speed_out: float
    contact_time: float  # time spent at r < sigma
    min_distance: float
    touched: bool  # whether the pair reached r < sigma at all
    cutoff: float


def _validate(zeta, speed, cutoff, mass):
    z = check_real("zeta", zeta, 0.0, 100.0)
    v = check_real("speed", speed, 0.0, 100.0, lo_open=True)
    rc = check_real("cutoff", cutoff, 1.2, 10.0)
    m = check_real("mass", mass, 0.0, lo_open=True)
    return z, v, rc, m


def restitution_coefficient(zeta: float, speed: float, cutoff: float = 3.0, mass: float = 1.0,
                            rtol: float = 1e-11) -> Collision:
    """Measure e(zeta*, v) for a head-on collision at incident relative speed ``speed``.

    The pair starts at r = r_c approaching with ``speed`` (beyond r_c nothing acts, so this is
    the same as starting farther away) and is followed until r = r_c again.
    """
    zeta, v0, rc, m = _validate(zeta, speed, cutoff, mass)
    mr = 0.5 * m
    sigma = 1.0
    u_rc = lj_energy(rc)

    def rhs_free(t, y):
        return [y[1], _lj_force(y[0]) / mr]

    def rhs_damped(t, y):
        return [y[1], (_lj_force(y[0]) + _dashpot_force(y[0], y[1], zeta)) / mr]

    def at_sigma(t, y):
        return y[0] - sigma

    at_sigma.terminal = True
    at_sigma.direction = 1.0

    def at_turn(t, y):
        return y[1]

    at_turn.terminal = False
    # Inbound leg outside sigma: conserved energy, closed form for the speed at sigma.
    ueff_sigma = -u_rc  # U(sigma) = 0
    vs2 = v0**2 - 2.0 * ueff_sigma / mr
    if vs2 <= 0.0:
        # turning point outside sigma: elastic; find it from U_eff(r) = mr v0^2 / 2.
        from scipy.optimize import brentq

        rmin = brentq(lambda r: lj_energy(r) - u_rc - 0.5 * mr * v0**2, sigma,
                      2.0 ** (1.0 / 6.0))
        return Collision(zeta, v0, 1.0, float("nan"), 1.0, 0.0, 0.0, v0, 0.0, rmin, False, rc)
    vs_in = math.sqrt(vs2)
    # Inside sigma with the dashpot: from r = sigma (moving inward) until r = sigma again.
    t_scale = sigma / vs_in + 1.0
    sol = solve_ivp(rhs_damped, (0.0, 200.0 * t_scale), [sigma, -vs_in], method="DOP853",
                    rtol=rtol, atol=1e-14, events=(at_sigma, at_turn), dense_output=False)
    # the first event at t = 0 is the start itself; take the one with positive velocity
    ts, ys = sol.t_events[0], sol.y_events[0]
    out = [(t, y) for t, y in zip(ts, ys, strict=True) if y[1] > 0.0 and t > 0.0]
    if not out:
        raise RuntimeError(f"collision did not end within t = {200 * t_scale:g} (zeta={zeta})")
    t_c, y_c = out[0]
    vs_out = float(y_c[1])
    rmin = float(np.min(sol.y[0])) if len(sol.t_events[1]) == 0 else float(sol.y_events[1][0][0])
    # Outbound leg: energy conservation back to r_c.
    v_out = math.sqrt(vs_out**2 + 2.0 * ueff_sigma / mr)
    drop = 2.0 * 1.0 / mr  # U(sigma) - U(2^(1/6) sigma) = eps
    e_well = math.sqrt((vs_out**2 + drop) / (vs_in**2 + drop))
    return Collision(zeta, v0, v_out / v0, vs_out / vs_in, e_well, vs_in, vs_out, v_out,
                     float(t_c), rmin, True, rc)


def first_order_loss(speed: float, cutoff: float = 3.0, mass: float = 1.0) -> float:
    """d(1 - e_contact^2)/d zeta at zeta = 0: the dashpot work 2 int_{r_t}^{sigma} v(r) dr on the
    undamped orbit divided by the kinetic energy m_r v_sigma^2 / 2 (an independent check)."""
    from scipy.optimize import brentq

    mr = 0.5 * check_real("mass", mass, 0.0, lo_open=True)
    rc = check_real("cutoff", cutoff, 1.2, 10.0)
    v0 = check_real("speed", speed, 0.0, lo_open=True)
    u_rc = lj_energy(rc)
    vs2 = v0**2 + 2.0 * u_rc / mr
    if vs2 <= 0:
        return 0.0
    e_kin = 0.5 * mr * vs2  # at sigma, where U = 0
    rt = brentq(lambda r: lj_energy(r) - e_kin, 0.3, 1.0)

    def v_of_r(r):
        return math.sqrt(max(2.0 * (e_kin - lj_energy(r)) / mr, 0.0))

    integral, _ = quad(v_of_r, rt, 1.0, limit=200)
    return 2.0 * integral / e_kin


def restitution_verlet(zeta: float, speed: float, dt: float, cutoff: float = 3.0,
                       mass: float = 1.0) -> float:
    """e at r >= r_c from a velocity-Verlet integration of the two particles (half-step velocity
    in the dashpot, as an MD engine with velocity-dependent forces does); converges to
    :func:`restitution_coefficient` as dt -> 0."""
    zeta, v0, rc, m = _validate(zeta, speed, cutoff, mass)
    dt = check_real("dt", dt, 0.0, 0.1, lo_open=True)
    r, v = rc, -v0  # relative coordinate and velocity
    mr = 0.5 * m

    def force(r, v):
        if r >= rc:
            return 0.0
        f = _lj_force(r)
        if r < 1.0:
            f += _dashpot_force(r, v, zeta)
        return f

    a = force(r, v) / mr
    for _ in range(int(200.0 / dt) + 10):
        vh = v + 0.5 * dt * a
        r = r + dt * vh
        # velocity-dependent force: predict v with the old acceleration, then correct once
        a_new = force(r, vh + 0.5 * dt * a) / mr
        v = vh + 0.5 * dt * a_new
        a_new = force(r, v) / mr
        v = vh + 0.5 * dt * a_new
        a = a_new
        if r >= rc and v > 0:
            return abs(v) / v0
    raise RuntimeError("collision did not end")


def fig1_curve(zetas, speeds=FIG1_SPEEDS, cutoff: float = 3.0) -> dict:
    """e(zeta*) for each incident speed (the curves of Fig. 1)."""
    zetas = np.asarray(zetas, dtype=float)
    if zetas.ndim != 1 or zetas.size == 0:
        raise ParameterError("zetas", zetas.shape, "a non-empty 1D list")
    out = {"zeta": zetas.tolist(), "curves": []}
    for v in speeds:
        cs = [restitution_coefficient(z, v, cutoff) for z in zetas]
        out["curves"].append({"speed": float(v), "e": [c.e for c in cs],
                              "e_contact": [c.e_contact for c in cs]})
    return out
