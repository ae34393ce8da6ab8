"""Force, dashpot, virial and neighbour-list kernels against brute-force O(N^2) NumPy sums."""

import numpy as np
import pytest

from md.core import _kernels as K
from md.core.box import Box
from md.core.neighbors import NeighborList, shear_norm

MODES = {"periodic": 0, "lees-edwards": 1, "walls": 2}


def random_config(N, L, rng, dmin=0.8, walls=False):
    """Random positions with pair distances >= dmin (random sequential addition, brute force)."""
    pos = np.empty((0, 3))
    while len(pos) < N:
        p = rng.uniform(-L / 2, L / 2, 3)
        if len(pos):
            d = pos - p
            d -= L * np.round(d / L)
            if np.min(np.einsum("ij,ij->i", d, d)) < dmin**2:
                continue
        pos = np.vstack([pos, p])
    return pos


def ref_pairs(pos, vel, L, delta, gamma, boundary, rc, zeta, eshift=0.0):
    """All pairs i < j in plain NumPy: (forces, U, virial, dashpot virial, dissipation, power)."""
    N = len(pos)
    i, j = np.triu_indices(N, 1)
    d = pos[i] - pos[j]
    dv = vel[i] - vel[j]
    n = np.zeros(len(i))
    if boundary == "lees-edwards":
        n = np.round(d[:, 2] / L)
        d[:, 2] -= n * L
        d[:, 1] -= n * delta
        dv[:, 1] -= n * gamma * L
    elif boundary == "periodic":
        d[:, 2] -= L * np.round(d[:, 2] / L)
    d[:, :2] -= L * np.round(d[:, :2] / L)
    r2 = np.einsum("ij,ij->i", d, d)
    m = r2 < rc * rc
    d, dv, n, r2, i, j = d[m], dv[m], n[m], r2[m], i[m], j[m]
    r = np.sqrt(r2)
    U = np.sum(4 * (r**-12 - r**-6) + eshift)
    fc = (24 * (2 * r**-12 - r**-6) / r2)[:, None] * d  # on i
    rhat = d / r[:, None]
    vn = np.einsum("ij,ij->i", dv, rhat)
    core = r < 1.0
    fd = -zeta * (core * vn)[:, None] * rhat
    F = np.zeros((N, 3))
    ft = fc + fd
    np.add.at(F, i, ft)
    np.add.at(F, j, -ft)

    def vir(f):
        return np.array([np.sum(d[:, a] * f[:, b]) for a, b in
                         ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))])

    diss = zeta * np.sum(core * vn**2)
    power = gamma * L * np.sum(n * ft[:, 1])
    return F, U, vir(fc), vir(fd), diss, power


def run_kernels(pos, vel, box, rc, skin, zeta, eshift=0.0, dashpot=True):
    nl = NeighborList(len(pos), rc, skin, density=1.0)
    pos = pos.copy()
    perm = nl.build(pos, box)
    if perm is not None:
        vel = vel[perm]
    else:
        perm = np.arange(len(pos))
    fbuf = np.zeros((K.NCHUNK, len(pos), 3))
    acc = np.zeros((K.NCHUNK, K.NACC))
    F = np.zeros((len(pos), 3))
    gL = box.shear_rate * box.L
    if dashpot:
        K.forces_lj_dashpot(pos, vel, nl.nl, nl.cnt, nl.bounds, box.L, box.offset, gL, box.mode, rc * rc,
                            zeta, True, fbuf, acc, F)
    else:
        K.forces_lj(pos, nl.nl, nl.cnt, nl.bounds, box.L, box.offset, gL, box.mode, rc * rc, eshift, True,
                    fbuf, acc, F)
    return perm, pos, vel, F, acc.sum(axis=0), nl


CASES = [
    # boundary, L, N, cutoff, skin  (small boxes use the O(N^2) list, larger ones the cells)
    ("lees-edwards", 6.7, 90, 3.0, 0.3),
    ("lees-edwards", 8.0, 250, 1.5, 0.3),
    ("lees-edwards", 11.5, 700, 3.0, 0.5),
    ("periodic", 8.0, 250, 1.5, 0.3),
    ("walls", 8.0, 250, 1.5, 0.3),
    ("walls", 6.7, 90, 3.0, 0.3),
]


