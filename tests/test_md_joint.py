"""The joint fit of P(u_y, u_z) (md.analysis.joint, issue 28): bin integrals against a fine
reference, the 2D histogram of frames and samples, pulls of the first-order models over repeated
synthetic draws from their own densities, what the marginals cannot fix and the joint fit does,
an FEM recovery, the refusal of the drag model with a gradient source, and the ranking."""

import json
import math

import numpy as np
import pytest
from scipy import integrate

from kramers.analytic import PerturbativeSolution
from md.analysis.joint import (
    NEGATIVE_MASS_FLAG,
    FEMJoint,
    JointHistogram,
    JointVDF,
    bin_integrals,
    block_dispersion,
    fit_joint,
    fit_marginals,
    joint_model,
    moment_chi2,
    rank_models,
    sample_first_order,
)
from md.analysis.models import FEMModel
from md.analysis.synthetic import plate_frame
from powdershear import ParameterError

EDGES = np.linspace(-6.0, 6.0, 41)
# interface-like parameters (kappa 1.3) with g and a = eps A / kappa^4 small enough that the
# truncated density's negative mass (< 5e-4) is far below the sampling noise of 3e4 samples
TRUTH = {
    "first-order": {"kappa": 1.3, "g": 0.05, "epsA": 0.004 * 1.3**4, "psi": 0.7},
    "first-order-2psi": {"kappa": 1.3, "g": 0.05, "epsA": 0.004 * 1.3**4, "psi_shear": 0.2, "psi_grad": 0.9},
}
N_SAMPLES = 30000
DRAWS = 30


def _wrapped(d, period):
    return (d + 0.5 * period) % period - 0.5 * period


def _histogram(x):
    return JointVDF(center=False, bins=40, range=(-6, 6)).compute(x).histogram()


# ------------------------------------------------------------------------------------------
# bin integrals and densities
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("shift", [(0.0, 0.0), (0.11, -0.04), (0.15, 0.0)])
def test_bin_integrals_against_adaptive_reference(shift):
    # the cusp at a bin corner (0 is an edge), inside a bin off-centre, and on an edge in u_z
    m = joint_model("first-order")
    p = dict(TRUTH["first-order"], epsA=0.03)
    f0, (cy, cz) = m._density(m.params(p))

    def f(uy, uz):  # moves the cusp to the requested place
        return f0(uy + cy - shift[0], uz + cz - shift[1])

    e = np.linspace(-6.0, 6.0, 41)
    P = bin_integrals(f, e, shift)
    plain = bin_integrals(f, e, None)
    iy, iz = (int(np.searchsorted(e, s, side="right") - 1) for s in shift)
    worst = 0.0
    for i in list(range(iy - 3, iy + 4)) + [2, 35]:
        for j in list(range(iz - 3, iz + 4)) + [5]:
            ref = integrate.dblquad(lambda z, y: f(y, z), e[i], e[i + 1], e[j], e[j + 1],
                                    epsabs=1e-14, epsrel=1e-11)[0]
            worst = max(worst, abs(P[i, j] - ref) / ref)
    assert worst < 1e-7, worst
    # without the Duffy treatment the bin at the cusp is off by far more
    assert abs(plain[iy, iz] - P[iy, iz]) / P[iy, iz] > 100 * worst


def test_first_order_density_is_the_papers_and_has_zero_mean():
    m1, m2 = joint_model("first-order"), joint_model("first-order-2psi")
    p = {"kappa": 1.3, "g": 0.07, "epsA": 0.02, "psi": 0.6}
    sol = PerturbativeSolution(g=0.07, a=0.02 / 1.3**4, psi=0.6, kappa=1.3)
    f = m1.density(p)
    my, mz = m1.mean_q(m1.params(p))
    rng = np.random.default_rng(0)
    qy, qz = rng.normal(scale=3, size=(2, 200))
    assert np.allclose(f((qy - my) / 1.3, (qz - mz) / 1.3), 1.3**2 * sol.evaluate(qy, qz), rtol=1e-12, atol=0)
    f2 = m2.density({"kappa": 1.3, "g": 0.07, "epsA": 0.02, "psi_shear": 0.6, "psi_grad": 0.6})
    assert np.allclose(f2(qy, qz), f(qy, qz), rtol=1e-12, atol=0)
    # mass and mean over a range that holds all but exp(-30) of it
    e = np.linspace(-24, 24, 161)
    P = m1.density_bins(p, e)
    c = 0.5 * (e[1:] + e[:-1])
    Y, Z = np.meshgrid(c, c, indexing="ij")
    assert abs(P.sum() - 1) < 1e-9
    mean = [(f(Y, Z) * Y).sum() * 0.3**2, (f(Y, Z) * Z).sum() * 0.3**2]  # midpoint rule, 1e-3
    assert np.allclose(mean, 0.0, atol=2e-3)
    pr = m1.predictions(p, EDGES)
    # <q_y q_z> = -7.5 g cos 2 psi raw; central subtracts the product of the first-order means
    raw = -7.5 * 0.07 * math.cos(1.2) / 1.3**2
    assert abs(pr["M_11"] - (raw - my * mz / 1.3**2)) < 1e-10
    assert abs(sol.negative_mass() - m1.negative_mass(p)) < 1e-5
    assert pr["flagged"] == (pr["negative_mass"] > NEGATIVE_MASS_FLAG)
    assert np.allclose(pr["marginal_y"] * np.diff(EDGES), pr["bins"].sum(axis=1))


