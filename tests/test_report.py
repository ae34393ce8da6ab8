"""The main job (md/jobs/report.py): helpers against exact results, and the --quick chain end to end."""

import json
import math

import numpy as np
import pytest

from md.analysis import HistogramDensity, central_moment, rotated_marginal


class _Gauss:
    """Anisotropic centred Gaussian density in (q_y, q_z) with variances (sy2, sz2)."""

    def __init__(self, sy2, sz2):
        self.sy2, self.sz2 = sy2, sz2

    def evaluate(self, qy, qz):
        return np.exp(-0.5 * (qy**2 / self.sy2 + qz**2 / self.sz2)) / (
            2 * np.pi * math.sqrt(self.sy2 * self.sz2))


def test_central_moments_match_samples():
    rng = np.random.default_rng(1)
    x = rng.gamma(2.0, 1.5, size=200_000)
    raw = {n: np.array([np.mean(x**n)]) for n in range(5)}
    for n in (2, 3, 4):
        assert central_moment(raw, n)[0] == pytest.approx(np.mean((x - x.mean()) ** n), rel=1e-9)


def test_rotated_marginal_of_gaussian_is_exact():
    g = _Gauss(1.0, 4.0)
    x = np.linspace(-3, 3, 13)
    # no rotation: the y marginal is N(0, 1); a quarter turn swaps the variances
    p0 = rotated_marginal(g, "y", x, 0.0, 30.0)
    assert np.allclose(p0, np.exp(-x**2 / 2) / math.sqrt(2 * np.pi), rtol=1e-10, atol=1e-14)
    p90 = rotated_marginal(g, "y", x, math.pi / 2, 30.0)
    assert np.allclose(p90, np.exp(-x**2 / 8) / math.sqrt(8 * np.pi), rtol=1e-10, atol=1e-14)
    # at psi the marginal along y has variance cos^2 psi * 1 + sin^2 psi * 4
    psi = 0.7
    v = math.cos(psi) ** 2 + 4 * math.sin(psi) ** 2
    p = rotated_marginal(g, "y", x, psi, 30.0)
    assert np.allclose(p, np.exp(-x**2 / (2 * v)) / math.sqrt(2 * np.pi * v), rtol=1e-9)


def test_hist_density_reproduces_bins():
    class H:
        bin_edges = (np.linspace(-2, 2, 5), np.linspace(-2, 2, 5))
        density = np.arange(16.0).reshape(4, 4)

    d = HistogramDensity(H())
    assert d.evaluate(np.array([-1.5, 1.5, 3.0]), np.array([-1.5, 0.5, 0.0])).tolist() == [0.0, 14.0, 0.0]


def _finite_numbers(obj, path=""):
    """Yield (path, value) for every number in a JSON object."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _finite_numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _finite_numbers(v, f"{path}[{i}]")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path, obj


def test_report_quick_end_to_end(cli, tmp_path):
    out = tmp_path / "rep"
    r = cli("md", "report", "--quick", "--out", str(out), "--json", timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout)
    summ = json.loads((out / "summary.json").read_text())
    assert res["agreement"] == summ["agreement"]
    ag = summ["agreement"]
    for name in ("analytic", "fem", "fem_drag", "langevin"):
        for axis in ("y", "z"):
            assert math.isfinite(ag["vdf_chi2_per_dof"][f"{name}_{axis}"])
        for n in (2, 3, 4):
            assert math.isfinite(ag["moments_chi2_per_dof"][f"{name}_order{n}"])
    for key in ("md_seconds", "analysis_seconds", "theory_seconds", "total_seconds"):
        assert summ["timings"][key] > 0
    for row in summ["speed_vs_error"]:
        assert math.isfinite(row["seconds"]) and math.isfinite(row["error"])
    assert summ["meta"]["toolkit_version"] and summ["meta"]["scene"]["N"] > 0
    assert summ["analysis"]["phase"]
    # no NaN/inf survived into the JSON (they would be null), numbers are plain
    assert all(isinstance(v, (int, float)) for _, v in _finite_numbers(summ))
    for f in ("report.md", "index.html", "snapshot.png", "profiles.png", "vdf.png", "moments.png",
              "series.png", "md/seed0/thermo.csv", "md/seed1/checkpoint.npz", "md/seed1/trajectory.xyz"):
        assert (out / f).stat().st_size > 0, f
    text = (out / "report.md").read_text()
    assert "chi2/dof" in text
    # the ensemble: one window per seed (steady or not, with the reason), before any fit
    seeds = summ["protocol"]["seeds"]
    assert [d["seed"] for d in seeds] == summ["meta"]["seeds"] == [0, 1]
    for d in seeds:
        assert isinstance(d["window"]["steady"], bool) and d["window"]["reason"]
    assert len(summ["ensemble"]["seed_table"]["per_seed"]) == 2
    assert text.index("## Steady window and seeds") < text.index("## Tracer model")
    if not any(d["window"]["steady"] for d in seeds):
        assert summ["fit_refused"].startswith("no seed has a steady plate+gas window")


def test_langevin_runs_at_the_converged_joint_drag_fit():
    """The Langevin ensemble carries (g, nu) and is drawn with (kappa, psi): from the joint fit
    fem+drag of the main slab when it converged and is not flagged, else from the marginal fit."""
    from types import SimpleNamespace

    from md.jobs.report import _langevin_params

    ff = SimpleNamespace(kappa=1.0, g=0.1, nu=0.5, psi=0.3)
    fit = {"converged": True, "flagged": False, "values": {"kappa": 0.9, "g": 0.27, "nu": 0.22, "psi": 0.23}}
    joint = {"main": {"fits": {"fem+drag": fit}}}
    lp = _langevin_params(joint, ff, "fem-vdf+drag")
    assert (lp.kappa, lp.g, lp.nu, lp.psi, lp.a) == (0.9, 0.27, 0.22, 0.23, 0.0) and "joint" in lp.source
    for bad in ({**fit, "converged": False}, {**fit, "flagged": True}):
        lp = _langevin_params({"main": {"fits": {"fem+drag": bad}}}, ff, "fem-vdf+drag")
        assert (lp.g, lp.nu) == (0.1, 0.5) and lp.source == "the fit fem-vdf+drag"
    assert _langevin_params(None, ff, "fem").source == "the fit fem"


def test_the_page_states_both_dispersions_and_which_is_used():
    from md.jobs.report_page import _dispersion_text

    d = {"blocks": {"phi": 0.982, "sigma": 0.022, "blocks": 12, "cells": 420},
         "groups": {"phi": 1.051, "sigma": 0.034, "blocks": 3, "cells": 850}, "phi": 1.051}
    t = _dispersion_text(d)
    assert "between blocks 0.982 +- 0.022 (12 blocks, 420 cells)" in t
    assert "between seeds 1.051 +- 0.034 (3 seeds, 850 cells)" in t and "larger" in t
    assert "between seeds" not in _dispersion_text({"blocks": d["blocks"], "phi": 1.0})
    assert _dispersion_text(None) == "no block estimate"
