"""The benches print beside a committed record: the records load and the comparison names each row."""

import json

from langevin import bench as lbench


def test_langevin_record_round_trip_and_compare(tmp_path):
    base = lbench.load_record(lbench.RECORD)
    assert base is not None and base["kind"] == "langevin bench"
    res = {k: base[k] for k in ("speed_tracer_steps_per_s", "normal_pair_ns", "rows", "verification",
                                "target_relative_error", "seconds", "quick")}
    p = lbench.write_record(tmp_path / "r.json", res)
    again = json.loads(p.read_text())
    assert again["rows"] == base["rows"] and again["kind"] == "langevin bench"
    text = lbench.compare(res, base)
    for k in base["speed_tracer_steps_per_s"]:
        assert k in text
    assert text.count(" 1.00\n") + text.rstrip().endswith("1.00") >= 1  # identical speeds: ratio 1
    assert lbench.load_record(tmp_path / "missing.json") is None


def test_md_record_compare_names_each_row():
    from md.jobs import bench as mbench

    base = mbench.load_record(mbench.RECORD)
    assert base is not None and base["states"], "the committed md bench record is missing"
    text = mbench.compare(base, base)
    for state, st in base["states"].items():
        assert state in text
        for rule in st["ours"]:
            assert f"ours/{rule}" in text
    # the same record on both sides: every speed ratio is 1.00x
    ratios = [w for line in text.splitlines() for w in line.split() if w.endswith("x")]
    assert ratios and set(ratios) == {"1.00x"}
    # a record with a row the baseline lacks says so instead of inventing a ratio
    other = json.loads(json.dumps(base))
    first = next(iter(other["states"].values()))
    first["ours"]["new-rule"] = dict(next(iter(first["ours"].values())))
    assert "ours/new-rule" in mbench.compare(other, base)
    assert mbench.load_record(mbench.RECORD.with_name("missing.json")) is None


def test_md_record_names_no_machine_paths():
    from pathlib import Path

    from md.jobs import bench as mbench

    base = mbench.load_record(mbench.RECORD)
    for key in ("plot", "baseline"):
        assert not Path(base[key]).is_absolute(), (key, base[key])
    assert mbench._tree_relative(mbench.RECORD) == "docs/benchmarks/md.json"