# ------------------------------------------------------------------------------------------
# the histogram
# ------------------------------------------------------------------------------------------
def test_joint_vdf_samples_match_histogram2d_and_keep_blocks():
    rng = np.random.default_rng(1)
    v = JointVDF(bins=20, range=(-3, 3), center=False)
    xs = [rng.normal(size=(5000, 2)) for _ in range(3)]
    for k, x in enumerate(xs):
        v.compute(x, block=("seed", k))
    ref = sum(np.histogram2d(x[:, 0], x[:, 1], bins=[v.bin_edges, v.bin_edges])[0] for x in xs)
    assert np.array_equal(v.bin_counts[0], ref)
    h = v.histogram(0)
    assert h.total == 15000 and h.outside == 15000 - ref.sum()
    assert h.block_counts.shape == (3, 20, 20) and v.labelled_blocks
    assert np.array_equal(h.block_counts.sum(axis=0), h.counts)
    assert v.block_labels == [("seed", 0), ("seed", 1), ("seed", 2)]


def test_joint_vdf_frames_measure_the_shear_correlation_per_slab():
    # fluctuations with <u_y u_z> = -0.3 about the slab's streaming velocity
    C = np.array([[1.2, -0.3], [-0.3, 0.8]])
    Lc = np.linalg.cholesky(C)

    def vel(rng, n):
        out = rng.normal(size=(n, 3))
        out[:, 1:] = out[:, 1:] @ Lc.T
        return out

    v = JointVDF(width=1.0, bins=30, range=(-5, 5))
    for k in range(6):
        f = plate_frame(L=14.0, h=3.5, seed=k, shear_rate=0.2, velocity_fn=vel)
        v.compute(f, block=(k, 0))
    i = v.slab_of(0.5)
    h = v.histogram(i)
    c = v.bin_centers
    Y, Z = np.meshgrid(c, c, indexing="ij")
    n = h.counts.sum()
    m11 = (h.counts * Y * Z).sum() / n
    # the interface reference turns the lower interface by pi, which keeps <u_y u_z>; the
    # streaming gradient across the width-1 slab adds gamma-dot^2/12 only to <u_y^2>
    assert abs(m11 + 0.3) < 5 * math.sqrt((1.2 * 0.8 + 0.09) / n)
    assert h.total == int(v.slab_counts[i]) and h.labelled
    assert v.bin_counts.shape == (len(v.slab_centers), 30, 30)


# ------------------------------------------------------------------------------------------
# pulls over repeated draws
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["first-order", "first-order-2psi"])
def test_first_order_pulls(name):
    model = joint_model(name)
    truth = TRUTH[name]
    assert model.negative_mass(truth) < 5e-4
    rng = np.random.default_rng(2024 if name == "first-order" else 2025)
    pulls = {k: [] for k in model.names}
    for _ in range(DRAWS):
        fit = fit_joint(model, _histogram(sample_first_order(N_SAMPLES, model, truth, rng)))
        assert fit.converged, fit.reason
        assert not fit.flagged and not fit.at_bounds and not fit.degenerate
        for k in model.names:
            d = fit.values[k] - truth[k]
            if k in model.periods:
                d = _wrapped(d, model.periods[k])
            pulls[k].append(d / fit.errors[k])
    # mean of DRAWS unit normals: sd 1/sqrt(DRAWS); their sd: about 1/sqrt(2 (DRAWS - 1))
    for k, x in pulls.items():
        x = np.array(x)
        assert abs(x.mean()) < 5 / math.sqrt(DRAWS), (k, x.mean())
        assert abs(x.std(ddof=1) - 1) < 5 / math.sqrt(2 * (DRAWS - 1)), (k, x.std(ddof=1))


# ------------------------------------------------------------------------------------------
# what the marginals cannot fix
# ------------------------------------------------------------------------------------------
def test_joint_fit_fixes_the_shear_stress_that_the_marginals_cannot():
    model = joint_model("first-order-2psi")
    truth = TRUTH["first-order-2psi"]

    def gcos(p):  # the shear stress term: <q_y q_z> = -7.5 g cos 2 psi_shear
        return p["g"] * math.cos(2 * p["psi_shear"])

    # the marginals do not depend on g cos 2 psi_shear at fixed g sin 2 psi_shear (over the whole
    # line: within a finite 2D range, which is not symmetric about q = 0, nearly so)
    other = dict(truth)
    s = truth["g"] * math.sin(2 * truth["psi_shear"])
    other["psi_shear"] = 0.6
    other["g"] = s / math.sin(1.2)
    wide = np.linspace(-24.0, 24.0, 161)
    P1, P2 = model.density_bins(truth, wide), model.density_bins(other, wide)
    assert np.allclose(P1.sum(axis=0), P2.sum(axis=0), rtol=0, atol=1e-12)
    assert np.allclose(P1.sum(axis=1), P2.sum(axis=1), rtol=0, atol=1e-12)
    assert np.abs(P1 - P2).max() > 1e-4

    h = _histogram(sample_first_order(N_SAMPLES, model, truth, np.random.default_rng(7)))
    mf = fit_marginals(model, h)
    jf = fit_joint(model, h)
    v_m, e_m = mf.error_of(gcos)
    v_j, e_j = jf.error_of(gcos)
    # marginals: the flat direction is named (and Migrad cannot converge along it)
    assert any("g" in d and "psi_shear" in d for d in mf.degenerate), mf.degenerate
    assert e_m > 20 * e_j
    # joint: converged, g cos 2 psi_shear pinned (> 5 sigma from 0) and right within 5 sigma
    assert jf.converged and not jf.degenerate
    assert abs(v_j - gcos(truth)) < 5 * e_j and v_j > 5 * e_j
    for k in ("g", "psi_shear"):
        assert abs(jf.values[k] - truth[k]) < 5 * jf.errors[k]


