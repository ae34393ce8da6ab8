"""The settle task of the phase-diagram sweeps (md.jobs.settle) and the diagram verdicts
(md.jobs.diagrams): a run counts as settled only when its label has held with steady series."""

import math

import numpy as np
import pytest

from md.jobs.diagrams import SWEEPS, diagram_points, grids
from md.jobs.phase_diagram import UNSETTLED
from md.jobs.settle import settle_point, settled_window
from md.scene import MDScene


def _recs(labels, U, gas=None, dt=5.0):
    return [{"time": dt * (k + 1), "label": lab, "potential_energy_per_particle": U[k],
             "gas_density": None if gas is None else gas[k]} for k, lab in enumerate(labels)]


def test_settled_needs_the_hold_and_steady_series():
    rng = np.random.default_rng(0)
    n = 80
    U = -3.0 + 0.01 * rng.standard_normal(n)
    gas = 0.08 + 0.002 * rng.standard_normal(n)
    labels = ["uniform"] * 20 + ["plate+gas"] * 60  # plate+gas from t = 105 to 400
    v = settled_window(_recs(labels, U, gas), hold=200)
    assert v["settled"] and v["label"] == "plate+gas" and v["since"] == 105
    # held only 150 t0 of 200
    v = settled_window(_recs(labels[:50], U[:50], gas[:50]), hold=200)
    assert not v["settled"] and "held 145 t0 of 200" in v["reason"]
    # the gas density still falls: not settled although the label held
    drift = gas - 0.0005 * np.arange(n)
    v = settled_window(_recs(labels, U, drift), hold=200)
    assert not v["settled"] and ("gas_density drifts" in v["reason"] or "shorter than 200" in v["reason"])
    # an unclear label never settles
    v = settled_window(_recs(["unclear"] * n, U), hold=50)
    assert not v["settled"] and "unclear" in v["reason"]
    # a pattern without gas is judged on U/N alone
    v = settled_window(_recs(["plate"] * n, U), hold=200)
    assert v["settled"] and "gas_density" not in v["window"]["series"]


def _rec(n, g, z, seed, phase, settled=True):
    return {"status": "done", "phase": phase, "seed": seed,
            "point": {"density": n, "shear_rate": g, "dissipation": z},
            "summary": {"settled": settled, "run_time_t0": 300.0}}


def test_diagram_verdicts():
    recs = [_rec(0.3, 0.1, 0.1, 0, "plate+gas"), _rec(0.3, 0.1, 0.1, 1, "plate+gas"),
            _rec(0.3, 0.1, 1.0, 0, "plate"), _rec(0.3, 0.1, 1.0, 1, "cylinder"),
            _rec(0.3, 1.0, 0.1, 0, "uniform"), _rec(0.3, 1.0, 0.1, 1, "uniform", settled=False)]
    pts = {(p["shear_rate"], p["dissipation"]): p for p in diagram_points(recs)}
    assert pts[(0.1, 0.1)]["phase"] == "plate+gas"
    assert pts[(0.1, 1.0)]["phase"] == "varies"
    assert pts[(1.0, 0.1)]["phase"] == UNSETTLED + "uniform"


def test_grids_hold_every_table1_point():
    table1 = {"a": (0.305, 10**-1, 10**-2), "b": (0.0904, 10**-0.5, 10**0.5),
              "c": (0.156, 10**-0.5, 10**0), "d": (0.305, 10**-0.2, 10**0.2),
              "e": (0.0904, 10**-2, 10**-1), "f": (0.156, 10**-1, 10**-0.75),
              "g": (0.305, 10**-1, 10**-1), "h": (0.723, 10**-2, 10**-1), "i": (0.723, 10**-2, 10**-2)}
    pts = {(round(n, 6), round(math.log10(g), 6), round(math.log10(z), 6))
           for name in SWEEPS if name.startswith("le-") for gr in grids(name) for n, g, z in gr.points()}
    for key, (n, g, z) in table1.items():
        assert (round(n, 6), round(math.log10(g), 6), round(math.log10(z), 6)) in pts, key
    for name in SWEEPS:
        assert all(len(gr.seeds) >= 2 for gr in grids(name))
    zoom = grids("zoom-0.305")[0]
    steps = np.diff(np.log10(zoom.shear_rates))
    assert np.allclose(steps, 0.1)


