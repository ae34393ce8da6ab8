"""The main job's MD protocol (md.jobs.ensemble and md/jobs/report.py): the paper's start by
default, each seed measured only in its steady window (the fixed rule of md.analysis.steady), a
seed stopped once its window is steady and long enough, the fit refused without a steady window,
and the seed spread of a recorded run against its block errors."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import md.jobs.ensemble as ens
from md.analysis.phases import LIQUID_DENSITY, classify
from md.analysis.series import SERIES, frame_series, gas_temperature
from md.analysis.synthetic import plate_frame
from md.jobs.report import SIZES, STARTS, _stage_md, report_scene
from md.scene import MDScene
from powdershear import ParameterError

SCENE = MDScene.preset("interface").replace(N=300, equilibration_time=0.2, steps=1200)


def test_report_defaults_are_the_papers_protocol():
    sc = report_scene(MDScene.preset("interface"))
    assert sc.start == "boundary-driven" and sc.equilibration_time == 100.0 and STARTS[0] == "random"
    assert report_scene(MDScene.preset("interface"), "quick").start == "boundary-driven"
    assert report_scene(MDScene.preset("interface"), start="imposed-profile").impose_profile
    assert report_scene(MDScene.preset("interface"), start="plate").equilibration_time == 0.5
    assert SIZES["default"]["seeds"] >= 3


def _records(labels, series_fn):
    return [{"step": 50 * (k + 1), "time": 0.25 * (k + 1), "label": lab, **series_fn(k)}
            for k, lab in enumerate(labels)]


def _noise(seed, transient=None):
    rng = np.random.default_rng(seed)

    def fn(k):
        out = {name: 1.0 + 0.01 * rng.standard_normal() for name in SERIES}
        if transient is not None:
            out["gas_density"] += transient * math.exp(-k / 10.0)
        return out
    return fn


def test_window_of_a_seed_follows_the_rule():
    # uniform, then plate+gas with a gas density that relaxes (e^{-k/10}, 50x the noise)
    recs = _records(["uniform"] * 5 + ["plate+gas"] * 200, _noise(1, transient=0.5))
    w = ens.seed_window(recs, "plate+gas")
    assert w["steady"], w["reason"]
    assert w["since"] == pytest.approx(1.5) and w["start"] > w["since"]
    # the gas-density transient sets the start: 0.5 e^{-k/10} below the noise 0.01 needs k > 39
    assert w["series"]["gas_density"]["start_index"] + 5 <= w["start_index"]
    assert w["start_index"] - 5 > 25 and "gas_density" in w["reason"]
    # another pattern last, or an undefined series: no window
    w2 = ens.seed_window(recs + _records(["unclear"], _noise(2)), "plate+gas")
    assert not w2["steady"] and "the last label is unclear" in w2["reason"]
    bad = recs[:-1] + [dict(recs[-1], gas_temperature=math.nan)]
    w3 = ens.seed_window(bad, "plate+gas")
    assert not w3["steady"] and "gas_temperature" in w3["reason"]


def _fake_segment(labels, seed):
    """on_segment of the ensemble with given labels and stationary series (noise)."""
    calls = {"k": 0}
    fn = _noise(seed)

    def seg(frame):
        k = calls["k"]
        calls["k"] += 1
        return {"label": labels[min(k, len(labels) - 1)], **fn(k)}
    return seg


def test_seed_stops_once_its_window_is_steady_and_long(monkeypatch, tmp_path):
    monkeypatch.setattr(ens, "_on_segment", _fake_segment(["uniform"] * 2 + ["plate+gas"] * 400, 3))
    sc = SCENE.replace(steps=4000)
    r = ens.run_seed(sc, 1, tmp_path / "s1", "plate+gas", window=4.0, sample_every=50)
    assert r.window["steady"] and r.window["length"] >= 4.0, r.window["reason"]
    assert r.stopped_early and r.summary["steps"] < sc.steps
    assert r.frames and all(f.time >= r.window["start"] - 1e-9 for f in r.frames)
    assert r.frames[-1].time == pytest.approx(r.window["end"])
    log = json.loads((tmp_path / "s1" / "segments.json").read_text())
    assert log["log"]["label"][:3] == ["uniform", "uniform", "plate+gas"]
    assert len(log["log"]["potential_energy_per_particle"]) == len(log["log"]["label"])


def test_refuses_to_fit_without_a_steady_window(monkeypatch, tmp_path):
    monkeypatch.setattr(ens, "_on_segment", _fake_segment(["uniform"] * 4 + ["unclear"] * 100, 4))
    size = dict(SIZES["quick"], sample_every=50, frame_every=50, window=2.0)
    frames, labels, runs, summary, proto = _stage_md(SCENE, [1], size, tmp_path, _Bar())
    assert summary["steps"] == SCENE.steps and not runs[0].stopped_early
    why = proto["fit_refused"]
    assert why.startswith("no seed has a steady plate+gas window") and "unclear" in why
    assert frames and all(b is None for b in labels)  # the last half, for the figures only


class _Bar:
    def update(self, n):
        pass


def test_plug_at_the_mean_density_is_not_a_plate():
    # a plate-shaped region at the box's mean density (the boundary-driven plug) is not a liquid
    plug = plate_frame(L=20.0, n_l=0.35, n_g=0.02, h=5.0, seed=1)
    liquid = plate_frame(L=20.0, n_l=0.80, n_g=0.02, h=5.0, seed=1)
    assert classify(liquid).label == "plate+gas"
    r = classify(plug)
    assert r.label == "unclear" and f"< {LIQUID_DENSITY:g}" in r.reason
    assert frame_series(liquid, classify(liquid))["dense_density"] > LIQUID_DENSITY


def test_gas_temperature_of_a_synthetic_plate():
    T, gd = 2.0, 0.3
    vals = []
    for seed in range(5):
        f = plate_frame(L=20.0, n_l=0.8, n_g=0.08, h=4.0, seed=seed, temperature=T, shear_rate=gd)
        vals.append(gas_temperature(f))
    # T_yy about the layer mean: T + gd^2 / 12 (the streaming change across a 1 sigma layer)
    want = T + gd**2 / 12
    n_gas = 0.08 * 20.0**2 * 8  # ~8 gas layers of 1 sigma
    err = T * math.sqrt(2 / n_gas) / math.sqrt(len(vals))
    assert abs(np.mean(vals) - want) < 5 * err


#: the frame sums of the default report (5 seeds, 70 t0 windows) and of the one before it
#: (3 seeds, 120 t0 windows), whose seeds' u_y moments differ beyond their block errors
FRAMES_RECORD = Path(__file__).parent / "data" / "report_main_slab_frames.npz"
FRAMES_RECORD_3X120 = Path(__file__).parent / "data" / "report_main_slab_frames_3x120.npz"


def _recorded_seeds(record):
    """Per seed (values, errors) of the main quantities: from a recorded seed table (JSON), or
    recomputed at today's BLOCKS_PER_SEED from a report's main_slab_frames.npz."""
    if record.suffix == ".npz":
        with np.load(record, allow_pickle=False) as z:
            sums = {k: z[k] for k in z.files}
        rec = ens.table_from_sums(sums, ens.BLOCKS_PER_SEED)
    else:
        rec = json.loads(record.read_text())
    per = [p for p in rec["per_seed"] if p["numbers"] is not None]
    return rec, per


def _spread(per, names):
    total, dof, out = 0.0, 0, {}
    for name in names:
        m = np.array([p["numbers"]["values"][name] for p in per])
        e = np.array([p["numbers"]["errors"][name] for p in per])
        out[name] = ens.seed_spread(m, e)
        total += out[name]["chi2"]
        dof += out[name]["dof"]
    return out, float(stats.chi2.sf(total, dof))


U_Z_FAMILY = ("<u_z^2>", "<u_y u_z>", "<u_z^3>", "<u_z^4>", "<u_y u_z^3>")
RECORDS = {
    "frames-0.25-affine": Path(__file__).parent / "data" / "report_seed_table.json",
    # the run after the faster defaults (frames every 0.5 t0, adaptive lists), its seed table redone
    # from its frame sums at 16 blocks per seed: seed 2's u_y moments lie 3-4 of their errors
    # below the other seeds' (<u_y^2>: chi^2 14.4 for 2 dof), a variance between the seeds'
    # states that the within-seed blocks cannot see; the pooled errors carry it (between_runs)
    "frames-0.5-adaptive": pytest.param(
        FRAMES_RECORD_3X120, marks=pytest.mark.xfail(strict=True, reason="the seeds' u_y moments differ "
                                                     "beyond their block errors (<u_y^2> p = 8e-4)")),
    # today's defaults: five seeds, 70 t0 windows
    "frames-0.5-5x70": FRAMES_RECORD,
}


@pytest.mark.parametrize("record", list(RECORDS.values()), ids=list(RECORDS))
def test_seed_spread_agrees_with_block_errors_on_the_recorded_run(record):
    """The recorded per-seed main-slab numbers of a default report run (3 or 5 seeds at N = 10^4):
    the spread of the seed means about their weighted mean is what each seed's block errors
    say (chi^2 with S - 1 dof per quantity)."""
    rec, per = _recorded_seeds(record)
    assert len(per) >= 3
    spread, p_total = _spread(per, ens.MAIN_QUANTITIES)
    for name, sp in spread.items():
        assert sp["p"] > 1e-3, (name, sp)
    assert p_total > 1e-3
    # and the pooled block errors are the per-seed ones shrunk by about sqrt(S)
    pooled = rec["pooled"].get("block_errors") or rec["pooled"]["errors"]
    for name in ("<u_y^2>", "<u_y^4>"):
        e = np.array([p["numbers"]["errors"][name] for p in per])
        ratio = pooled[name] / (np.sqrt(np.mean(e**2)) / math.sqrt(len(per)))
        assert 0.5 < ratio < 2.0, (name, ratio)


def test_recorded_run_u_z_moments_agree_and_pooled_errors_carry_the_seed_variance():
    """The three-seed record at 16 blocks per seed: every u_z moment and <u_y u_z> scatter between
    seeds as their block errors say; the pooled error of each quantity is its block error with
    the DerSimonian-Laird variance between seeds added, and covers the seed means' own spread."""
    rec, per = _recorded_seeds(FRAMES_RECORD_3X120)
    spread, p_total = _spread(per, U_Z_FAMILY)
    assert all(sp["p"] > 1e-3 for sp in spread.values()) and p_total > 1e-3, spread
    pooled, S = rec["pooled"], len(per)
    for name in ens.MAIN_QUANTITIES:
        tau2 = pooled["tau2"][name]
        be, e = pooled["block_errors"][name], pooled["errors"][name]
        assert e >= be and (tau2 > 0) == (e > be)
        m = np.array([p["numbers"]["values"][name] for p in per])
        # the seed means' spread, as a variance of their mean, is covered by the pooled error
        # within the chi^2 (S - 1 dof) 1e-3 quantile
        assert m.var(ddof=1) / S < e**2 * stats.chi2.ppf(1 - 1e-3, S - 1) / (S - 1), name