# ------------------------------------------------------------------------------------------
# honesty fields and the ranking
# ------------------------------------------------------------------------------------------
def test_call_limit_is_not_a_converged_fit_and_ranking_of_nested_models():
    truth = TRUTH["first-order-2psi"]
    m2 = joint_model("first-order-2psi")
    h = _histogram(sample_first_order(N_SAMPLES, m2, truth, np.random.default_rng(11)))
    capped = fit_joint(m2, h, max_calls=20)
    assert not capped.converged and "call limit 20" in capped.reason
    f1, f2 = fit_joint("first-order", h), fit_joint(m2, h)
    assert f1.converged and f2.converged
    r = rank_models([f1, f2, capped])
    rows = {x["model"]: x for x in r["table"] if x["converged"]}
    assert rows["first-order"]["k"] == 4 and rows["first-order-2psi"]["k"] == 5
    assert r["best_aic"] == "first-order-2psi" and r["best_bic"] == "first-order-2psi"
    assert not [x for x in r["table"] if not x["converged"]][0]["eligible"]
    lr = [x for x in r["nested"] if x["eligible"]]
    assert lr and lr[0]["small"] == "first-order" and lr[0]["df"] == 1
    # the nested minimum cannot be better than the larger model's (up to Migrad's tolerance)
    assert lr[0]["delta_minus2logL"] > -0.01
    with pytest.raises(ParameterError):
        rank_models([f1, fit_marginals("first-order", h)])
    d = json.loads(json.dumps(f2.to_dict()))
    assert d["converged"] and d["names"] == list(m2.names) and len(d["correlation"]) == 5


def test_bad_inputs():
    with pytest.raises(ParameterError):
        JointVDF(bins=1)
    with pytest.raises(ParameterError):
        JointVDF(range=(1, -1))
    with pytest.raises(ParameterError):
        joint_model("second-order")
    h = JointHistogram(counts=np.ones((4, 4)), edges=np.linspace(-1, 1, 5), total=16)
    with pytest.raises(ParameterError):
        fit_joint("first-order", h, fixed={"nu": 0.0})
    with pytest.raises(ParameterError):
        joint_model("first-order").params([1.0, 2.0])


# ------------------------------------------------------------------------------------------
# the full equation
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_fem():
    # a coarse mesh: the test generates and fits with the same model, so its accuracy is moot
    return FEMModel(radius=16.0, order=2, h_max=1.5, h_min=0.02, grading=0.5)


def test_fem_with_drag_and_gradient_is_consistent_with_its_limits(small_fem):
    """fem+drag+grad (the source on the drag's own base state, checked against the kappa-derivative
    in tests/test_fem.py): at nu = 0 it is the fem model bin for bin, at epsA = 0 it is fem+drag,
    and the drag changes its gradient response."""
    dg = joint_model("fem+drag+grad", fem=small_fem)
    assert dg.names == ("kappa", "g", "epsA", "nu", "psi")
    assert dg.nests == {"fem+drag": ("epsA = 0", 1, True), "fem": ("nu = 0", 1, True)}
    two = joint_model("fem+drag+grad-2psi", fem=small_fem)
    assert "psi_grad" in two.names and "fem+drag+grad" in two.nests
    p = {"kappa": 1.3, "g": 0.1, "epsA": 0.004 * 1.3**4, "psi": 0.7}
    P_fem = joint_model("fem", fem=small_fem).density_bins(p, EDGES)
    assert np.allclose(dg.density_bins({**p, "nu": 0.0}, EDGES), P_fem, rtol=0, atol=1e-12)
    P_drag = joint_model("fem+drag", fem=small_fem).density_bins({**p, "nu": 0.4}, EDGES)
    assert np.allclose(dg.density_bins({**p, "epsA": 0.0, "nu": 0.4}, EDGES), P_drag, rtol=0, atol=1e-12)
    odd = dg.density_bins({**p, "nu": 0.4}, EDGES) - P_drag
    odd0 = P_fem - joint_model("fem", fem=small_fem).density_bins({**p, "epsA": 0.0}, EDGES)
    assert abs(odd.sum()) < 1e-5 and np.max(np.abs(odd - odd0)) > 0.1 * np.max(np.abs(odd0))