@pytest.mark.parametrize("boundary,L,N,rc,skin", CASES)
def test_forces_match_brute_force(boundary, L, N, rc, skin):
    rng = np.random.default_rng(hash((boundary, N)) % 2**32)
    gamma, zeta = 0.63, 1.58
    pos0 = random_config(N, L, rng)
    methods = set()
    for delta in (0.0, rng.uniform(-L / 2, L / 2), -L / 2):
        box = Box(L, gamma, delta, boundary, rc + skin)
        vel0 = rng.normal(size=(N, 3))
        vel0[:, 1] += gamma * pos0[:, 2]
        perm, pos, vel, F, a, nl = run_kernels(pos0, vel0, box, rc, skin, zeta)
        sphere = nl._sphere_grid(box, 0.5 * skin) is not None
        assert nl.method == ("sphere" if sphere else "all-pairs")
        methods.add(nl.method)
        Fr, U, vir, dvir, diss, power = ref_pairs(pos0, vel0, L, box.offset, gamma, boundary, rc,
                                                  zeta)
        scale = np.abs(Fr).max()
        np.testing.assert_allclose(F, Fr[perm], atol=1e-11 * scale)
        assert a[K.A_U] == pytest.approx(U, rel=1e-12, abs=1e-10)
        np.testing.assert_allclose(a[K.A_VIR:K.A_VIR + 6], vir, rtol=1e-11, atol=1e-9)
        np.testing.assert_allclose(a[K.A_DVIR:K.A_DVIR + 6], dvir, rtol=1e-11, atol=1e-9)
        assert a[K.A_DISS] == pytest.approx(diss, rel=1e-11)
        assert a[K.A_POWER] == pytest.approx(power, rel=1e-10, abs=1e-9)
        assert np.abs(F.sum(axis=0)).max() < 1e-9 * scale  # Newton's third law
        if boundary == "lees-edwards" and delta != 0.0:
            assert diss > 0 and power != 0.0
    # the spherical stencil fits every box but the smallest (then the O(N^2) loop)
    assert methods == ({"all-pairs"} if L < 7 else {"sphere"})


def test_conservative_kernel_and_wca_shift():
    rng = np.random.default_rng(5)
    L, N = 8.0, 250
    pos0 = random_config(N, L, rng, dmin=0.9)
    vel0 = rng.normal(size=(N, 3))
    box = Box(L, 0.4, 1.1, "lees-edwards", 2 ** (1 / 6) + 0.3)
    wca = 2 ** (1 / 6)
    perm, _, _, F, a, _ = run_kernels(pos0, vel0, box, wca, 0.3, 0.0, eshift=1.0, dashpot=False)
    Fr, U, vir, dvir, diss, power = ref_pairs(pos0, vel0, L, box.offset, 0.4, "lees-edwards", wca,
                                              0.0, eshift=1.0)
    np.testing.assert_allclose(F, Fr[perm], atol=1e-11 * np.abs(Fr).max())
    assert a[K.A_U] == pytest.approx(U, rel=1e-12)
    assert a[K.A_U] >= 0  # WCA is purely repulsive and shifted to zero at its cutoff
    np.testing.assert_array_equal(a[K.A_DVIR:K.A_DVIR + 7], 0.0)


@pytest.mark.parametrize("boundary", ["lees-edwards", "walls", "periodic"])
def test_neighbor_list_has_every_pair(boundary):
    rng = np.random.default_rng(7)
    L, N, rc, skin = 9.0, 400, 1.6, 0.4
    pos0 = random_config(N, L, rng, dmin=0.7)
    box = Box(L, 0.5, 2.9, boundary, rc + skin)
    # too small a capacity on purpose: it regrows
    nl = NeighborList(N, rc, skin, density=0.05)
    pos = pos0.copy()
    perm = nl.build(pos, box)
    assert nl.method == "sphere"
    np.testing.assert_array_equal(pos, pos0[perm])
    got = {tuple(sorted(p)) for p in nl.pair_array()}
    d, _ = box.minimum_image(pos[:, None, :] - pos[None, :, :])
    r = np.linalg.norm(d, axis=-1)
    i, j = np.nonzero(np.triu(r < rc + skin, 1))
    want = set(zip(i.tolist(), j.tolist(), strict=True))
    assert got == want
    assert len(nl.pair_array()) == len(got)  # each pair once


