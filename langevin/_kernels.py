"""numba kernels of the tracer ensembles (private; see :mod:`langevin.ensemble`).

Dimensionless model (paper Sec. III B, Eq. EOM2 with q = kappa p, tau = D kappa^2 t, see
kramers.scene)::

    dq = (-q/|q| - nu q - g q_z e_y) dtau + sqrt(2) dW

Sub-flows solved exactly (docs/langevin.md):

* friction F(s): |q| -> max(|q| - s, 0) along q/|q| (the Filippov solution sticks at 0);
* linear part L(s): shear + viscous drag + noise, the Gaussian transition of the linear SDE
  dq = A q dtau + sqrt(2) dW with A = [[-nu, -g], [0, -nu]]: q -> E q + C xi, E = exp(A s),
  C the Cholesky factor of 2 int_0^s exp(A u) exp(A^T u) du (``lin`` array: E_yy = E_zz, E_yz,
  C_yy, C_yz, C_zz; only the lower factor C_zy is zero because we draw z first).

Schemes (integer codes; names in :mod:`langevin.schemes`):

0. Euler-Maruyama, q += b(q) dtau + sqrt(2 dtau) xi with b(0) = 0.
1. Strang splitting F(h/2) L(h) F(h/2), measured after each full step.
2. Lie splitting L(h) then F(h), measured after F.

Tracers are processed in fixed chunks (``chunk_start``), each chunk by one thread, each tracer
with its own random stream: the results do not depend on the number of threads.

Random streams (kept in this module so that numba's cache, which tracks only the defining
file, never mixes stale generator code into the kernels): xoroshiro128++ seeded by
splitmix64. Each tracer owns a 128-bit xoroshiro128++ state derived from ``(seed, tracer index)`` by
splitmix64, so the numbers a tracer sees do not depend on which thread runs it or on how many
threads there are. The state of tracer ``i`` lives in ``state[i, 0:2]`` (uint64).

Normals: the 128-layer ziggurat of Marsaglia & Tsang in Doornik's formulation (ZIGNOR, one
64-bit draw per normal on the fast path, ~99% of draws), :func:`normal_zig`;
:func:`normal_pair` returns two of them. The Box-Muller transform (:func:`box_muller_pair`) is
kept as a reference; it costs a sin, a cos and a log per pair, which the ziggurat avoids
(``python -m langevin bench`` times both).

References: Blackman & Vigna, "Scrambled linear pseudorandom number generators" (2018);
Steele, Lea & Flood, "Fast splittable pseudorandom number generators" (2014); Marsaglia &
Tsang, J. Stat. Softw. 5 (2000); Doornik, "An improved ziggurat method" (2005).

Observables accumulated per (chunk, batch), index k of ``sums[c, b, k]``::

    0 |q|   1 q^2   2 q_y q_z   3 q_y   4 q_z   5 q_y^2   6 q_z^2   7 q_y^4   8 q_z^4
    9 q^4   10 q_y^2 q_z^2
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# ---- random streams ----------------------------------------------------------------------
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TWO_M53 = 1.0 / 9007199254740992.0  # 2**-53
_TWO_PI = 2.0 * np.pi


@njit(cache=True, inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(cache=True)
def splitmix64(x):
    """One splitmix64 output for the 64-bit input ``x`` (a bijective mixer)."""
    z = x + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def seed_streams(seed, first, state):
    """Fill ``state[k] `` with the stream of tracer ``first + k`` for the given 64-bit seed."""
    base = splitmix64(np.uint64(seed))
    for k in range(state.shape[0]):
        key = base ^ splitmix64(np.uint64(first + k) * _GOLDEN)
        s0 = splitmix64(key)
        s1 = splitmix64(s0)
        if s0 == np.uint64(0) and s1 == np.uint64(0):  # pragma: no cover - probability 2^-128
            s1 = _GOLDEN
        state[k, 0] = s0
        state[k, 1] = s1


@njit(cache=True, inline="always")
def next_u64(s0, s1):
    """xoroshiro128++ (49, 21, 28; rotation 17): returns (output, new s0, new s1)."""
    out = _rotl(s0 + s1, 17) + s0
    s1 ^= s0
    n0 = _rotl(s0, 49) ^ s1 ^ (s1 << np.uint64(21))
    n1 = _rotl(s1, 28)
    return out, n0, n1


def _zig_tables(n=128, r=3.442619855899, v=9.91256303526217e-3):
    """Doornik's ZIGNOR tables: x[i] layer edges, ratio[i] = x[i+1]/x[i], f = exp(-x^2/2)."""
    x = np.zeros(n + 1)
    f = lambda t: np.exp(-0.5 * t * t)
    x[0] = v / f(r)
    x[1] = r
    for i in range(2, n):
        x[i] = np.sqrt(-2.0 * np.log(v / x[i - 1] + f(x[i - 1])))
    x[n] = 0.0
    ratio = x[1:] / x[:-1]
    return x, ratio, f(x)