def test_fem_joint_fit_recovers_its_parameters(small_fem):
    model = joint_model("fem", fem=small_fem)
    truth = {"kappa": 1.3, "g": 0.05, "epsA": 0.004 * 1.3**4, "psi": 0.7}
    P = model.density_bins(truth, EDGES).ravel()
    assert model.negative_mass(truth) < NEGATIVE_MASS_FLAG and abs(P.sum() - 1) < 5e-3
    # a few tail bins of the coarse FEM are negative at the 1e-6 level (0.05 expected counts)
    assert P.min() > -1e-5
    cells = np.maximum(np.append(P, 1 - P.sum()), 0.0)
    counts = np.random.default_rng(3).multinomial(50000, cells / cells.sum())
    h = JointHistogram(counts=counts[:-1].reshape(40, 40).astype(float), edges=EDGES, total=50000)
    fit = fit_joint(model, h)
    assert fit.converged and not fit.degenerate, (fit.reason, fit.degenerate)
    for k in model.names:
        assert abs(_wrapped(fit.values[k] - truth[k], 2 * math.pi)) < 5 * fit.errors[k], (k, fit.values[k])
    assert fit.predictions["M_11"] < 0  # the sign of the shear stress at psi < pi/4


@pytest.mark.slow
def test_fem_drag_fit_recovers_nu_and_names_the_kappa_nu_direction(small_fem):
    model = joint_model("fem+drag", fem=small_fem)
    truth = {"kappa": 1.3, "g": 0.3, "nu": 0.3, "psi": 0.7}
    P = model.density_bins(truth, EDGES).ravel()
    cells = np.maximum(np.append(P, 1 - P.sum()), 0.0)
    counts = np.random.default_rng(4).multinomial(50000, cells / cells.sum())
    h = JointHistogram(counts=counts[:-1].reshape(40, 40).astype(float), edges=EDGES, total=50000)
    fit = fit_joint(model, h)
    assert fit.converged, fit.reason
    for k in model.names:
        assert abs(_wrapped(fit.values[k] - truth[k], 2 * math.pi)) < 5 * fit.errors[k], (k, fit.values[k])
    # kappa and nu trade against each other (nu kappa^2 sets the Gaussian tail): strongly
    # anticorrelated even at 5e4 samples
    i, j = fit.free.index("kappa"), fit.free.index("nu")
    assert fit.correlation[i, j] < -0.9


@pytest.mark.slow
def test_fem_drag_grad_2psi_fit_recovers_its_parameters(small_fem):
    model = joint_model("fem+drag+grad-2psi", fem=small_fem)
    truth = {"kappa": 1.1, "g": 0.15, "epsA": 0.02, "nu": 0.1, "psi_shear": 0.25, "psi_grad": 0.9}
    P = model.density_bins(truth, EDGES).ravel()
    assert model.negative_mass(truth) < NEGATIVE_MASS_FLAG
    _fit_recovers(model, P, truth, 200000, 5)


def _fit_recovers(model, P, truth, n, seed, names=None):
    """Multinomial counts of the bin probabilities P: the fit converges and gives back the
    parameters ``names`` (default all) within 5 of their errors (angles modulo their periods).
    Returns the fit and the histogram."""
    P = np.asarray(P).ravel()
    cells = np.maximum(np.append(P, 1 - P.sum()), 0.0)
    counts = np.random.default_rng(seed).multinomial(n, cells / cells.sum())
    h = JointHistogram(counts=counts[:-1].reshape(40, 40).astype(float), edges=EDGES, total=n)
    fit = fit_joint(model, h)
    assert fit.converged, fit.reason
    for k in model.names if names is None else names:
        d = fit.values[k] - truth[k]
        if k in model.periods:
            d = _wrapped(d, model.periods[k])
        assert abs(d) < 5 * fit.errors[k], (k, fit.values[k], fit.errors[k])
    return fit, h


def test_fem_density_gradient_model_is_nested_and_recovers_b(small_fem):
    """fem+drag+grad-2psi+ngrad: at b_n = 0 the fem+drag+grad-2psi bins, its density-gradient
    part has zero mass and shifts the mean; counts drawn from it give back b_n and eps A apart
    (their radial shapes differ) within 5 sigma."""
    model = joint_model("fem+drag+grad-2psi+ngrad", fem=small_fem)
    base = joint_model("fem+drag+grad-2psi", fem=small_fem)
    assert model.names == ("kappa", "g", "epsA", "b_n", "nu", "psi_shear", "psi_grad")
    assert "fem+drag+grad-2psi" in model.nests
    with pytest.raises(ParameterError, match="density_gradient"):
        FEMJoint(drag=True, gradient=True, shared_psi=True, density_gradient=True, fem=small_fem)
    tb = {"kappa": 1.1, "g": 0.15, "epsA": 0.02, "nu": 0.1, "psi_shear": 0.25, "psi_grad": 0.9}
    assert np.allclose(model.density_bins({**tb, "b_n": 0.0}, EDGES), base.density_bins(tb, EDGES),
                       rtol=0, atol=1e-13)
    truth = {**tb, "b_n": 0.03}
    P = model.density_bins(truth, EDGES).ravel()
    assert model.negative_mass(truth) < NEGATIVE_MASS_FLAG and abs(P.sum() - 1) < 5e-3
    m0 = small_fem.mean(1.1, 0.15, 0.02, 0.25, 0.9, 0.1)
    m1 = small_fem.mean(1.1, 0.15, 0.02, 0.25, 0.9, 0.1, b_n=0.03)
    assert np.hypot(m1[0] - m0[0], m1[1] - m0[1]) > 0.1
    _fit_recovers(model, P, truth, 200000, 6)