def test_seed_table_from_frame_sums_is_the_moments_of_the_frames():
    """The seed table's numbers come from per-frame sums (window_sums, kept by the report in
    main_slab_frames.npz): they equal RotatedMoments' own Cartesian moments and block errors of
    the same labelled frames, and the table redone from the sums alone is the same table."""
    from md.analysis.vdf import RotatedMoments

    runs = []
    for seed in (3, 4):
        frames = [plate_frame(L=14.0, n_l=0.8, n_g=0.05, h=4.0, seed=100 * seed + i, temperature=1.5)
                  for i in range(10)]
        for i, f in enumerate(frames):
            f.time = float(i)
        runs.append(ens.SeedRun(seed, [], {"steady": True}, frames, {}))
    table = ens.seed_table(runs, blocks_per_seed=5)
    fr, lab = ens.window_blocks(runs, 5)
    rm = RotatedMoments(slab=(0.0, 1.0), reference="interface", center=True, bins=60, range=(-6.0, 6.0))
    for f, b in zip(fr, lab, strict=True):
        rm.compute(f, block=b)
    vec, cov, labels = rm.cartesian_moments((2, 3, 4), 0)
    pos = {(n - k, k): i for i, (n, k) in enumerate(labels)}
    pooled = table["pooled"]
    assert pooled["blocks"] == 10 and pooled["samples"] == rm.count
    for name, ab in ens.MAIN_QUANTITIES.items():
        i = pos[ab]
        assert pooled["values"][name] == pytest.approx(vec[i], rel=1e-12)
        assert pooled["errors"][name] == pytest.approx(math.sqrt(cov[i, i]), rel=1e-9)
    sums = ens.window_sums(runs)
    assert sums["sums"].shape == (20, len(ens.MAIN_QUANTITIES)) and list(sums["seed"][:10]) == [3] * 10
    again = ens.table_from_sums(sums, 5)
    assert again["pooled"] == pooled and again["spread"] == table["spread"]
    assert [p["numbers"] for p in again["per_seed"]] == [p["numbers"] for p in table["per_seed"]]
    with pytest.raises(ParameterError, match="blocks_per_seed"):
        ens.table_from_sums(sums, 1)