@pytest.mark.parametrize("boundary", ["lees-edwards", "walls"])
@pytest.mark.parametrize("L", [9.0, 4.5])
def test_neighbor_list_per_particle_skins(boundary, L):
    """Pairs within rc + sk_i + sk_j, sk the per-particle half skins (carried through the sort)."""
    rng = np.random.default_rng(8)
    N, rc, skin = (400, 1.6, 0.4) if L > 6 else (50, 1.2, 0.3)
    pos = random_config(N, L, rng, dmin=0.7)
    box = Box(L, 0.5, 1.7, boundary, rc + 1.5 * skin)
    nl = NeighborList(N, rc, skin, density=0.05)
    nl.sk = rng.uniform(0.5, 1.5, N) * 0.5 * skin
    sk0 = nl.sk.copy()
    p = pos.copy()
    perm = nl.build(p, box)
    assert nl.method == "sphere"  # it fits the small box too (a grid refined along z)
    if perm is not None:
        np.testing.assert_array_equal(nl.sk, sk0[perm])
    got = {tuple(sorted(q)) for q in nl.pair_array()}
    d, _ = box.minimum_image(p[:, None, :] - p[None, :, :])
    r = np.linalg.norm(d, axis=-1)
    i, j = np.nonzero(np.triu(r < rc + nl.sk[:, None] + nl.sk[None, :], 1))
    assert got == set(zip(i.tolist(), j.tolist(), strict=True))
    assert len(got) < np.count_nonzero(np.triu(r < rc + skin * 0.75 * 2, 1))


def test_shear_norm_bounds_the_affine_strain():
    rng = np.random.default_rng(3)
    for eps in (0.0, 0.01, 0.3, 2.0):
        A = np.array([[1.0, eps], [0.0, 1.0]])
        assert shear_norm(eps) == pytest.approx(np.linalg.norm(np.linalg.inv(A), 2), rel=1e-12)
        s = rng.normal(size=(1000, 2))
        assert np.all(np.linalg.norm(s, axis=1) <= shear_norm(eps) * np.linalg.norm(s @ A.T, axis=1)
                      * (1 + 1e-12))


@pytest.mark.parametrize("boundary", ["lees-edwards", "walls"])
def test_kick_drift_matches_numpy(boundary):
    rng = np.random.default_rng(11)
    L, N, dt, g = 7.0, 64, 0.01, 0.6
    pos = rng.uniform(-L / 2, L / 2, size=(N, 3))
    pos[:5, 2] = L / 2 - 1e-3  # these cross the top boundary
    vel = rng.normal(size=(N, 3))
    vel[:5, 2] = 1.0
    F = rng.normal(size=(N, 3)) * 5
    xref = pos + rng.normal(size=(N, 3)) * 0.05
    uref = g * xref[:, 2] + rng.normal(size=N) * 0.3  # a reference flow other than the affine one
    sk = rng.uniform(0.1, 0.4, N)  # per-particle half skins
    nrm = 1.07  # bound on the strain's ||A^-1||
    tb, delta_new = 0.07, 1.3
    mode = MODES[boundary]
    box = Box(L, g, delta_new, boundary)
    # NumPy reference
    vh = vel + 0.5 * dt * F
    dstep = np.max(np.linalg.norm(dt * (vh - np.outer(g * pos[:, 2], [0, 1, 0])), axis=1))
    if boundary == "walls":
        # reflection at the midpoint of the step: x += dt/2 (v + R v), z unchanged
        r_new, v_new = pos + dt * vh, vh.copy()
        hit = np.abs(r_new[:, 2] + 0.0) >= L / 2
        hit |= r_new[:, 2] < -L / 2
        uw = np.where(r_new[:, 2] > 0, 0.5, -0.5) * g * L
        v_new[hit, 1] = 2 * uw[hit] - vh[hit, 1]
        v_new[hit, 2] = -vh[hit, 2]
        r_new[hit, 2] = pos[hit, 2]
        r_new[hit, 1] = pos[hit, 1] + 0.5 * dt * (vh[hit, 1] + v_new[hit, 1])
        r_new, _, _ = Box(L, 0.0, 0.0, "periodic").wrap(r_new, v_new)
        ncross = int(hit.sum())
    else:
        r_new, v_new, ncross = box.wrap(pos + dt * vh, vh)
    jumpK = 0.5 * np.sum(v_new**2 - vh**2)
    vp = v_new + 0.5 * dt * F
    disp = r_new - xref
    disp[:, 1] -= uref * tb
    disp, _ = box.minimum_image(disp)
    b = np.sort(nrm * np.linalg.norm(disp, axis=1) - sk)  # the excesses over the half skins
    # kernel
    p, v, vpred, dacc = pos.copy(), vel.copy(), np.zeros((N, 3)), np.zeros((K.NCHUNK, K.NDRIFT))
    K.kick_drift(p, v, F, vpred, xref, uref, sk, nrm, tb, dt, L, delta_new, g, mode, True, dacc)
    np.testing.assert_allclose(p, r_new, atol=1e-13)
    np.testing.assert_allclose(v, v_new, atol=1e-13)
    np.testing.assert_allclose(vpred, vp, atol=1e-13)
    assert ncross == 5 and dacc[:, K.D_CROSS].sum() == 5
    assert dacc[:, K.D_JUMP].sum() == pytest.approx(jumpK, rel=1e-12)
    assert dacc[:, K.D_STEP].max() == pytest.approx(dstep, rel=1e-12)
    top = np.sort(np.concatenate([dacc[:, K.D_BUILD1], dacc[:, K.D_BUILD2]]))
    assert top[-1] == pytest.approx(b[-1], rel=1e-12) and top[-2] == pytest.approx(b[-2], rel=1e-12)
    K.kick(v, F, dt)
    np.testing.assert_allclose(v, v_new + 0.5 * dt * F, atol=1e-13)


