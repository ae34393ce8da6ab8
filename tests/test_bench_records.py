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
