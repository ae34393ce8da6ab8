"""The histograms the main job writes (joint.npz) and `python -m md joint`, which fits them again
without the MD: the file round-trips exactly, and a refit recovers the fit of the same data."""

import json

import numpy as np
import pytest

from md.analysis.joint import JointVDF, fit_joint
from md.analysis.joint_hist import load_histograms, save_histograms
from md.analysis.synthetic import sample_tracer
from md.jobs.joint_refit import refit
from md.jobs.report import JOINT_FILE
from powdershear import ParameterError


def _hist(seed, n=20000):
    x = sample_tracer(n, kappa=1.3, D=5.2, epsA=0.02, psi=0.7, shear_rate=0.1, seed=seed)
    jv = JointVDF(center=False, bins=40, range=(-6, 6))
    for k, part in enumerate(np.array_split(x, 4)):
        jv.compute(part, block=(0, k))
    return jv.histogram()


def _report(tmp_path):
    hists = {0.0: _hist(1), 1.0: _hist(2)}
    save_histograms(tmp_path / JOINT_FILE, hists)
    (tmp_path / "summary.json").write_text(json.dumps(
        {"meta": {"scene": {"shear_rate": 0.1}}, "analysis": {"interface": {"eps": 0.3}}}))
    return hists


def test_histograms_round_trip(tmp_path):
    hists = _report(tmp_path)
    back = load_histograms(tmp_path / JOINT_FILE)
    assert sorted(back) == [0.0, 1.0]
    for k, h in hists.items():
        b = back[k]
        assert np.array_equal(b.counts, h.counts) and np.array_equal(b.edges, h.edges)
        assert b.total == h.total and b.labelled == h.labelled
        assert np.array_equal(b.block_counts, h.block_counts) and np.array_equal(b.block_totals, h.block_totals)


def test_refit_is_the_fit_of_the_same_histogram(tmp_path):
    hists = _report(tmp_path)
    r = refit(tmp_path, ["first-order"], "main")
    assert [row["slab"] for row in r["slabs"]] == [[0.0, 1.0]]
    f = r["slabs"][0]["fits"]["first-order"]
    ref = fit_joint("first-order", hists[0.0], dispersion="blocks")
    for k, v in ref.values.items():
        assert f["values"][k] == pytest.approx(v, rel=1e-6, abs=1e-9)
    assert f["A"] == pytest.approx(ref.values["epsA"] / 0.3)
    assert r["slabs"][0]["ranking"]["best_aic"] in ("first-order", None)


def test_refit_refuses_bad_input(tmp_path):
    with pytest.raises(ParameterError, match="folder"):
        refit(tmp_path / "none")
    _report(tmp_path)
    with pytest.raises(ParameterError, match="models"):
        refit(tmp_path, ["nope"])
    with pytest.raises(ParameterError, match="slabs"):
        refit(tmp_path, ["first-order"], "5")


def test_refit_smooths_the_friction_when_asked(tmp_path):
    """delta reaches the FEM models (the profile of `md joint --delta`): the fit at delta > 0 is
    another model's fit, recorded with its delta, and delta out of range is refused."""
    _report(tmp_path)
    a = refit(tmp_path, ["fem+drag"], "main", delta=0.0)
    b = refit(tmp_path, ["fem+drag"], "main", delta=1.0)
    assert a["delta"] == 0.0 and b["delta"] == 1.0
    fa, fb = a["slabs"][0]["fits"]["fem+drag"], b["slabs"][0]["fits"]["fem+drag"]
    assert fa["converged"] and fb["converged"]
    assert abs(fa["minus2logL"] - fb["minus2logL"]) > 1.0
    with pytest.raises(ParameterError, match="delta"):
        refit(tmp_path, ["fem+drag"], "main", delta=9.0)


SMALL_FEM = dict(radius=16.0, order=2, h_max=1.5, h_min=0.02, grading=0.5)


@pytest.mark.parametrize("truth_delta", [1.5])
def test_fitted_delta_recovers_the_smoothing_of_its_own_draws(truth_delta):
    """Counts drawn from the FEM model at a known smoothing: the profiled delta comes back within
    5 of its curvature errors, the search saw the ends, and the Coulomb end (delta = 0) is far
    worse in -2 log L."""
    from md.analysis.joint import JointHistogram, joint_model
    from md.analysis.models import FEMModel
    from md.jobs.joint_refit import profile_delta

    edges = np.linspace(-6.0, 6.0, 41)
    truth = {"kappa": 1.3, "g": 0.05, "epsA": 0.004 * 1.3**4, "psi": 0.7}
    P = joint_model("fem", fem=FEMModel(**SMALL_FEM, delta=truth_delta)).density_bins(truth, edges).ravel()
    cells = np.maximum(np.append(P, 1 - P.sum()), 0.0)
    n = 200000
    counts = np.random.default_rng(11).multinomial(n, cells / cells.sum())
    h = JointHistogram(counts=counts[:-1].reshape(40, 40).astype(float), edges=edges, total=n)
    p = profile_delta(h, "fem", SMALL_FEM, 0.0, 4.0)
    assert not p["at_bound"] and p["error"] is not None and p["fit"].converged
    assert abs(p["delta"] - truth_delta) < 5 * p["error"], (p["delta"], p["error"])
    pts = dict(p["points"])
    assert 0.0 in pts and 4.0 in pts and pts[0.0] - min(pts.values()) > 25.0
    for k, v in truth.items():
        assert abs(p["fit"].values[k] - v) < 5 * p["fit"].errors[k] + 0.05 * abs(v), k
    with pytest.raises(ParameterError, match="model"):
        profile_delta(h, "first-order", SMALL_FEM)
    with pytest.raises(ParameterError, match="hi"):
        profile_delta(h, "fem", SMALL_FEM, 1.0, 1.1)


def test_delta_fit_command_writes_one_row_per_slab_and_model(tmp_path):
    from md.jobs.joint_refit import fit_delta

    _report(tmp_path)
    r = fit_delta(tmp_path, ["fem"], "main", 0.0, 2.0)
    (row,) = r["delta_fit"]
    f = row["fits"]["fem"]
    assert row["slab"] == [0.0, 1.0] and 0.0 <= f["delta"] <= 2.0 and f["evaluations"] >= 3
    assert f["digest"]["converged"] and "shells" in f["residuals"]
    with pytest.raises(ParameterError, match="models"):
        fit_delta(tmp_path, ["first-order"], "main")