def test_settle_task_runs_and_records(tmp_path):
    sc = MDScene().replace(N=300, equilibration_time=0.5, steps=2000, skin=0.5)
    res = settle_point(sc, 0, tmp_path / "run", hold=2.0, segment=1.0)
    s = res["summary"]
    assert res["phase"] == s["label"] and len(s["labels"]) == len(s["times"]) == len(s["gas_density"])
    assert s["run_time_t0"] <= 10.0 + 1e-9 and s["cap_t0"] == pytest.approx(10.0)
    assert s["settled"] == (s["run_time_t0"] < 10.0 - 1e-9) or s["settled"]
    w = s["wall_seconds"]
    assert w["total"] >= w["shear"] > 0 and w["equilibration"] > 0
    # resumable: the same call finds the finished run and does not run again
    again = settle_point(sc, 0, tmp_path / "run", hold=2.0, segment=1.0)
    assert again["summary"]["times"] == s["times"] and again["summary"]["resumed_from_step"] is not None


def test_collect_copies_finished_runs_only(tmp_path):
    """A failed run (a crashed worker, say) is not a result: collect leaves it out of the
    committed records, and a changed finished record is copied again."""
    from md.jobs.diagrams import collect
    from md.jobs.sweep_grid import make_record, result_path
    from powdershear import atomic_write_json

    out, dest = tmp_path / "out", tmp_path / "dest"
    (scene, s0), (scene1, s1) = list(grids("le-0.305")[0].runs())[:2]
    atomic_write_json(result_path(out / "le-0.305", scene, s0),
                      make_record(scene, s0, "done", "plate", {"settled": True}, "", 1.0))
    atomic_write_json(result_path(out / "le-0.305", scene1, s1),
                      make_record(scene1, s1, "failed", None, {}, "RuntimeError: boom", 1.0))
    assert collect("le-0.305", out, dest) == 1
    assert result_path(dest / "le-0.305", scene, s0).exists()
    assert not result_path(dest / "le-0.305", scene1, s1).exists()
    assert collect("le-0.305", out, dest) == 0  # unchanged: nothing copied


def test_table1_grids_are_the_grid_runs_of_the_nine_points(tmp_path):
    """The finite-size check runs the nine Table I points first; their records must be the
    grid's own (the same paths), so the full sweep later skips them."""
    from md.jobs.diagrams import table1_grids
    from md.jobs.sweep_grid import result_path

    seen = set()
    for name in ("le-0.0904", "le-0.156", "le-0.305", "le-0.723"):
        full = {result_path(tmp_path, sc, s) for gr in grids(name) for sc, s in gr.runs()}
        for gr in table1_grids(name):
            for sc, s in gr.runs():
                assert result_path(tmp_path, sc, s) in full
                seen.add((sc.density, round(math.log10(sc.shear_rate), 6),
                          round(math.log10(sc.dissipation), 6)))
    assert len(seen) == 9
    assert table1_grids("walls-0.305") == []