def test_fem_anisotropic_bath_model_is_nested_and_recovers_it(small_fem):
    """fem+drag+grad-2psi+ngrad+aniso: at r_D = 0 the +ngrad bins whatever chi_D; refused
    without the density-gradient source; counts drawn from it give back r_D and chi_D within
    5 sigma."""
    model = joint_model("fem+drag+grad-2psi+ngrad+aniso", fem=small_fem)
    base = joint_model("fem+drag+grad-2psi+ngrad", fem=small_fem)
    assert model.names == base.names + ("r_D", "chi_D") and "fem+drag+grad-2psi+ngrad" in model.nests
    with pytest.raises(ParameterError, match="aniso_bath"):
        FEMJoint(drag=True, gradient=True, shared_psi=False, aniso_bath=True, fem=small_fem)
    tb = {"kappa": 1.1, "g": 0.15, "epsA": 0.02, "b_n": 0.03, "nu": 0.1, "psi_shear": 0.25, "psi_grad": 0.9}
    assert np.allclose(model.density_bins({**tb, "r_D": 0.0, "chi_D": 1.2}, EDGES),
                       base.density_bins(tb, EDGES), rtol=0, atol=1e-13)
    truth = {**tb, "r_D": 0.2, "chi_D": 0.4}
    P = model.density_bins(truth, EDGES)
    assert model.negative_mass(truth) < NEGATIVE_MASS_FLAG and abs(P.sum() - 1) < 5e-3
    _fit_recovers(model, P, truth, 200000, 13, ("r_D", "chi_D", "g", "kappa"))


FEM_TRUTH = {
    "fem": ({"kappa": 1.3, "g": 0.05, "epsA": 0.004 * 1.3**4, "psi": 0.7}, 50000),
    "fem+drag": ({"kappa": 1.3, "g": 0.3, "nu": 0.3, "psi": 0.7}, 50000),
    "fem+drag+grad-2psi": ({"kappa": 1.1, "g": 0.15, "epsA": 0.02, "nu": 0.1, "psi_shear": 0.25,
                            "psi_grad": 0.9}, 200000),
    "fem+drag+grad-2psi+ngrad": ({"kappa": 1.1, "g": 0.15, "epsA": 0.02, "b_n": 0.03, "nu": 0.1,
                                  "psi_shear": 0.25, "psi_grad": 0.9}, 200000),
}
FEM_DRAWS = 20


@pytest.mark.slow
@pytest.mark.parametrize("name", list(FEM_TRUTH))
def test_fem_model_pulls(name, small_fem):
    """Item 5 of issue 28 for the full equation: over repeated multinomial draws from the model's
    own bin probabilities, the pulls (fit - truth) / error have mean ~0 and width ~1 (5 sigma
    bounds for FEM_DRAWS draws)."""
    model = joint_model(name, fem=small_fem)
    truth, n = FEM_TRUTH[name]
    P = model.density_bins(truth, EDGES).ravel()
    assert model.negative_mass(truth) < NEGATIVE_MASS_FLAG
    cells = np.maximum(np.append(P, 1 - P.sum()), 0.0)
    rng = np.random.default_rng(7)
    periods = {"psi": 2 * math.pi, "psi_shear": math.pi, "psi_grad": 2 * math.pi}
    pulls = {k: [] for k in model.names}
    for _ in range(FEM_DRAWS):
        counts = rng.multinomial(n, cells / cells.sum())
        h = JointHistogram(counts=counts[:-1].reshape(40, 40).astype(float), edges=EDGES, total=n)
        fit = fit_joint(model, h)
        assert fit.converged and not fit.flagged, fit.reason
        for k in model.names:
            d = fit.values[k] - truth[k]
            if k in periods:
                d = _wrapped(d, periods[k])
            pulls[k].append(d / fit.errors[k])
    for k, x in pulls.items():
        x = np.array(x)
        assert abs(x.mean()) < 5 / math.sqrt(FEM_DRAWS), (k, x.mean(), x)
        assert abs(x.std(ddof=1) - 1) < 5 / math.sqrt(2 * (FEM_DRAWS - 1)), (k, x.std(ddof=1), x)
    print(name, {k: (round(float(np.mean(v)), 2), round(float(np.std(v, ddof=1)), 2))
                 for k, v in pulls.items()})