@pytest.mark.parametrize("rc,skin", [(1.5, 0.3), (3.0, 0.5)])
def test_observation_flag_changes_only_the_observables(rc, skin):
    """full=False and the lean kernels (steps without observers) give the same forces, power
    and dissipation bit for bit, and skip U, the virials and the pair count. The lean kernels
    take short rows in one pass and the others in three (K.SHORT_ROW): rc = 1.5 has only short
    rows, rc = 3 both kinds."""
    rng = np.random.default_rng(13)
    L, N = 8.0, 250
    pos = random_config(N, L, rng)
    vel = rng.normal(size=(N, 3))
    box = Box(L, 0.6, 2.2, "lees-edwards", rc + skin)
    nl = NeighborList(N, rc, skin)
    perm = nl.build(pos, box)
    if rc == 1.5:
        assert nl.cnt.max() < K.SHORT_ROW
    else:
        assert nl.cnt.min() < K.SHORT_ROW <= nl.cnt.max() and np.mean(nl.cnt >= K.SHORT_ROW) > 0.5
    if perm is not None:  # None: the O(N^2) build (rc = 3 in this box), nothing moved
        vel = vel[perm]
    out = []
    for full in (True, False):
        fbuf = np.zeros((K.NCHUNK, N, 3))
        acc = np.zeros((K.NCHUNK, K.NACC))
        F = np.zeros((N, 3))
        K.forces_lj_dashpot(pos, vel, nl.nl, nl.cnt, nl.bounds, L, box.offset, 0.6 * L, box.mode, rc * rc,
                            1.5, full, fbuf, acc, F)
        out.append((F, acc.sum(axis=0)))
    for lean in (K.forces_lj_dashpot_lean, K.forces_lj_lean):
        fbuf = np.zeros((K.NCHUNK, N, 3))
        acc = np.zeros((K.NCHUNK, K.NACC))
        F = np.zeros((N, 3))
        if lean is K.forces_lj_dashpot_lean:
            lean(pos, vel, nl.nl, nl.cnt, nl.bounds, L, box.offset, 0.6 * L, box.mode, rc * rc, 1.5, fbuf,
                 acc, F)
            np.testing.assert_array_equal(F, out[0][0])
            assert acc.sum(axis=0)[K.A_DISS] == out[0][1][K.A_DISS]
        else:
            lean(pos, nl.nl, nl.cnt, nl.bounds, L, box.offset, 0.6 * L, box.mode, rc * rc, 0.0, fbuf, acc, F)
            Ff = np.zeros((N, 3))
            acc2 = np.zeros((K.NCHUNK, K.NACC))
            K.forces_lj(pos, nl.nl, nl.cnt, nl.bounds, L, box.offset, 0.6 * L, box.mode, rc * rc, 0.0, True,
                        np.zeros((K.NCHUNK, N, 3)), acc2, Ff)
            np.testing.assert_array_equal(F, Ff)
            assert acc.sum(axis=0)[K.A_POWER] == acc2.sum(axis=0)[K.A_POWER]
    (F1, a1), (F0, a0) = out
    np.testing.assert_array_equal(F1, F0)
    assert a1[K.A_POWER] == a0[K.A_POWER] and a1[K.A_DISS] == a0[K.A_DISS]
    assert a1[K.A_PAIRS] > 0 and a1[K.A_U] != 0.0
    assert a0[K.A_PAIRS] == 0 and a0[K.A_U] == 0.0 and np.all(a0[K.A_VIR:K.A_DVIR + 6] == 0.0)