_ZX, _ZR, _ZF = _zig_tables()
_ZIG_R = 3.442619855899
_TWO_M52 = 1.0 / 4503599627370496.0  # 2**-52


@njit(cache=True, inline="always")
def _u01(s0, s1):
    a, s0, s1 = next_u64(s0, s1)
    return (float(a >> np.uint64(11)) + 1.0) * _TWO_M53, s0, s1


@njit(cache=True)
def _normal_slow(i, u, s0, s1):
    """The rare ziggurat branches: the tail (layer 0) and the wedges; then retry."""
    while True:
        if i == 0:
            while True:
                a, s0, s1 = _u01(s0, s1)
                b, s0, s1 = _u01(s0, s1)
                x = np.log(a) / _ZIG_R
                y = np.log(b)
                if -2.0 * y >= x * x:
                    break
            return (x - _ZIG_R) if u < 0.0 else (_ZIG_R - x), s0, s1
        x = u * _ZX[i]
        w, s0, s1 = _u01(s0, s1)
        if _ZF[i + 1] + w * (_ZF[i] - _ZF[i + 1]) < np.exp(-0.5 * x * x):
            return x, s0, s1
        a, s0, s1 = next_u64(s0, s1)
        i = int(a & np.uint64(127))
        u = float(np.int64(a) >> np.int64(11)) * _TWO_M52
        if abs(u) < _ZR[i]:
            return u * _ZX[i], s0, s1


@njit(cache=True, inline="always")
def normal_zig(s0, s1):
    """One standard normal by the ziggurat: returns (z, s0, s1).

    Layer index from the low 7 bits, the signed uniform in [-1, 1) from the top 53 bits of one
    xoroshiro128++ output (all bits of the ++ scrambler are of full quality).
    """
    a, s0, s1 = next_u64(s0, s1)
    i = int(a & np.uint64(127))
    u = float(np.int64(a) >> np.int64(11)) * _TWO_M52
    if abs(u) < _ZR[i]:
        return u * _ZX[i], s0, s1
    return _normal_slow(i, u, s0, s1)


@njit(cache=True, inline="always")
def normal_pair(s0, s1):
    """Two independent standard normals (ziggurat): returns (z1, z2, s0, s1)."""
    z1, s0, s1 = normal_zig(s0, s1)
    z2, s0, s1 = normal_zig(s0, s1)
    return z1, z2, s0, s1


@njit(cache=True, inline="always")
def box_muller_pair(s0, s1):
    """Two independent standard normals by Box-Muller: returns (z1, z2, s0, s1).

    u1 is in (0, 1] (never 0, so the log is finite), u2 in [0, 1).
    """
    a, s0, s1 = next_u64(s0, s1)
    b, s0, s1 = next_u64(s0, s1)
    u1 = (float(a >> np.uint64(11)) + 1.0) * _TWO_M53
    u2 = float(b >> np.uint64(11)) * _TWO_M53
    rad = np.sqrt(-2.0 * np.log(u1))
    ang = _TWO_PI * u2
    return rad * np.cos(ang), rad * np.sin(ang), s0, s1


@njit(cache=True)
def draw_normals(state, n):
    """``n`` pairs of normals from stream ``state[0]`` (for tests): array of shape (n, 2)."""
    out = np.empty((n, 2))
    s0, s1 = state[0, 0], state[0, 1]
    for i in range(n):
        z1, z2, s0, s1 = normal_pair(s0, s1)
        out[i, 0] = z1
        out[i, 1] = z2
    state[0, 0], state[0, 1] = s0, s1
    return out


