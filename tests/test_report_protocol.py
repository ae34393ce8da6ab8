"""The main job's MD protocol (md/jobs/report.py, _stage_md and the decision whether to fit): the
paper's start by default, frames classified as they come, the run stopped once plate+gas has
held, the fit made on the plate+gas stretch only and refused, with its reason, otherwise."""

import json
import math
import types

import pytest

import md.analysis.phases as phases
import md.jobs.report as report
from md.jobs.report import SIZES, STARTS, _stage_md, report_scene
from md.scene import MDScene


def _fake_classifier(monkeypatch, labels):
    """The per-frame classify(frame, variants=False) of the MD stage returns labels[k] for the
    k-th call (the last one after the end); every other call goes to the real classifier."""
    calls = {"k": 0}
    real = phases.classify

    def classify(frame, *args, **kw):
        if args or kw != {"variants": False}:
            return real(frame, *args, **kw)
        lab = labels[min(calls["k"], len(labels) - 1)]
        calls["k"] += 1
        return types.SimpleNamespace(label=lab, details={}, reason="fake", confidence=1.0)

    monkeypatch.setattr(report, "classify", classify)  # the name the MD stage calls


SIZE = dict(SIZES["quick"], frame_every=50, hold=1.0)
SCENE = MDScene.preset("interface").replace(N=300, equilibration_time=0.2, steps=1000)


def test_report_defaults_are_the_papers_protocol():
    sc = report_scene(MDScene.preset("interface"))
    assert sc.start == "boundary-driven" and sc.equilibration_time == 100.0 and STARTS[0] == "random"
    assert report_scene(MDScene.preset("interface"), "quick").start == "boundary-driven"
    assert report_scene(MDScene.preset("interface"), start="imposed-profile").impose_profile
    assert report_scene(MDScene.preset("interface"), start="plate").equilibration_time == 0.5


def test_stops_once_plate_gas_has_held_and_fits_that_stretch(monkeypatch, tmp_path):
    # labels per frame (every 50 steps = 0.25 t0): uniform, uniform, then plate+gas
    _fake_classifier(monkeypatch, ["uniform", "uniform"] + ["plate+gas"] * 100)
    frames, summary, proto = _stage_md(SCENE, 1, SIZE, tmp_path, False)
    assert proto["fit_refused"] is None and proto["placement"] == "random"
    assert proto["onset"] == "boundary-driven" and summary["model"]["start"] == "boundary-driven"
    # plate+gas from t = 0.75; held 1 t0 at t = 1.75: the run stops there (350 steps)
    assert proto["plate_gas_first_t0"] == pytest.approx(0.75) and proto["stopped_early"]
    assert summary["steps"] == 350 and math.isclose(proto["held_t0"], 1.0)
    assert [f.time for f in frames] == pytest.approx([0.75, 1.0, 1.25, 1.5, 1.75])
    log = json.loads((tmp_path / "md" / "segments.json").read_text())
    assert log["log"]["label"][:3] == ["uniform", "uniform", "plate+gas"]


def test_refuses_to_fit_without_plate_gas(monkeypatch, tmp_path):
    _fake_classifier(monkeypatch, ["uniform"] * 8 + ["plate+gas", "plate+gas"] + ["unclear"] * 100)
    frames, summary, proto = _stage_md(SCENE, 1, SIZE, tmp_path, False)
    assert not proto["stopped_early"] and summary["steps"] == 1000
    why = proto["fit_refused"]
    assert "no plate+gas at the end" in why and "unclear" in why and "t = 2.25" in why
    assert len(frames) == 10 and frames[-1].time == 5.0  # the second half, for the figures
    # plate+gas only at the very end, fewer than MIN_FIT_FRAMES frames: refused as well
    _fake_classifier(monkeypatch, ["uniform"] * 18 + ["plate+gas"] * 2)
    _, _, proto = _stage_md(SCENE, 1, SIZE, tmp_path, False)
    assert "fewer than" in proto["fit_refused"]


@pytest.mark.slow
def test_report_with_no_plate_gas_writes_the_refusal(monkeypatch, tmp_path):
    from md.jobs.report import run_report

    _fake_classifier(monkeypatch, ["uniform"])
    sc = report_scene(MDScene.preset("interface"), "quick").replace(steps=600)
    s = run_report(sc, out=tmp_path, quick=True, show_progress=False)
    assert s["fit_refused"].startswith("no plate+gas") and s["fit"]["fit_refused"] == s["fit_refused"]
    assert s["fit"]["source"].startswith("not fitted")
    text = (tmp_path / "report.md").read_text()
    assert "**Fit refused**: no plate+gas" in text and "Protocol: random placement" in text
