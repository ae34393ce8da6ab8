"""``python -m md analyze`` on our trajectories and LAMMPS dumps, bad files, snapshots, and the
Table I driver (slow)."""

import dataclasses
import json

import numpy as np
import pytest

from md.analysis.synthetic import pattern_frame, plate_frame
from md.formats.writer import write_lammps_dump, write_xyz


@pytest.fixture(scope="module")
def plate_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("plate")
    frames = [plate_frame(L=16.0, z0=0.4 * s, delta=3.0, seed=s, shear_rate=0.5, h=4.0, w=1.2)
              for s in range(4)]
    n = min(f.N for f in frames)  # one set of particles: the readers refuse a changing count
    frames = [dataclasses.replace(f, positions=f.positions[:n], velocities=f.velocities[:n])
              for f in frames]
    return write_xyz(d / "plate.xyz", frames), write_lammps_dump(d / "plate.dump", frames), frames


def test_analyze_xyz_and_dump_agree(cli, plate_files, tmp_path):
    xyz, dump, frames = plate_files
    r = cli("md", "analyze", str(xyz), "--json", "--snapshot", str(tmp_path / "s.png"),
            "--models", "first-order", "--no-slabs")
    assert r.returncode == 0, r.stderr
    a = json.loads(r.stdout)
    assert a["phase"] == "plate+gas" and a["frames"] == 4
    assert (tmp_path / "s.png").stat().st_size > 1000
    itf = a["interface"]
    # the last frame's plate is centred at z0 = 1.2 with half-thickness 4
    pos = sorted(itf["positions_last_frame"])
    assert abs(pos[0] - (1.2 - 4.0)) < 0.5 and abs(pos[1] - (1.2 + 4.0)) < 0.5
    assert a["eps"] > 0 and a["eps_err"] > 0
    for k in ("kappa", "kappa_err", "D", "epsA", "psi", "A", "chi2_dof"):
        assert k in a["fit"]
    r = cli("md", "analyze", str(dump), "--shear-rate", "0.5", "--json", "--models", "first-order",
            "--no-slabs")
    assert r.returncode == 0, r.stderr
    b = json.loads(r.stdout)
    assert b["phase"] == a["phase"] and abs(b["eps"] - a["eps"]) < 1e-6


