"""The Verlet-list rebuild rules (md/core/neighbors.py): the streaming-profile reference against NumPy,
its Lipschitz bound, the adaptive skins, and the list against brute force at every step of runs
in the clustered states (plate+gas, cylinder+gas, droplet+gas), where a missed pair would show."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from md.core import _kernels as K
from md.core.box import Box
from md.core.neighbors import NeighborList
from md.engine import Simulation
from md.engine.initial import _fill_gas, _lattice, cylinder_start, plate_start
from md.scene import MDScene

MODES = {"lees-edwards": 1, "walls": 2}


def _profile_numpy(z, vy, L, g, nb, boundary):
    k = np.clip(((z / L + 0.5) * nb).astype(int), 0, nb - 1)
    cnt = np.bincount(k, minlength=nb)
    s = np.bincount(k, weights=vy - g * z, minlength=nb)
    w = np.where(cnt > 0, s / np.maximum(cnt, 1), 0.0)
    centres = (np.arange(nb) + 0.5) * L / nb - L / 2
    if boundary == "lees-edwards":  # w periodic
        wz = np.interp(z, np.r_[centres[-1] - L, centres, centres[0] + L], np.r_[w[-1], w, w[0]])
    else:  # flat beyond the end centres
        wz = np.interp(z, centres, w)
    return w, g * z + wz


@pytest.mark.parametrize("boundary", ["lees-edwards", "walls"])
@pytest.mark.parametrize("nb", [1, 2, 7])
def test_profile_and_reference_velocity_match_numpy(boundary, nb):
    rng = np.random.default_rng(nb)
    L, g, N = 9.0, 0.7, 300
    pos = rng.uniform(-L / 2, L / 2, (N, 3))
    vel = rng.normal(size=(N, 3))
    vel[:, 1] += np.where(np.abs(pos[:, 2]) < 2, 0.3, g * pos[:, 2])  # a plate-like profile
    if nb == 7:
        pos[np.abs(pos[:, 2] - 0.5) < 0.7, 2] = 3.0  # an empty bin
    w = np.zeros(nb)
    u = np.zeros(N)
    G = K.flow_profile(pos, vel, L, g, MODES[boundary], nb, w)
    K.reference_velocity(pos, L, g, MODES[boundary], w, u)
    w_ref, u_ref = _profile_numpy(pos[:, 2], vel[:, 1], L, g, nb, boundary)
    np.testing.assert_allclose(w, w_ref, atol=1e-12)
    np.testing.assert_allclose(u, u_ref, atol=1e-12)
    # G is the largest slope of u, and bounds |u(z1) - u(z2)| / |z1 - z2| for any two points,
    # including a point and the image of another (u(z + n L) = u(z) + n gamma-dot L)
    grid = np.zeros((4001, 3))
    grid[:, 2] = np.linspace(-L / 2, L / 2, 4001, endpoint=False)
    ug = np.zeros(len(grid))
    K.reference_velocity(grid, L, g, MODES[boundary], w, ug)
    assert G == pytest.approx(np.max(np.abs(np.diff(ug) / np.diff(grid[:, 2]))), rel=1e-6)
    pz = pos[:, 2]
    for n in ((0, 1, -1) if boundary == "lees-edwards" else (0,)):
        du = u[:, None] - (u[None, :] + n * g * L)
        dz = pz[:, None] - (pz[None, :] + n * L)
        assert np.all(np.abs(du) <= G * np.abs(dz) * (1 + 1e-12) + 1e-12)


def test_affine_rule_and_zero_shear():
    rng = np.random.default_rng(1)
    L, N = 9.0, 200
    pos = rng.uniform(-L / 2, L / 2, (N, 3))
    vel = rng.normal(size=(N, 3))
    nl = NeighborList(N, 2.0, 0.4, rule="affine")
    nl.set_reference(pos, vel, Box(L, 0.6, 1.0, "lees-edwards", 2.4))
    np.testing.assert_array_equal(nl.uref, 0.6 * pos[:, 2])
    assert nl.rate == 0.6
    for rule in ("affine", "profile"):
        nl = NeighborList(N, 2.0, 0.4, rule=rule)
        nl.set_reference(pos, vel, Box(L, 0.0, 0.0, "periodic", 2.4))
        assert nl.rate == 0.0 and not nl.uref.any()
    # adaptive: half skins from skin/2 up to 3 skin/2, growing with the speed relative to u
    nl = NeighborList(N, 2.0, 0.4, rule="adaptive")
    nl.set_reference(pos, vel, Box(L, 0.6, 1.0, "lees-edwards", 2.4))
    c = np.linalg.norm(vel - np.outer(nl.uref, [0, 1, 0]), axis=1)
    assert nl.sk.min() == 0.2 and 0.3 < nl.sk.max() <= 0.6
    o = np.argsort(c)
    assert np.all(np.diff(nl.sk[o]) >= 0)
    cq = np.sort(c)[int(0.75 * N)]  # the speed of rank 0.75 N
    np.testing.assert_allclose(nl.sk, np.clip(0.2 * c / cq, 0.2, 0.6), rtol=1e-12)
    with pytest.raises(Exception, match="rebuild_rule"):
        NeighborList(N, 2.0, 0.4, rule="lab")


# ---- the list against brute force in clustered states --------------------------------------
def _droplet_start(N, L, n_l=0.8, seed=0, fraction=0.8):
    """A pre-formed sphere (jittered lattice at n_l, ``fraction`` of the particles) plus gas."""
    rng = np.random.default_rng(seed)
    a, m = _lattice(L, n_l)
    R = min((fraction * N * a**3 * 3 / (4 * np.pi)) ** (1 / 3), 0.5 * L - 1.5 * a)
    k = np.arange(m) * a - 0.5 * L + 0.5 * a
    X, Y, Z = np.meshgrid(k, k, k, indexing="ij")
    dense = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    dense = dense[np.einsum("ij,ij->i", dense, dense) < R**2]
    dense += rng.uniform(-0.05, 0.05, dense.shape)
    if len(dense) > N:
        dense = dense[rng.choice(len(dense), N, replace=False)]
    return _fill_gas(dense, N, L, lambda p: p @ p < (R + 0.5) ** 2, rng, 1.0)


STATES = {  # preset, start: plate+gas (Table I (d)), cylinder+gas (c), droplet+gas (b)
    "plate": ("interface", plate_start),
    "cylinder": ("table1-c", cylinder_start),
    "droplet": ("table1-b", _droplet_start),
}


def _clustered(state, N, rule="adaptive", skin=0.3, seed=0):
    preset, start = STATES[state]
    sc = MDScene.preset(preset).replace(N=N, equilibration_time=0.1, skin=skin, rebuild_rule=rule)
    sim = Simulation(sc, seed, threads=1)
    sim.pos[:] = start(N, sc.box_length, 0.8, seed)
    sim.equilibrate()
    return sim


def _listed(sim):
    nl = sim.nlist
    rows = np.repeat(np.arange(sim.N), nl.cnt)
    cols = np.concatenate([nl.nl[i, :c] for i, c in enumerate(nl.cnt)])
    assert np.all(cols > rows)  # a half list in the sorted order
    return np.sort(rows * sim.N + cols)


def _within_cutoff(sim):
    """Pairs (i < j, coded i N + j) within r_c, by a k-d tree independent of our lists: x and y
    periodic in the tree, z through explicit Lees-Edwards images of the particles within r_c of
    the z faces (the image at z -+ L is displaced by -+delta along y)."""
    L, rc, N, delta = sim.L, sim.rc, sim.N, sim.box.offset
    p = sim.pos
    top, bot = p[:, 2] > L / 2 - rc, p[:, 2] < -L / 2 + rc
    img = np.concatenate([p, p[top] - [0.0, delta, L], p[bot] + [0.0, delta, L]])
    src = np.concatenate([np.arange(N), np.nonzero(top)[0], np.nonzero(bot)[0]])
    img[:, :2] -= L * np.floor(img[:, :2] / L + 0.5)  # y back into the box (x unchanged)
    q = img + [L / 2, L / 2, 2 * L]
    q[:, :2] = np.clip(q[:, :2], 0.0, np.nextafter(L, 0))
    tree = cKDTree(q, boxsize=[L, L, 10 * L])
    pr = tree.query_pairs(rc * (1 - 1e-12), output_type="ndarray")
    i, j = src[pr[:, 0]], src[pr[:, 1]]
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    return np.unique(lo * N + hi)


def _missed(sim, steps):
    """Advance ``steps`` steps; after each, the pairs within r_c (brute force) that the Verlet
    list lacks. Returns (missed pairs in total, builds)."""
    b0, missed, listed, at = sim.rebuilds, 0, None, -1
    for _ in range(steps):
        sim.run(1)
        if sim.rebuilds != at:
            listed, at = _listed(sim), sim.rebuilds
        want = _within_cutoff(sim)
        missed += int(np.count_nonzero(~np.isin(want, listed, assume_unique=True)))
    return missed, sim.rebuilds - b0


def test_tree_pairs_equal_numpy_brute_force():
    """The k-d tree check itself against the O(N^2) NumPy minimum image (Box.minimum_image is
    tested against brute force in test_md_box.py) on a sheared clustered state."""
    sim = _clustered("plate", 300)
    sim.run(7)
    iu = np.triu_indices(sim.N, 1)
    d, _ = sim.box.minimum_image(sim.pos[iu[0]] - sim.pos[iu[1]])
    m = np.einsum("ij,ij->i", d, d) < sim.rc**2
    assert sim.box.offset != 0.0
    np.testing.assert_array_equal(_within_cutoff(sim), np.sort(iu[0][m] * sim.N + iu[1][m]))


@pytest.mark.parametrize("state", list(STATES))
def test_list_holds_every_pair_in_clustered_states(state):
    sim = _clustered(state, 500)
    assert sim.nlist.method == "sphere"
    missed, builds = _missed(sim, 200)
    assert missed == 0
    assert builds < 200 / 2  # the list was kept for several steps (the test can see staleness)


def test_brute_force_check_sees_a_stale_list():
    """The same check fails when the rule is lied to (it believes a skin 1 sigma larger than
    the list has: displacements counted 0.5 sigma short): the comparison detects missed pairs."""
    sim = _clustered("plate", 500)
    honest = sim.nlist.needs_rebuild
    sim.nlist.needs_rebuild = lambda e1, e2, nrm: honest(e1 - 0.5, e2 - 0.5, nrm)
    missed, _ = _missed(sim, 150)
    assert missed > 0


@pytest.mark.slow
@pytest.mark.parametrize("state", list(STATES))
@pytest.mark.parametrize("rule", ["adaptive", "profile", "affine"])
def test_list_holds_every_pair_long_runs(state, rule):
    sim = _clustered(state, 1000, rule, skin=0.3, seed=2)
    assert sim.nlist.method == "sphere"
    missed, builds = _missed(sim, 3000)
    assert missed == 0 and builds < 3000 / 2


@pytest.mark.parametrize("rule", ["profile", "adaptive"])
def test_new_rules_bit_identical_for_any_thread_count(rule):
    import numba

    nmax = numba.config.NUMBA_NUM_THREADS
    frames = []
    for threads in (1, nmax):
        sim = _clustered("plate", 500, rule)
        sim.threads = threads
        sim.run(60)
        frames.append(sim.frame())
    assert sim.nlist.method == "sphere" and sim.rebuilds > 2
    np.testing.assert_array_equal(frames[0].positions, frames[1].positions)
    np.testing.assert_array_equal(frames[0].velocities, frames[1].velocities)