def test_pair_helpers_compiled_equal_numpy_and_the_textbook_forms():
    # md.core.pair is the one place of the LJ and dashpot formulas; the kernels inline it compiled
    from md.core import pair

    rng = np.random.default_rng(7)
    r = rng.uniform(0.8, 3.2, 200)
    r2 = r * r
    u, fr = pair.lj_pair(r2)
    for k in range(0, 200, 7):  # the inlined helper, called on scalars, gives the same bits
        uk, fk = K.lj_pair(r2[k], 9.0)
        inside = r2[k] < 9.0
        assert (uk, fk) == ((u[k], fr[k]) if inside else (0.0, 0.0))
        g, q = K.dashpot(0.3 * r[k], r2[k], 1.7)
        assert (g, q) == pair.dashpot(0.3 * r[k], r2[k], 1.7)
    np.testing.assert_allclose(u, 4 * (r**-12 - r**-6), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pair.lj_radial_force(r), 24 * (2 * r**-13 - r**-7), rtol=1e-12, atol=1e-15)
    # dashpot: g r_ij = -zeta (v . r_hat) r_hat and q = zeta (v . r_hat)^2, for a 3D pair
    d, v = rng.normal(size=3) * 0.5, rng.normal(size=3)
    g, q = pair.dashpot(v @ d, d @ d, 2.0)
    rh = d / np.linalg.norm(d)
    np.testing.assert_allclose(g * d, -2.0 * (v @ rh) * rh, rtol=1e-13)
    assert q == pytest.approx(2.0 * (v @ rh) ** 2, rel=1e-13)


def test_row_distance_is_the_parallelogram_distance():
    """K._row_dist2 (the spherical stencil's (y, z) distance from a particle to a row of sheared
    cells) against the minimum over a dense sampling of the parallelogram
    {(L u + delta v, L v)}: never above it (the pruning must be conservative) and equal to it
    within the sampling's resolution."""
    rng = np.random.default_rng(21)
    L = 10.0
    for _ in range(300):
        delta = rng.uniform(-L / 2, L / 2)
        u0, v0 = rng.uniform(-0.6, 0.5, 2)
        u1, v1 = u0 + rng.uniform(0.01, 0.3), v0 + rng.uniform(0.01, 0.3)
        d2 = K._row_dist2(u0, u1, v0, v1, L, delta, 1 / L**2, 1 / (L**2 + delta**2))
        u, v = np.meshgrid(np.linspace(u0, u1, 301), np.linspace(v0, v1, 301))
        s2 = ((L * u + delta * v) ** 2 + (L * v) ** 2).min()
        h = L * max(u1 - u0, v1 - v0) / 300 * 1.5  # the sampling's resolution (sheared grid)
        assert d2 <= s2 * (1 + 1e-12) + 1e-12
        assert np.sqrt(s2) - np.sqrt(d2) <= h