def test_analyze_pattern_without_interface(cli, tmp_path):
    p = write_xyz(tmp_path / "drop.xyz", pattern_frame("droplet", L=16.0, fraction=0.2, seed=2))
    r = cli("md", "analyze", str(p), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["phase"] == "droplet" and d["fit"] is None and d["interface"] is None


def test_analyze_bad_files(cli, plate_files, tmp_path):
    _, dump, _ = plate_files
    lines = dump.read_text().splitlines()
    bad = tmp_path / "bad.dump"
    lines[12] = "1 1 0.0 zero 0.0 0 0 0"
    bad.write_text("\n".join(lines) + "\n")
    r = cli("md", "analyze", str(bad), "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "bad.dump:" in r.stderr
    trunc = tmp_path / "trunc.dump"
    trunc.write_text("\n".join(dump.read_text().splitlines()[:-5]) + "\n")
    r = cli("md", "analyze", str(trunc), "--json")
    assert r.returncode == 2 and "trunc" in r.stderr and "Traceback" not in r.stderr
    r = cli("md", "analyze", str(tmp_path / "missing.xyz"), "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_render_snapshot(tmp_path):
    from md.analysis.render import snapshot

    p = snapshot(pattern_frame("cylinder", L=12.0, seed=1), tmp_path / "c.png")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_table1_interface_point_small(tmp_path):
    # a short run of the interface point (Table I (d)) with the engine; the label is recorded
    # (not asserted: a short, small run need not have reached the paper's steady state)
    from md.jobs.patterns import run_pattern

    r = run_pattern("table1-d", N=600, time_units=5.0, frames=2, equilibration_time=2.0, out=tmp_path)
    assert r["phase"] in ("uniform", "droplet+gas", "cylinder+gas", "plate+gas", "droplet", "cylinder",
                          "plate", "inverse-cylinder", "inverse-droplet", "unclear")
    assert (tmp_path / "table1-d.png").exists() and np.isfinite(r["wall_seconds"])
    # the record names its files relative to its own folder, so it can be moved with them
    rec = json.loads((tmp_path / "table1-d.json").read_text())
    for key in ("snapshot", "trajectory", "checkpoint"):
        assert rec[key] == r[key] and "/" not in rec[key] and (tmp_path / rec[key]).exists()


def test_run_pattern_resume_extends_bit_for_bit(tmp_path):
    # a run stopped after half its segments and resumed from its checkpoint ends in the same
    # state, with the same per-frame log, as the uninterrupted run; a kill between the log and
    # the checkpoint (log one segment ahead) is repaired on resume
    from md.formats.xyz import read_xyz
    from md.jobs.patterns import run_pattern

    kw = dict(N=400, seed=3, equilibration_time=0.5)
    whole = run_pattern("table1-a", time_units=2.0, frames=4, out=tmp_path / "whole", **kw)
    run_pattern("table1-a", time_units=1.0, frames=2, out=tmp_path / "part", **kw)
    part = tmp_path / "part"
    # simulate a kill after the log of a third segment was written but before its checkpoint
    saved = json.loads((part / "table1-a.partial.json").read_text())
    for k in saved["log"]:
        saved["log"][k].append(saved["log"][k][-1])
    saved["log"]["step"][-1] += 100
    (part / "table1-a.partial.json").write_text(json.dumps(saved))
    write_xyz(part / "table1-a.xyz", read_xyz(part / "table1-a.xyz")[-1], append=True)
    resumed = run_pattern("table1-a", time_units=2.0, frames=4, out=part, **kw)
    assert resumed["resumed_from_step"] == 200 and whole["resumed_from_step"] is None
    assert whole["start"] == resumed["start"] == "boundary-driven"
    assert resumed["times"] == whole["times"] and resumed["labels"] == whole["labels"]
    a = read_xyz(tmp_path / "whole" / "table1-a.xyz")
    b = read_xyz(part / "table1-a.xyz")
    assert len(a) == len(b) == 4
    ia, ib = np.argsort(a[-1].ids), np.argsort(b[-1].ids)
    assert np.array_equal(a[-1].positions[ia], b[-1].positions[ib])
    assert np.array_equal(a[-1].velocities[ia], b[-1].velocities[ib])
    from md.jobs.patterns import montage_from_runs
    from powdershear import ParameterError

    with pytest.raises(ParameterError, match="time_units"):  # the checkpoint is already past 1 t0
        run_pattern("table1-a", time_units=1.0, frames=2, out=part, **kw)
    png = montage_from_runs(part)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a different seed does not pick up the checkpoint, and says so
    with pytest.warns(RuntimeWarning, match="holds seed 3, the plan 4"):
        other = run_pattern("table1-a", time_units=1.0, frames=2, out=part, **{**kw, "seed": 4})
    assert other["resumed_from_step"] is None and len(other["times"]) == 2


def test_patterns_cli_records_a_blow_up_and_goes_on(tmp_path, monkeypatch, capsys):
    # one unstable point is recorded with its message; the other points still run
    import md.jobs.patterns as pat
    from md.__main__ import main
    from md.engine import BlowUpError

    real = pat.run_pattern

    def fake(preset, **kw):
        if preset == "table1-b":
            raise BlowUpError(0.005, 17, "a particle moved 0.2 sigma in one step", None)
        return real(preset, **kw)

    monkeypatch.setattr(pat, "run_pattern", fake)
    rc = main(["patterns", "table1-b", "table1-a", "--N", "400", "--time", "0.5", "--frames", "1",
               "--equilibration", "0.2", "--dir", str(tmp_path), "--json"])
    out = capsys.readouterr()
    res = json.loads(out.out)
    # the finished point is printed; the exit status (2) and one stderr line say one failed
    assert rc == 2 and [r["preset"] for r in res["runs"]] == ["table1-a"]
    assert "1 of 2 points failed; first: table1-b" in out.err
    assert res["failed"][0]["preset"] == "table1-b" and res["failed"][0]["step"] == 17
    assert "0.2 sigma" in res["failed"][0]["error"] and (tmp_path / "patterns.png").exists()


def test_label_history_and_stable_since():
    from md.jobs.patterns import label_history, stable_since

    t = [10, 20, 30, 40, 50]
    lab = ["uniform", "unclear", "plate", "plate", "plate"]
    h = label_history(t, lab)
    assert [(x["label"], x["from_t0"], x["to_t0"], x["frames"]) for x in h] == [
        ("uniform", 10, 10, 1), ("unclear", 20, 20, 1), ("plate", 30, 50, 3)]
    assert stable_since(t, lab) == 30 and stable_since(t, ["a"] * 5) == 10
    assert stable_since([], []) is None and label_history([], []) == []


@pytest.mark.parametrize("pattern", ["droplet+gas", "inverse-droplet"])
def test_minority_center_finds_the_droplet_and_the_hole(pattern, tmp_path):
    # the snapshot views are centred on the cluster (dilute box) or the vacancy (dense box);
    # a droplet or bubble placed across the periodic corner is found within two grid cells
    from md.analysis.render import minority_center, montage

    L = 16.0
    c0 = np.array([7.0, -6.5, 7.5])
    f = pattern_frame(pattern, L=L, fraction=0.15, center=tuple(c0), seed=2)
    d = minority_center(f) - c0
    d -= L * np.round(d / L)
    assert np.all(np.abs(d) < 2 * 1.6), d
    png = montage([f, f], ["a", "b"], tmp_path / "m.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_hold_stops_on_a_held_label_but_never_on_unclear(monkeypatch):
    """``hold``: the run stops after the first segment at which a label has held ``hold`` t0;
    ``unclear`` is no steady pattern and never stops it (scripted labels, tiny MD)."""
    import md.analysis.phases as phases
    import md.jobs.patterns as patterns
    from md.jobs.patterns import run_pattern

    real = phases.classify
    for script, stop_at in ((["unclear", "plate", "plate", "plate", "plate", "plate"], 4),
                            (["plate", "unclear", "unclear", "unclear", "unclear", "unclear"], None)):
        calls = iter(script)

        def fake(frame, variants=True, _calls=calls):
            r = real(frame, variants=variants)
            if variants:  # the final, five-variant call keeps the label of the last segment
                return r
            return dataclasses.replace(r, label=next(_calls))

        monkeypatch.setattr(patterns, "classify", fake)  # the name run_pattern calls
        kw = dict(N=300, seed=1, equilibration_time=0.1, dt=0.004)
        r = run_pattern("table1-a", time_units=6 * 0.04, frames=6, hold=2 * 0.04 - 1e-12, **kw)
        if stop_at is None:
            assert not r["stopped_early"] and len(r["labels"]) == 6
        else:  # plate from segment 2 (t = 0.08) has held 0.08 at segment 4 (t = 0.16)
            assert r["stopped_early"] and len(r["labels"]) == stop_at


def test_survey_over_seeds_reclassifies_the_last_frames(tmp_path, capsys):
    # `md survey` reads each seed's checkpoint, classifies it again and counts the patterns
    from md.__main__ import main
    from md.jobs.patterns import run_pattern

    for seed in (3, 4):
        run_pattern("interface", N=400, time_units=0.5, seed=seed, frames=1, equilibration_time=0.2,
                    out=tmp_path / f"s{seed}")
    rc = main(["survey", "interface", str(tmp_path / "s3"), str(tmp_path / "s4"), str(tmp_path / "none"),
               "--png", str(tmp_path / "seeds.png"), "--json"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["seeds"] == 2 and [r["seed"] for r in res["rows"]] == [3, 4]
    assert sum(res["labels"].values()) == 2 and sum(res["patterns"].values()) == 2
    assert sum(res["leanings"].values()) == 2
    for r in res["rows"]:
        rec = json.loads((tmp_path / f"s{r['seed']}" / "interface.json").read_text())
        assert r["label"] == rec["phase"]  # the same last frame, classified the same way
        o = r["orientation"]
        assert r["pattern"] == (r["label"] if o["kind"] is None else f"{r['label']} ({o['kind']} {o['axis']})")
        assert set(r["modes"]) == set("xyz") and r["leaning"] in res["leanings"]
    assert (tmp_path / "seeds.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["survey", "interface", str(tmp_path / "none")]) == 2  # no finished run: one line
    # a record that does not belong to its checkpoint (a run that went on after it) is left out
    jf = tmp_path / "s4" / "interface.json"
    rec = json.loads(jf.read_text())
    jf.write_text(json.dumps(dict(rec, run_time_t0=rec["run_time_t0"] - 0.25)))
    with pytest.warns(RuntimeWarning, match="the record is at t = 0.25 t0, the checkpoint at t = 0.5"):
        rc = main(["survey", "interface", str(tmp_path / "s3"), str(tmp_path / "s4"), "--json"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["seeds"] == 1 and [r["seed"] for r in res["rows"]] == [3]