# ------------------------------------------------------------------------------------------
# correlated samples, moments against data
# ------------------------------------------------------------------------------------------
def test_block_dispersion_sees_repeated_samples():
    rng = np.random.default_rng(12)
    m = joint_model("first-order")
    truth = TRUTH["first-order"]
    ind, dup = JointVDF(center=False, bins=20), JointVDF(center=False, bins=20)
    for k in range(8):
        x = sample_first_order(5000, m, truth, rng)
        ind.compute(x, block=k)
        dup.compute(np.concatenate([x, x]), block=k)  # every sample twice: variances doubled
    a, b = block_dispersion(ind.histogram()), block_dispersion(dup.histogram())
    # X^2/dof of independent samples: 1 with sd sqrt(2/dof)
    assert abs(a["phi"] - 1) < 5 * math.sqrt(2 / a["dof"]), a
    assert abs(b["phi"] - 2) < 5 * 2 * math.sqrt(2 / b["dof"]), b
    f1 = fit_joint(m, dup.histogram())
    f2 = fit_joint(m, dup.histogram(), dispersion="blocks")
    assert f2.dispersion == pytest.approx(b["phi"])
    assert f2.errors["g"] == pytest.approx(f1.errors["g"] * math.sqrt(b["phi"]))


def test_dispersion_between_seeds_sees_runs_that_differ_and_blocks_that_do_not(tmp_path):
    """Blocks of (seed, k) labels: when the seeds' distributions differ slightly (widths 0.97,
    1.0, 1.03) and blocks within a seed are i.i.d., the scatter between seeds is far above 1 while
    the one between blocks is diluted by the within-seed dof; the fit uses the larger. With
    identical seeds both are 1 within 5 sigma. The groups survive save and load."""
    from md.analysis.joint import dispersions
    from md.analysis.joint_hist import load_histograms, save_histograms

    rng = np.random.default_rng(31)
    same, differ = JointVDF(center=False, bins=20), JointVDF(center=False, bins=20)
    for seed, w in enumerate((0.97, 1.0, 1.03)):
        for k in range(4):
            x = rng.normal(size=(20000, 2))
            same.compute(x, block=(seed, k))
            differ.compute(x * w, block=(seed, k))
    hs, hd = same.histogram(), differ.histogram()
    assert hs.block_groups.tolist() == [0] * 4 + [1] * 4 + [2] * 4
    a = dispersions(hs)
    for key in ("blocks", "groups"):
        assert abs(a[key]["phi"] - 1) < 5 * a[key]["sigma"], (key, a[key])
    b = dispersions(hd)
    assert b["groups"]["phi"] > 1 + 10 * b["groups"]["sigma"], b
    assert b["groups"]["phi"] > b["blocks"]["phi"] and b["phi"] == b["groups"]["phi"]
    assert fit_joint(joint_model("first-order"), hd, dispersion="blocks").dispersion == pytest.approx(b["phi"])
    save_histograms(tmp_path / "j.npz", {0.0: hd})
    back = load_histograms(tmp_path / "j.npz")[0.0]
    assert np.array_equal(back.block_groups, hd.block_groups)
    assert dispersions(back)["groups"] == b["groups"]
    # blocks without run labels have no groups, and asking for them names the parameter
    plain = JointVDF(center=False, bins=20)
    for k in range(3):
        plain.compute(rng.normal(size=(1000, 2)), block=k)
    assert plain.histogram().block_groups is None and "groups" not in dispersions(plain.histogram())
    with pytest.raises(ParameterError, match="by"):
        block_dispersion(plain.histogram(), by="groups")
    # a small slab cut into many blocks: too few counts per block for the estimate, so the
    # blocks of each run are summed in pairs until it can be made, and it is still ~1
    tiny = JointVDF(center=False, bins=20)
    for seed in range(2):
        for k in range(32):
            tiny.compute(rng.normal(size=(60, 2)), block=(seed, k))
    ht = tiny.histogram()
    with pytest.raises(ParameterError, match="min_expected"):
        block_dispersion(ht)
    d = dispersions(ht)
    assert d["blocks"]["merged"] >= 2 and d["blocks"]["blocks"] * d["blocks"]["merged"] == 64
    assert abs(d["blocks"]["phi"] - 1) < 5 * d["blocks"]["sigma"]


def test_moment_chi2_and_the_negative_tails_of_the_first_order_density():
    from md.analysis import RotatedMoments

    m = joint_model("first-order")
    truth = TRUTH["first-order"]
    rng = np.random.default_rng(13)
    x = sample_first_order(N_SAMPLES, m, truth, rng)
    fit = fit_joint(m, _histogram(x))
    rm = RotatedMoments(orders=(2, 3, 4))
    for part in np.array_split(x, 10):
        rm.compute(part)
    out = moment_chi2(fit, rm.tensor())
    assert set(out["moments"]) >= {"M_11", "M_31", "M_13"} and out["all"]["dof"] == 12
    r = out["robust"]
    # the fitted parameters come from the same samples, so chi2 is at most a chi2_dof draw
    assert r["dof"] >= 6 and r["chi2"] < r["dof"] + 5 * math.sqrt(2 * r["dof"]), out
    assert out["moments"]["M_11"]["model"] < 0 and out["moments"]["M_11"]["data"] < 0
    # negative mass 5e-4 (not flagged), yet its tails move the fourth moments: the samples (of
    # max(f, 0)) have the model's moments minus the negative part
    big = RotatedMoments(orders=(2, 3, 4))
    for _ in range(10):
        big.compute(sample_first_order(100000, m, truth, rng))
    vec, cov, labels = big.tensor()
    pr = m.predictions(truth)
    assert not pr["flagged"]
    for i, (n, k) in enumerate(labels):
        key = f"M_{n - k}{k}"
        clipped = (pr[key] - pr["negative_part"][key]) / (1 + pr["negative_mass"])
        assert abs(clipped - vec[i]) < 5 * math.sqrt(cov[i, i]), (key, clipped, vec[i])
    assert abs(pr["M_04"] - vec[labels.index((4, 4))]) > 10 * math.sqrt(cov[11, 11])