@njit(cache=True)
def draw_normals_box_muller(state, n):
    """Like :func:`draw_normals` with Box-Muller (reference for tests and the benchmark)."""
    out = np.empty((n, 2))
    s0, s1 = state[0, 0], state[0, 1]
    for i in range(n):
        z1, z2, s0, s1 = box_muller_pair(s0, s1)
        out[i, 0] = z1
        out[i, 1] = z2
    state[0, 0], state[0, 1] = s0, s1
    return out


@njit(cache=True)
def draw_u64(state, n):
    """``n`` raw outputs of stream ``state[0]`` (for tests against a pure-Python reference)."""
    out = np.empty(n, dtype=np.uint64)
    s0, s1 = state[0, 0], state[0, 1]
    for i in range(n):
        out[i], s0, s1 = next_u64(s0, s1)
    state[0, 0], state[0, 1] = s0, s1
    return out

# ---- dynamics ----------------------------------------------------------------------------


N_OBS = 11


@njit(cache=True, inline="always")
def _friction(qy, qz, s):
    """Exact dry-friction flow over time s: returns (qy, qz, |q| before, |q| after)."""
    r = np.sqrt(qy * qy + qz * qz)
    r1 = r - s
    if r1 <= 0.0:
        return 0.0, 0.0, r, 0.0
    f = r1 / r
    return qy * f, qz * f, r, r1


@njit(cache=True, inline="always")
def _bin(x, lo, inv_w, nb):
    k = int(np.floor((x - lo) * inv_w))
    if k < 0 or k >= nb:
        return -1
    return k


GROUP = 8  # tracers advanced in lockstep: their independent dependency chains overlap