def test_a_blown_up_run_goes_down_the_ladder_of_time_steps(tmp_path, monkeypatch):
    """The rule for strong shear and weak dissipation: a blow-up is not a result; the run starts
    again at the next dt of RETRY_DTS with the same cap in t0, the record lists the failed
    attempts, a resumed task goes straight to the rung it had reached, and a blow-up on the last
    rung is the run's error."""
    import md.jobs.settle as settle_mod
    from md.core.errors import BlowUpError

    real_run, calls = settle_mod.run, []
    ladder = settle_mod.RETRY_DTS
    assert all(b < a for a, b in zip(ladder, ladder[1:], strict=False))

    def run_until(last_bad):
        def run(plan):
            calls.append(plan.scene.dt)
            if plan.scene.dt > last_bad * (1 - 1e-9):
                raise BlowUpError(plan.scene.dt, 123, "a particle moved too far",
                                  checkpoint=str(plan.out / "checkpoint.npz"))
            return real_run(plan)
        return run

    sc = MDScene().replace(N=300, equilibration_time=0.5, steps=1000, skin=0.5)  # 5 t0 at dt 0.005
    # blows up at the scene's dt and the first rung, settles on the second
    monkeypatch.setattr(settle_mod, "run", run_until(ladder[0]))
    res = settle_point(sc, 0, tmp_path / "run", hold=2.0, segment=1.0)
    s = res["summary"]
    assert calls == [sc.dt, ladder[0], ladder[1]]
    assert s["dt"] == ladder[1] and [r["dt"] for r in s["retried"]] == [sc.dt, ladder[0]]
    assert all(r["step"] == 123 and r["reason"] == "a particle moved too far"
               and r["checkpoint"] == "checkpoint.npz" for r in s["retried"])
    assert str(tmp_path) not in str(s["retried"])
    assert (tmp_path / "run" / "retry" / "retry").is_dir()
    assert s["cap_t0"] == pytest.approx(5.0) and s["run_time_t0"] <= 5.0 + 1e-9
    again = settle_point(sc, 0, tmp_path / "run", hold=2.0, segment=1.0)
    assert calls[3:] == [ladder[1]] and again["summary"]["times"] == s["times"]
    assert again["summary"]["retried"] == s["retried"]

    # a run that needs no retry says so
    calls.clear()
    monkeypatch.setattr(settle_mod, "run", run_until(1.0))
    assert settle_point(sc, 0, tmp_path / "fine", hold=2.0, segment=1.0)["summary"]["retried"] is None
    assert calls == [sc.dt]

    # a blow-up on every rung is the verdict HEATING (no steady state), with every rung's
    # blow-up; on resume it is the same record and nothing runs again
    def always(plan):
        calls.append(plan.scene.dt)
        raise BlowUpError(plan.scene.dt, 7, "boom")

    calls.clear()
    monkeypatch.setattr(settle_mod, "run", always)
    first = settle_point(sc, 0, tmp_path / "all", hold=2.0, segment=1.0)
    assert first["phase"] == settle_mod.HEATING
    h = first["summary"]
    assert h["settled"] is False and h["dt"] == ladder[-1]
    assert [r["dt"] for r in h["retried"]] == [sc.dt, *ladder]
    assert h["run_time_t0"] == pytest.approx(7 * ladder[-1]) and h["cap_t0"] == pytest.approx(5.0)
    assert "every rung" in h["reason"]
    assert settle_point(sc, 0, tmp_path / "all", hold=2.0, segment=1.0) == first
    assert calls == [sc.dt, *ladder]
    # the sweep's own worker function records it as a finished run with that verdict
    from md.jobs.sweep import execute_run

    rec = execute_run("settle", sc.to_dict(), 0, str(tmp_path / "sweep" / "seed0.json"),
                      {"hold": 2.0, "segment": 1.0})
    assert rec["status"] == "done" and rec["phase"] == settle_mod.HEATING, rec["message"]
    assert [r["dt"] for r in rec["summary"]["retried"]] == [sc.dt, *ladder]



