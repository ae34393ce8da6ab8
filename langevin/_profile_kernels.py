"""Numba kernel of tracers moving in z through tabulated profiles (langevin.profile).

Own module (numba's cache keys on the defining file): editing it does not invalidate the
cached kernels of langevin._kernels. Arrays and scalars only.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _interp(tab, s0, ds, s):
    x = (s - s0) / ds
    i = int(math.floor(x))
    n = tab.shape[0]
    if i < 0:
        return tab[0]
    if i >= n - 1:
        return tab[n - 1]
    f = x - i
    return tab[i] * (1.0 - f) + tab[i + 1] * f


@njit(cache=True)
def _reflect(z, vy, vz, lo, hi, V, s0, ds):
    # mirror at the walls; the pooled interface frame maps a crossing tracer onto its image
    # rotated by pi about x: the velocity relative to the local flow changes sign
    for _ in range(4):
        if z < lo:
            z = 2.0 * lo - z
            vb = _interp(V, s0, ds, lo)
            vy = 2.0 * vb - vy
            vz = -vz
        elif z > hi:
            z = 2.0 * hi - z
            vb = _interp(V, s0, ds, hi)
            vy = 2.0 * vb - vy
            vz = -vz
        else:
            break
    return z, vy, vz


@njit(cache=True)
def run_profile_tracers(z, vy, vz, s0, ds, friction, drag, diffusion, force, flow, lo, hi, steps, dt,
                        burn, every, seed, out):
    """Advance tracers (z, v_y, v_z) in place and store samples (z, v_y, v_z) into ``out``
    (samples, N, 3) every ``every`` steps after ``burn`` steps.

    Step: free flight dt/2, Coulomb friction dt/2 on w = v - flow(z) e_y (|w| -> max(|w| - mu F0
    dt/2, 0)), the exact Ornstein-Uhlenbeck step of the drag over dt (w -> e^(-gamma dt) w plus
    noise of variance D (1 - e^(-2 gamma dt)) / gamma; sqrt(2 D dt) at gamma = 0) and the mean
    force dt, friction dt/2, free flight dt/2; the coefficients are taken at the mid-step
    position.
    """
    np.random.seed(seed)  # noqa: NPY002 (numba supports the legacy generator only)
    n = z.shape[0]
    k = 0
    for step in range(steps):
        for i in range(n):
            zi = z[i] + 0.5 * dt * vz[i]
            zi, vyi, vzi = _reflect(zi, vy[i], vz[i], lo, hi, flow, s0, ds)
            mf = _interp(friction, s0, ds, zi)
            dd = _interp(diffusion, s0, ds, zi)
            ff = _interp(force, s0, ds, zi)
            gv = _interp(drag, s0, ds, zi)
            vf = _interp(flow, s0, ds, zi)
            wy = vyi - vf
            wz = vzi
            w = math.sqrt(wy * wy + wz * wz)
            if w > 0.0:
                sh = max(w - 0.5 * dt * mf, 0.0) / w
                wy *= sh
                wz *= sh
            if gv * dt > 1e-8:
                e = math.exp(-gv * dt)
                sd = math.sqrt(dd * (1.0 - e * e) / gv)
            else:
                e = 1.0
                sd = math.sqrt(2.0 * dd * dt)
            wy = e * wy + sd * np.random.standard_normal()  # noqa: NPY002
            wz = e * wz + sd * np.random.standard_normal() + ff * dt  # noqa: NPY002
            w = math.sqrt(wy * wy + wz * wz)
            if w > 0.0:
                sh = max(w - 0.5 * dt * mf, 0.0) / w
                wy *= sh
                wz *= sh
            vyi = wy + vf
            vzi = wz
            zi = zi + 0.5 * dt * vzi
            zi, vyi, vzi = _reflect(zi, vyi, vzi, lo, hi, flow, s0, ds)
            z[i] = zi
            vy[i] = vyi
            vz[i] = vzi
        if step >= burn and (step - burn) % every == 0 and k < out.shape[0]:
            for i in range(n):
                out[k, i, 0] = z[i]
                out[k, i, 1] = vy[i]
                out[k, i, 2] = vz[i]
            k += 1
    return k