@njit(cache=True, parallel=True)
def run_momentum(state, chunk_start, model, schedule, ranges, out):
    """Advance every tracer ``n_burn + n_batches * batch_len`` steps and accumulate.

    Arguments, grouped by role:

    * ``state = (qy, qz, rng)`` (in/out): the states at the measurement point and the streams;
    * ``chunk_start``: tracer c of chunk k is chunk_start[k] <= c < chunk_start[k + 1];
    * ``model = (scheme, h, g, nu, lin)``: scheme code, time step, shear rate, friction and
      the exact linear-flow coefficients ``lin`` (e_d, e_o, c_yy, c_yz, c_zz);
    * ``schedule = (n_burn, n_batches, batch_len, hist_every)``;
    * ``ranges = (hlim, rmax)``: the histogram ranges;
    * ``out = (sums, h2, hy, hz, hr, r_mid, r_end)`` (accumulated): batch sums ``sums[c, b, k]``;
      histograms ``h2[c, iy, iz]``, ``hy[c, i]``, ``hz[c, i]`` on [-hlim, hlim], ``hr[c, i]`` of
      |q| on [0, rmax], sampled every ``hist_every`` steps of the averaging window;
      ``r_mid``/``r_end``: |q| at the end of the first half and at the end of the window.

    Within a chunk, groups of ``GROUP`` tracers advance in lockstep (step-outer, tracer-inner
    loop): one tracer's step is a chain of dependent sqrt/div/normal operations, and
    interleaving independent tracers lets the CPU overlap them, where one tracer at a time
    would wait on each result. The summation order is fixed by the chunk layout, not by the threads.
    """
    qy, qz, rng = state
    scheme, h, g, nu, lin = model
    n_burn, n_batches, batch_len, hist_every = schedule
    hlim, rmax = ranges
    sums, h2, hy, hz, hr, r_mid, r_end = out
    n_chunks = chunk_start.shape[0] - 1
    nb = h2.shape[1]
    nrb = hr.shape[1]
    inv_w = nb / (2.0 * hlim)
    inv_wr = nrb / rmax
    e_d, e_o, c_yy, c_yz, c_zz = lin[0], lin[1], lin[2], lin[3], lin[4]
    sq2h = np.sqrt(2.0 * h)
    half = 0.5 * h
    n_win = n_batches * batch_len
    n_tot = n_burn + n_win
    i_mid = n_burn + n_win // 2 - 1
    for c in prange(n_chunks):
        ys = np.empty(GROUP)
        zs = np.empty(GROUP)
        mys = np.zeros(GROUP)
        mzs = np.zeros(GROUP)
        mrs = np.zeros(GROUP)
        r0s = np.empty(GROUP, dtype=np.uint64)
        r1s = np.empty(GROUP, dtype=np.uint64)
        for g0 in range(chunk_start[c], chunk_start[c + 1], GROUP):
            m = min(GROUP, chunk_start[c + 1] - g0)
            for j in range(m):
                y = qy[g0 + j]
                z = qz[g0 + j]
                mys[j] = y
                mzs[j] = z
                mrs[j] = np.sqrt(y * y + z * z)
                if scheme == 1:  # state between steps is F(h/2) of the measurement point
                    y, z, _r0, _r1 = _friction(y, z, half)
                ys[j] = y
                zs[j] = z
                r0s[j] = rng[g0 + j, 0]
                r1s[j] = rng[g0 + j, 1]
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            a3 = 0.0
            a4 = 0.0
            a5 = 0.0
            a6 = 0.0
            a7 = 0.0
            a8 = 0.0
            a9 = 0.0
            a10 = 0.0
            for n in range(n_tot):
                k = n - n_burn
                do_hist = k >= 0 and k % hist_every == 0  # once per step: idiv is slow
                for j in range(m):
                    y = ys[j]
                    z = zs[j]
                    x1, x2, s0, s1 = normal_pair(r0s[j], r1s[j])
                    r0s[j] = s0
                    r1s[j] = s1
                    if scheme == 0:
                        r = np.sqrt(y * y + z * z)
                        if r > 0.0:
                            inv = 1.0 / r
                            fy = -y * inv
                            fz = -z * inv
                        else:
                            fy = 0.0
                            fz = 0.0
                        ny = y + (fy - nu * y - g * z) * h + sq2h * x1
                        nz = z + (fz - nu * z) * h + sq2h * x2
                        y = ny
                        z = nz
                        my = y
                        mz = z
                        mr = np.sqrt(y * y + z * z)
                    elif scheme == 1:
                        ny = e_d * y + e_o * z + c_yy * x1 + c_yz * x2
                        nz = e_d * z + c_zz * x2
                        r = np.sqrt(ny * ny + nz * nz)
                        rm = r - half
                        rp = r - h
                        if rm > 0.0:
                            inv = 1.0 / r
                            f = rm * inv
                            my = ny * f
                            mz = nz * f
                            mr = rm
                            if rp > 0.0:
                                f = rp * inv
                                y = ny * f
                                z = nz * f
                            else:
                                y = 0.0
                                z = 0.0
                        else:
                            my = 0.0
                            mz = 0.0
                            mr = 0.0
                            y = 0.0
                            z = 0.0
                    else:
                        ny = e_d * y + e_o * z + c_yy * x1 + c_yz * x2
                        nz = e_d * z + c_zz * x2
                        y, z, r, mr = _friction(ny, nz, h)
                        my = y
                        mz = z
                    ys[j] = y
                    zs[j] = z
                    if k >= 0:
                        yy = my * my
                        zz = mz * mz
                        rr = mr * mr
                        a0 += mr
                        a1 += rr
                        a2 += my * mz
                        a3 += my
                        a4 += mz
                        a5 += yy
                        a6 += zz
                        a7 += yy * yy
                        a8 += zz * zz
                        a9 += rr * rr
                        a10 += yy * zz
                        if do_hist:
                            iy = _bin(my, -hlim, inv_w, nb)
                            iz = _bin(mz, -hlim, inv_w, nb)
                            if iy >= 0:
                                hy[c, iy] += 1
                            if iz >= 0:
                                hz[c, iz] += 1
                            if iy >= 0 and iz >= 0:
                                h2[c, iy, iz] += 1
                            ir = _bin(mr, 0.0, inv_wr, nrb)
                            if ir >= 0:
                                hr[c, ir] += 1
                        if n == i_mid:
                            r_mid[g0 + j] = mr
                        if n == n_tot - 1:
                            mys[j] = my
                            mzs[j] = mz
                            mrs[j] = mr
                if k >= 0 and (k + 1) % batch_len == 0:
                    b = k // batch_len
                    sums[c, b, 0] += a0
                    sums[c, b, 1] += a1
                    sums[c, b, 2] += a2
                    sums[c, b, 3] += a3
                    sums[c, b, 4] += a4
                    sums[c, b, 5] += a5
                    sums[c, b, 6] += a6
                    sums[c, b, 7] += a7
                    sums[c, b, 8] += a8
                    sums[c, b, 9] += a9
                    sums[c, b, 10] += a10
                    a0 = 0.0
                    a1 = 0.0
                    a2 = 0.0
                    a3 = 0.0
                    a4 = 0.0
                    a5 = 0.0
                    a6 = 0.0
                    a7 = 0.0
                    a8 = 0.0
                    a9 = 0.0
                    a10 = 0.0
            for j in range(m):
                r_end[g0 + j] = mrs[j]
                qy[g0 + j] = mys[j]
                qz[g0 + j] = mzs[j]
                rng[g0 + j, 0] = r0s[j]
                rng[g0 + j, 1] = r1s[j]