def test_grid_table_and_compare_read_the_records(tmp_path):
    """The markdown grid names a settled point by its label, a cross by its seeds' labels and an
    unsettled seed with ~; compare counts a point only where both sweeps settled."""
    from md.jobs.diagrams import compare, grid_table
    from md.jobs.sweep_grid import make_record, result_path
    from powdershear import atomic_write_json

    def put(name, scene, seed, phase, settled):
        atomic_write_json(result_path(tmp_path / name, scene, seed),
                          make_record(scene, seed, "done", phase, {"settled": settled}, "", 1.0))

    le = {(round(math.log10(sc.shear_rate), 3), round(math.log10(sc.dissipation), 3), s): sc
          for gr in grids("le-0.305") for sc, s in gr.runs()}
    wa = {(round(math.log10(sc.shear_rate), 3), round(math.log10(sc.dissipation), 3), s): sc
          for gr in grids("walls-0.305") for sc, s in gr.runs()}
    for s in (0, 1):
        put("le-0.305", le[(-3, -2, s)], s, "plate", True)         # settled plate
        put("walls-0.305", wa[(-3, -2, s)], s, "plate", True)      # the same
        put("le-0.305", le[(0, 1, s)], s, "uniform", True)
        put("walls-0.305", wa[(0, 1, s)], s, "plate", True)        # differs
    put("le-0.305", le[(-1, 0, 0)], 0, "plate", True)              # a cross
    put("le-0.305", le[(-1, 0, 1)], 1, "cylinder", True)
    put("walls-0.305", wa[(-1, 0, 0)], 0, "plate", True)
    put("walls-0.305", wa[(-1, 0, 1)], 1, "unclear", False)        # unsettled: not comparable
    t = grid_table("le-0.305", tmp_path)
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in t.splitlines()
            if line.startswith("| -") or line.startswith("| 0")}
    assert rows["-3"][0].strip() == "**P**" and rows["0"][6].strip() == "**U**"
    assert rows["-1"][4].strip() == "x P/C"
    assert "3 of 50 points with records: 2 settled on one label, 1 crosses" in t
    assert "~?" in grid_table("walls-0.305", tmp_path)
    r = compare("le-0.305", "walls-0.305", tmp_path)
    assert r["same"] == 1 and r["not_comparable"] == 1 and len(r["differ"]) == 1
    assert r["differ"][0]["shear_rate"] == pytest.approx(1.0)


def test_a_point_that_heats_without_bound_is_its_own_verdict(tmp_path):
    """Every seed heating (the ladder exhausted) is drawn and tabled as no steady state (H), not
    as a phase and not as unsettled; one seed heating beside a settled pattern is a cross; two
    sweeps that both heat at a point agree there."""
    from md.jobs.diagrams import compare, diagram_points, grid_table, plot, records
    from md.jobs.settle import HEATING
    from md.jobs.sweep_grid import make_record, result_path
    from powdershear import atomic_write_json

    def put(name, scene, seed, phase, settled):
        atomic_write_json(result_path(tmp_path / name, scene, seed),
                          make_record(scene, seed, "done", phase, {"settled": settled}, "", 1.0))

    at = {name: {(round(math.log10(sc.shear_rate), 3), round(math.log10(sc.dissipation), 3), s): sc
                 for gr in grids(name) for sc, s in gr.runs()} for name in ("le-0.305", "walls-0.305")}
    for name in at:
        for s in (0, 1):
            put(name, at[name][(0, -2, s)], s, HEATING, False)
    put("le-0.305", at["le-0.305"][(0, -1, 0)], 0, HEATING, False)
    put("le-0.305", at["le-0.305"][(0, -1, 1)], 1, "uniform", True)
    pts = {(round(math.log10(p["shear_rate"]), 3), round(math.log10(p["dissipation"]), 3)): p
           for p in diagram_points(records("le-0.305", tmp_path))}
    assert pts[(0, -2)]["phase"] == HEATING
    assert pts[(0, -1)]["phase"] == "varies"
    t = grid_table("le-0.305", tmp_path)
    row0 = next(line for line in t.splitlines() if line.startswith("| 0 |")).split("|")[2:-1]
    assert row0[0].strip() == "H" and row0[2].strip() == "x H/U"
    assert "0 settled on one label, 1 crosses" in t and "1 without a steady state (H)" in t
    r = compare("le-0.305", "walls-0.305", tmp_path)
    assert r["same"] == 1 and r["differ"] == []
    assert len(plot("le-0.305", tmp_path, tmp_path / "d.png")) == 2
    assert (tmp_path / "d.png").read_bytes()[:4] == b"\x89PNG"