def test_residual_structure_sees_noise_as_noise_and_a_missing_shear_in_mode_2():
    """Counts drawn from the fitted model itself give chi^2 per cell ~1 in every shell and modes
    of order 1; a model without the shear leaves the k = 2 mode large."""
    from md.analysis.joint_residuals import residual_structure

    model = joint_model("first-order")
    truth = {"kappa": 1.3, "g": 0.08, "epsA": 0.004 * 1.3**4, "psi": 0.3}
    P = model.density_bins(truth, EDGES).ravel()
    cells = np.maximum(np.append(P, 1 - P.sum()), 0.0)
    counts = np.random.default_rng(11).multinomial(400000, cells / cells.sum())
    h = JointHistogram(counts=counts[:-1].reshape(40, 40).astype(float), edges=EDGES, total=400000)
    fit = fit_joint(model, h)
    r = residual_structure(fit, h)
    # the fit's Pearson sum has the cell outside the histogram too; the split has the bins only
    assert r["total_chi2"] <= fit.pearson and r["total_chi2"] == pytest.approx(fit.pearson, rel=1e-3)
    for s in r["shells"]:
        if s["cells"] >= 10:
            assert 0.5 < s["chi2_per_cell"] < 1.6
            assert abs(s["data_over_model"] - 1) < 5 / np.sqrt(s["model_counts"])
    assert max(r["modes"]) < 4.5  # |c_k| of noise: Rayleigh, 5 sigma-ish
    bad = fit_joint(model, h, fixed={"g": 0.0})
    rb = residual_structure(bad, h)
    assert rb["modes"][2] > 10 and rb["modes"][2] == max(rb["modes"])


def test_liquid_mixture_is_its_base_at_w_zero_and_recovers_its_parameters():
    """`<base>+liquid`: at w_liq = 0 the base model bin for bin; its moments are the mixture of
    the base's and a Maxwellian's; its negative mass is the base's times 1 - w; and counts drawn
    from it give back the liquid fraction and temperature within 5 sigma."""
    mix = joint_model("first-order-2psi+liquid")
    base = joint_model("first-order-2psi")
    assert mix.names == base.names + ("w_liq", "T_liq") and "first-order-2psi" in mix.nests
    truth_b = TRUTH["first-order-2psi"]
    P0 = mix.density_bins({**truth_b, "w_liq": 0.0, "T_liq": 0.4}, EDGES)
    assert np.allclose(P0, base.density_bins(truth_b, EDGES), rtol=0, atol=1e-15)
    truth = {**truth_b, "w_liq": 0.3, "T_liq": 0.35}
    P = mix.density_bins(truth, EDGES)
    assert abs(P.sum() - 1) < 2e-3
    pm, pb = mix.predictions(truth), base.predictions(truth_b)
    for key, gauss in (("M_20", 0.35), ("M_02", 0.35), ("M_11", 0.0), ("M_40", 3 * 0.35**2),
                       ("M_22", 0.35**2), ("M_30", 0.0)):
        assert pm[key] == pytest.approx(0.7 * pb[key] + 0.3 * gauss, rel=1e-9, abs=1e-12), key
    assert mix.negative_mass(truth) == pytest.approx(0.7 * base.negative_mass(truth_b))
    _fit_recovers(mix, P, truth, 100000, 8, ("w_liq", "T_liq", "kappa", "g"))