@njit(cache=True)
def step_reference_point(scheme, qy, qz, x1, x2, h, g, nu, lin):
    """One step of one tracer from the measurement point with given normals (for tests).

    Returns the next measurement point. Scheme 1 computes F(h/2) L(h) F(h/2) literally.
    """
    if scheme == 0:
        r = np.sqrt(qy * qy + qz * qz)
        fy = -qy / r if r > 0 else 0.0
        fz = -qz / r if r > 0 else 0.0
        return (qy + (fy - nu * qy - g * qz) * h + np.sqrt(2 * h) * x1,
                qz + (fz - nu * qz) * h + np.sqrt(2 * h) * x2)
    if scheme == 1:
        qy, qz, _a, _b = _friction(qy, qz, 0.5 * h)
    ny = lin[0] * qy + lin[1] * qz + lin[2] * x1 + lin[3] * x2
    nz = lin[0] * qz + lin[4] * x2
    if scheme == 1:
        ny, nz, _a, _b = _friction(ny, nz, 0.5 * h)
    else:
        ny, nz, _a, _b = _friction(ny, nz, h)
    return ny, nz


@njit(cache=True, parallel=True)
def init_exponential(qy, qz, rng):
    """Draw each tracer from exp(-|q|)/(2 pi) (the exact law at g = nu = 0) with its stream:
    |q| = -log(u1 u2) ~ Gamma(2, 1), angle uniform."""
    two_m53 = 1.0 / 9007199254740992.0
    for i in prange(qy.shape[0]):
        s0 = rng[i, 0]
        s1 = rng[i, 1]
        a, s0, s1 = next_u64(s0, s1)
        b, s0, s1 = next_u64(s0, s1)
        c, s0, s1 = next_u64(s0, s1)
        u1 = (float(a >> np.uint64(11)) + 1.0) * two_m53
        u2 = (float(b >> np.uint64(11)) + 1.0) * two_m53
        ang = 2.0 * np.pi * float(c >> np.uint64(11)) * two_m53
        r = -np.log(u1 * u2)
        qy[i] = r * np.cos(ang)
        qz[i] = r * np.sin(ang)
        rng[i, 0] = s0
        rng[i, 1] = s1


@njit(cache=True, inline="always")
def _profile_d(z, z0, d_dense, d_gas, width):
    """D(z) = D_gas + (D_dense - D_gas) (1 - tanh((z - z0)/w)) / 2 (dense side z < z0)."""
    if width <= 0.0:
        return d_dense if z < z0 else d_gas
    return d_gas + (d_dense - d_gas) * 0.5 * (1.0 - np.tanh((z - z0) / width))


