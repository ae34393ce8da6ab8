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