def test_sheared_liquid_mixture_has_the_moments_of_its_gaussian_and_recovers_them():
    """`<base>+sheared-liquid`: at r_liq = 0 the isotropic mixture bin for bin; its moments are
    (1 - w) times the base's plus w times those of the Gaussian of covariance
    T (1 + r R(chi)), checked against Isserlis' theorem (M_40 = 3 M_20^2, M_22 = M_20 M_02 +
    2 M_11^2, M_31 = 3 M_20 M_11); counts drawn from it give back w, T, r and chi within 5
    sigma, and a liquid sheared the wrong way (chi -> chi + pi / 2) is rejected by them."""
    sh = joint_model("first-order-2psi+sheared-liquid")
    iso = joint_model("first-order-2psi+liquid")
    base = joint_model("first-order-2psi")
    assert sh.names == iso.names + ("r_liq", "chi_liq")
    assert "first-order-2psi+liquid" in sh.nests and "first-order-2psi" in sh.nests
    truth_b = TRUTH["first-order-2psi"]
    liq = {"w_liq": 0.4, "T_liq": 0.35}
    P0 = sh.density_bins({**truth_b, **liq, "r_liq": 0.0, "chi_liq": 1.0}, EDGES)
    assert np.allclose(P0, iso.density_bins({**truth_b, **liq}, EDGES), rtol=0, atol=1e-15)
    truth = {**truth_b, **liq, "r_liq": 0.3, "chi_liq": 2.2}
    T, r, c = 0.35, 0.3, 2.2
    g20, g02, g11 = T * (1 + r * np.cos(2 * c)), T * (1 - r * np.cos(2 * c)), T * r * np.sin(2 * c)
    gauss = {"M_20": g20, "M_02": g02, "M_11": g11, "M_40": 3 * g20**2, "M_04": 3 * g02**2,
             "M_22": g20 * g02 + 2 * g11**2, "M_31": 3 * g20 * g11, "M_13": 3 * g02 * g11,
             "M_30": 0.0, "M_21": 0.0}
    pm, pb = sh.predictions(truth), base.predictions(truth_b)
    for key, gv in gauss.items():
        assert pm[key] == pytest.approx(0.6 * pb[key] + 0.4 * gv, rel=1e-9, abs=1e-12), key
    P = sh.density_bins(truth, EDGES)
    assert abs(P.sum() - 1) < 2e-3
    fit, h = _fit_recovers(sh, P, truth, 100000, 9, ("w_liq", "T_liq", "r_liq", "chi_liq", "kappa", "g"))
    wrong = fit_joint(sh, h, fixed={"chi_liq": truth["chi_liq"] - np.pi / 2, "r_liq": 0.3})
    assert wrong.minus2logL - fit.minus2logL > 50


def test_density_gradient_term_solves_the_tracer_operator():
    """The radial factors of the first-order gradient terms, checked with sympy: for the odd
    mode f = R(q) sin(theta) exp(-q) of the Coulomb-friction operator div(q_hat f + grad f),
    R'' + (1/q - 1) R' - R/q^2 = -s(q) for the source s(q) sin(theta) exp(-q). The paper's
    R = q (3 + q + q^2) / 3 answers s = (q - 2) q (App. A), and first_order_density_q's
    R = q (3 + q) / 2 answers s = q, the density-gradient source q_z f00; and the operator
    itself is checked on the full 2D form in Cartesian q."""
    import sympy as sp

    q = sp.symbols("q", positive=True)

    def L(R):
        return sp.diff(R, q, 2) + (1 / q - 1) * sp.diff(R, q) - R / q**2

    assert sp.simplify(L(q * (3 + q + q**2) / 3) + (q - 2) * q) == 0
    assert sp.simplify(L(q * (3 + q) / 2) + q) == 0
    # the radial operator is div(q_hat f + grad f) on f = R sin(theta) exp(-q), in Cartesian form
    y, z = sp.symbols("y z", real=True)
    r = sp.sqrt(y**2 + z**2)
    R = (r * (3 + r) / 2)
    f = R * (z / r) * sp.exp(-r)
    div = sum(sp.diff(c / r * f + sp.diff(f, c), c) for c in (y, z))
    rhs = -r * (z / r) * sp.exp(-r)
    for pt in ((0.7, -1.3), (2.1, 0.4), (-0.3, 3.2)):
        assert abs(float((div - rhs).subs({y: pt[0], z: pt[1]}))) < 1e-12


def test_first_order_density_gradient_model_is_nested_centred_and_recovers_b():
    """first-order-2psi+ngrad: at b_n = 0 the first-order-2psi bins; its mean_q is the first
    moment of its density (quadrature), so its fitted density has zero mean; counts drawn from
    it give back b_n within 5 sigma, and its exact sampler's draws have its moments."""
    m = joint_model("first-order-2psi+ngrad")
    base = joint_model("first-order-2psi")
    tb = TRUTH["first-order-2psi"]
    assert "first-order-2psi" in m.nests
    assert np.allclose(m.density_bins({**tb, "b_n": 0.0}, EDGES), base.density_bins(tb, EDGES),
                       rtol=0, atol=1e-15)
    truth = {**tb, "b_n": 0.01}
    p = m.params(truth)
    qy, qz = np.meshgrid(np.linspace(-40, 40, 1601), np.linspace(-40, 40, 1601), indexing="ij")
    fq = m._fq(qy, qz, p) * (80 / 1600) ** 2
    assert np.sum(fq * qy) == pytest.approx(m.mean_q(p)[0], rel=1e-4)
    assert np.sum(fq * qz) == pytest.approx(m.mean_q(p)[1], rel=1e-4)
    x = sample_first_order(200000, m, truth, np.random.default_rng(5))
    pred = m.predictions(truth)
    for key, (i, j) in (("M_20", (2, 0)), ("M_11", (1, 1)), ("M_30", (3, 0)), ("M_03", (0, 3))):
        v = x[:, 0] ** i * x[:, 1] ** j
        assert abs(v.mean() - pred[key]) < 5 * v.std() / np.sqrt(len(v)), key
    _fit_recovers(m, m.density_bins(truth, EDGES), truth, 200000, 12, ("b_n", "epsA", "g", "kappa"))