@pytest.mark.parametrize("boundary", ["lees-edwards", "walls", "periodic"])
def test_sphere_stencil_has_every_pair_whatever_the_shift(boundary):
    """The spherical stencil's list equals the brute-force set of pairs within rc + sk_i + sk_j
    for Lees-Edwards offsets across [-L/2, L/2] (both ends included), per-particle skins up to
    three times the base, particles on cell faces and on the box faces, a dense slab (the
    plate) in a dilute gas, and box sizes where the grid must be refined to fit the stencil."""
    rng = np.random.default_rng({"lees-edwards": 1, "walls": 2, "periodic": 3}[boundary])
    for trial in range(6):
        L = rng.uniform(10.0, 13.0)
        rc, skin = rng.uniform(1.2, 2.5), rng.uniform(0.1, 0.5)
        N = int(0.3 * L**3)
        pos = rng.uniform(-L / 2, L / 2, (N, 3))
        pos[: N // 2, 2] = rng.uniform(-1.5, 1.5, N // 2)  # a dense slab
        q = pos[N // 2: N // 2 + N // 6]
        q[:] = np.round(q / (L / 12)) * (L / 12)  # on cell faces (any grid of L/12-multiples)
        q[: 5] = -L / 2  # on the box faces
        pos[pos >= L / 2] -= L
        delta = 0.0
        if boundary == "lees-edwards":
            delta = [L / 2, -L / 2, 0.0][trial] if trial < 3 else rng.uniform(-L / 2, L / 2)
        box = Box(L, 0.4 if boundary != "periodic" else 0.0, delta, boundary, rc + skin)
        sk = np.full(N, 0.5 * skin)
        if trial % 2:
            sk = np.clip(0.5 * skin * rng.exponential(1.0, N), 0.5 * skin, 1.5 * skin)
        nl = NeighborList(N, rc, skin, density=0.05)
        nl.sk = sk.copy()
        p = pos.copy()
        perm = nl.build(p, box)
        assert nl.method == "sphere"
        ids = np.arange(N) if perm is None else perm
        P = ids[nl.pair_array()]
        got = set(zip(P.min(axis=1).tolist(), P.max(axis=1).tolist(), strict=True))
        assert len(got) == len(P)  # each pair once
        iu = np.triu_indices(N, 1)
        d, _ = box.minimum_image(pos[iu[0]] - pos[iu[1]])
        m = np.einsum("ij,ij->i", d, d) < (rc + sk[iu[0]] + sk[iu[1]]) ** 2
        assert got == set(zip(iu[0][m].tolist(), iu[1][m].tolist(), strict=True))


@pytest.mark.parametrize("counts", ["slab", "zeros", "few"])
def test_pair_chunks_split_the_listed_pairs_evenly(counts):
    """K.pair_chunks: contiguous row ranges covering 0..N, each within one row's count of an
    equal share of the pairs (the rows of a dense slab are one contiguous range of the sorted
    order, so equal index ranges would put them on one thread)."""
    rng = np.random.default_rng(5)
    N = {"slab": 3000, "zeros": 50, "few": 5}[counts]
    cnt = rng.integers(0, 30, N)
    if counts == "slab":
        cnt[1000:1600] += 200  # a dense range of rows
    elif counts == "zeros":
        cnt[:] = 0
    bounds = np.full(K.NCHUNK + 1, -1, np.int64)
    K.pair_chunks(cnt, K.NCHUNK, bounds)
    assert bounds[0] == 0 and bounds[-1] == N and np.all(np.diff(bounds) >= 0)
    share = cnt.sum() / K.NCHUNK
    per = np.array([cnt[bounds[c]:bounds[c + 1]].sum() for c in range(K.NCHUNK)])
    assert per.sum() == cnt.sum()
    if cnt.sum():
        assert np.all(np.abs(per - share) <= cnt.max())


def test_forces_do_not_depend_on_the_chunks_beyond_rounding():
    """The chunks only change the order of the sums: balanced chunks (the build's) against
    equal index ranges give the same forces to rounding, and the lean kernel equals the full
    one bit for bit for either split."""
    rng = np.random.default_rng(21)
    L, N, rc, skin = 8.0, 250, 1.5, 0.3
    pos = random_config(N, L, rng)
    pos[:, 2] *= 0.4  # a slab: most pairs in a few rows of the sorted order
    vel = rng.normal(size=(N, 3))
    box = Box(L, 0.6, 2.2, "lees-edwards", rc + skin)
    nl = NeighborList(N, rc, skin)
    vel = vel[nl.build(pos, box)]
    even = (np.arange(K.NCHUNK + 1) * N) // K.NCHUNK
    assert not np.array_equal(even, nl.bounds)
    out = {}
    for name, bd in (("balanced", nl.bounds), ("even", even)):
        F, Fl = np.zeros((N, 3)), np.zeros((N, 3))
        acc, accl = np.zeros((K.NCHUNK, K.NACC)), np.zeros((K.NCHUNK, K.NACC))
        K.forces_lj_dashpot(pos, vel, nl.nl, nl.cnt, bd, L, box.offset, 0.6 * L, box.mode,
                            rc * rc, 1.5, True, np.zeros((K.NCHUNK, N, 3)), acc, F)
        K.forces_lj_dashpot_lean(pos, vel, nl.nl, nl.cnt, bd, L, box.offset, 0.6 * L, box.mode,
                                 rc * rc, 1.5, np.zeros((K.NCHUNK, N, 3)), accl, Fl)
        np.testing.assert_array_equal(F, Fl)
        out[name] = (F, acc.sum(axis=0))
    scale = np.abs(out["even"][0]).max()
    np.testing.assert_allclose(out["balanced"][0], out["even"][0], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(out["balanced"][1], out["even"][1], rtol=1e-10)
