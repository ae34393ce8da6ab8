"""No silent wrong answer, no traceback, no lost run: output paths checked first, non-finite
results refused, coarse MD steps flagged, failed sweeps and unusable checkpoints reported."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import warnings

import numpy as np
import pytest
from _sweep_doubles import FAKE

import md.__main__ as md_main
from md.scene import MDScene
from powdershear import (
    SEED_MAX,
    NumericalError,
    ParameterError,
    check_finite_result,
    check_output_dir,
    check_output_file,
    check_seed,
)


def call(main, argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def test_output_checks(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ParameterError, match="an existing file"):
        check_output_dir("out", f)
    with pytest.raises(ParameterError, match="is a file, not a folder"):
        check_output_dir("out", f / "a" / "b")
    with pytest.raises(ParameterError, match="cannot create"):
        check_output_dir("out", "/proc/nope/x")
    with pytest.raises(ParameterError, match="an existing folder"):
        check_output_file("png", tmp_path)
    assert check_output_dir("out", tmp_path / "new" / "deep").is_dir()
    assert check_output_file("png", tmp_path / "p" / "x.png").parent.is_dir()
    assert list((tmp_path / "new" / "deep").iterdir()) == []  # the write test leaves nothing


def test_refused_command_leaves_no_folder_behind(tmp_path):
    out = tmp_path / "a" / "b"
    rc, _, err = call(md_main.main, ["run", "--out", str(out), "--set", "density=nan"])
    assert rc == 2 and "density" in err
    assert not (tmp_path / "a").exists()


def test_seed_range_and_integers_are_exact():
    assert check_seed("seed", SEED_MAX) == SEED_MAX and check_seed("seed", 7.0) == 7
    for bad in (SEED_MAX + 1, -1, 1.5, 1e20, float("nan")):
        with pytest.raises(ParameterError):
            check_seed("seed", bad)


def test_check_finite_result_walks_nested_values():
    check_finite_result("x", {"a": [1.0, np.ones(3)], "b": None, "c": "text"}, "g", 1, "ok")
    for bad in ({"a": [1.0, np.array([1.0, np.nan])]}, [math.inf], {"m": {"k": -math.inf}}):
        with pytest.raises(NumericalError, match="parameter 'g'.*not finite"):
            check_finite_result("the moments", bad, "g", 1, "ok")


def test_fem_non_finite_solution_is_an_error_not_converged(monkeypatch):
    from kramers import fem

    orig = fem.adaptive.assemble_and_solve

    def broken(*args, **kwargs):
        basis, u, lam, tm = orig(*args, **kwargs)
        return basis, u * np.nan, lam, tm

    monkeypatch.setattr(fem.adaptive, "assemble_and_solve", broken)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(NumericalError, match="mass or the moments is not finite"):
            fem.solve(g=0.0, tol=1e-2, options=fem.SolveOptions(order=1, estimate=False, adapt=False))


def test_fem_refuses_a_tail_no_mesh_resolves():
    from kramers import fem

    with pytest.raises(ParameterError, match="parameter 'nu'.*radius <= 2000") as e:
        fem.solve(g=20.0, nu=0.01)
    assert "'mesh'" not in str(e.value)


def test_step_warnings_rule():
    from md.engine.observers import step_warnings

    paper = MDScene.preset("interface")
    assert step_warnings(paper, {"relative_residual": 0.0063}) == []
    assert step_warnings(paper, {"relative_residual": float("nan")}) == []
    coarse = paper.replace(dissipation=100.0)  # dt = 0.005: zeta dt / m = 0.5
    w = step_warnings(coarse, {"relative_residual": 0.94})
    assert [x["what"] for x in w] == ["energy_budget_residual", "dashpot_step"]
    # the smaller of dt sqrt(0.01 / 0.94) = 5.16e-4 and 0.1 / zeta = 1e-3
    assert all(x["recommended_dt"] == pytest.approx(5.2e-4) for x in w)
    w = step_warnings(paper.replace(dissipation=30.0), {"relative_residual": 0.01})  # 0.15
    assert len(w) == 1 and w[0]["recommended_dt"] == pytest.approx(0.1 / 30.0, rel=0.02)


def test_sweep_with_failed_runs_exits_2_after_writing(tmp_path, monkeypatch):
    monkeypatch.setenv("POWDERSHEAR_FAKE_SECONDS", "0.0")
    monkeypatch.setenv("POWDERSHEAR_FAKE_FAIL", "0.1")
    out = tmp_path / "sw"
    rc, stdout, err = call(md_main.main, ["sweep", "--task", FAKE, "--scheduler", "synchronous",
                                          "--N", "500", "--steps", "10", "--shear-rate", "0.01,0.1",
                                          "--dissipation", "1", "--out", str(out), "--no-figure",
                                          "--json"])
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "1 of 2 runs failed" in lines[0]
    res = json.loads(stdout)
    assert res["counts"]["failed"] == 1 and (out / "result.json").exists()


def test_unusable_checkpoint_is_reported(tmp_path):
    from md.jobs.sweep import _simulate_resumable

    scene = MDScene(N=125, steps=5, equilibration_time=0.05)
    (tmp_path / "checkpoint.npz").write_bytes(os.urandom(500))
    with pytest.warns(RuntimeWarning, match="not used"):
        summary = _simulate_resumable(scene, 0, tmp_path, checkpoint_every=100)
    assert any("checkpoint" in w and "afresh" in w for w in summary["warnings"])
    assert summary["resumed_from_step"] is None and summary["steps"] == 5