@njit(cache=True, parallel=True)
def run_spatial(py, pz, y, z, rng, chunk_start, h, shear, mass, f_dense, f_gas, z0, d_dense,
                d_gas, width, lin, lin_gas, n_burn, n_steps, z_lo, z_hi, sums, crossings, hzh):
    """Momentum and position of each tracer, physical units (paper Eqs. EOM1-EOM2).

    One step: X(h/2) M(h) X(h/2), with X the exact free flight at fixed p,
    y += (p_y/m) s + gamma-dot (z s + p_z s^2 / (2 m)), z += (p_z/m) s, and M the Strang step
    F(h/2) L(h) F(h/2) of the momentum with the friction force f(z) (f_dense for z < z0, else
    f_gas) and the diffusion D(z) at the mid-step position (``lin`` for z < z0, ``lin_gas``
    beyond: linear_flow at D = 1 with that side's viscous drag, the noise factor scaled by
    sqrt(D(z))). Accumulates per chunk and side (0: z < z0, 1: else)
    ``sums[c, side, k]`` with k = 0 count, 1 |p|, 2 p^2, 3 p_y p_z, 4 p_y^2, 5 p_z^2, 6 z;
    ``crossings[c]`` counts sign changes of z - z0 (window only); ``hzh[c, i]`` histogram of z.
    """
    n_chunks = chunk_start.shape[0] - 1
    nbz = hzh.shape[1]
    inv_wz = nbz / (z_hi - z_lo)
    half = 0.5 * h
    im = 1.0 / mass
    for c in prange(n_chunks):
        for i in range(chunk_start[c], chunk_start[c + 1]):
            a = py[i]
            b = pz[i]
            yy = y[i]
            zz = z[i]
            s0 = rng[i, 0]
            s1 = rng[i, 1]
            side_prev = 0 if zz < z0 else 1
            for n in range(n_burn + n_steps):
                # X(h/2)
                yy += a * im * half + shear * (zz * half + b * im * half * half * 0.5)
                zz += b * im * half
                if zz < z0:
                    fr = f_dense
                    e_d, e_o, c_yy, c_yz, c_zz = lin[0], lin[1], lin[2], lin[3], lin[4]
                else:
                    fr = f_gas
                    e_d, e_o = lin_gas[0], lin_gas[1]
                    c_yy, c_yz, c_zz = lin_gas[2], lin_gas[3], lin_gas[4]
                sd = np.sqrt(_profile_d(zz, z0, d_dense, d_gas, width))
                x1, x2, s0, s1 = normal_pair(s0, s1)
                a, b, _r0, _r1 = _friction(a, b, fr * half)
                na = e_d * a + e_o * b + sd * (c_yy * x1 + c_yz * x2)
                nb = e_d * b + sd * c_zz * x2
                a, b, _r0, pr = _friction(na, nb, fr * half)
                # X(h/2)
                yy += a * im * half + shear * (zz * half + b * im * half * half * 0.5)
                zz += b * im * half
                if n >= n_burn:
                    side = 0 if zz < z0 else 1
                    if side != side_prev:
                        crossings[c] += 1
                    side_prev = side
                    pr = np.sqrt(a * a + b * b)
                    sums[c, side, 0] += 1.0
                    sums[c, side, 1] += pr
                    sums[c, side, 2] += pr * pr
                    sums[c, side, 3] += a * b
                    sums[c, side, 4] += a * a
                    sums[c, side, 5] += b * b
                    sums[c, side, 6] += zz
                    k = _bin(zz, z_lo, inv_wz, nbz)
                    if k >= 0:
                        hzh[c, k] += 1
                else:
                    side_prev = 0 if zz < z0 else 1
            py[i] = a
            pz[i] = b
            y[i] = yy
            z[i] = zz
            rng[i, 0] = s0
            rng[i, 1] = s1


@njit(cache=True, parallel=True)
def naive_em_baseline(qy, qz, h, g, n_steps):
    """The naive baseline of the benchmark: Euler-Maruyama with numba's np.random normals
    (per-thread global state, not reproducible across thread counts). Returns the mean of q^2
    over all steps."""
    n = qy.shape[0]
    acc = np.zeros(n)
    sq = np.sqrt(2.0 * h)
    for i in prange(n):
        y = qy[i]
        z = qz[i]
        s = 0.0
        for _ in range(n_steps):
            r = np.sqrt(y * y + z * z)
            fy = -y / r if r > 0 else 0.0
            fz = -z / r if r > 0 else 0.0
            x1 = np.random.standard_normal()  # noqa: NPY002 (numba supports the legacy API)
            x2 = np.random.standard_normal()  # noqa: NPY002
            y, z = y + (fy - g * z) * h + sq * x1, z + fz * h + sq * x2
            s += y * y + z * z
        acc[i] = s
        qy[i] = y
        qz[i] = z
    return acc.sum() / (n * n_steps)
