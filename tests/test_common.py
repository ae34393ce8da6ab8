"""Scenes, validation, TOML round trip, atomic writes and the command-line conventions."""

import json
import math

import numpy as np
import pytest

from kramers.scene import TracerScene, kappa_from_temperature
from md.scene import TABLE1, MDScene
from powdershear import (
    ParameterError,
    atomic_write_json,
    atomic_write_text,
    check_int,
    check_real,
)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -1.0, "1.0", None, True])
def test_check_real_rejects(value):
    with pytest.raises(ParameterError) as e:
        check_real("kappa", value, 0.0, lo_open=True)
    msg = str(e.value)
    assert "kappa" in msg and repr(value) in msg and "\n" not in msg


def test_check_real_accepts_numpy_and_int():
    assert check_real("x", np.float32(2.5), 0) == 2.5
    assert check_real("x", 3, 0) == 3.0
    with pytest.raises(ParameterError):
        check_real("x", 0.0, 0.0, lo_open=True)


def test_check_int():
    assert check_int("N", 5.0, 1) == 5
    for bad in (5.5, True, "5", float("nan")):
        with pytest.raises(ParameterError):
            check_int("N", bad, 1)
    with pytest.raises(ParameterError):
        check_int("N", 0, 1)


@pytest.mark.parametrize("field,value", [
    ("density", float("nan")),      # NaN
    ("density", -0.1),              # negative
    ("density", 5.0),               # out of range
    ("shear_rate", "fast"),         # wrong type
    ("N", 10.5),                    # wrong type for an int
    ("boundary", "open"),           # not a choice
    ("dt", 0.0),                    # open bound
    ("impose_profile", 1),          # bool field given an int
])
def test_md_scene_validation(field, value):
    with pytest.raises(ParameterError) as e:
        MDScene().replace(**{field: value})
    assert field in str(e.value)


def test_unknown_key_and_preset():
    with pytest.raises(ParameterError, match="unknown key"):
        MDScene.from_dict({"densty": 0.3})
    with pytest.raises(ParameterError, match="preset"):
        MDScene.load("table1-z")
    with pytest.raises(ParameterError, match="kind"):
        MDScene.from_dict({"kind": "tracer"})


def test_box_too_small_is_refused():
    with pytest.raises(ParameterError, match="minimum-image"):
        MDScene(N=20, density=0.3)


@pytest.mark.parametrize("cls", [MDScene, TracerScene])
def test_toml_round_trip_all_presets(tmp_path, cls):
    for name in cls.PRESETS:
        s = cls.preset(name)
        p = s.save(tmp_path / f"{name}.toml")
        assert cls.from_toml(p) == s
        assert cls.load(str(p)) == s


def test_toml_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("density = [1,\n")
    with pytest.raises(ParameterError, match="TOML"):
        MDScene.from_toml(bad)
    with pytest.raises(ParameterError, match="preset name or an existing TOML"):
        MDScene.from_toml(tmp_path / "missing.toml")


def test_overrides_parse_by_kind():
    s = MDScene().with_overrides(["N=500", "impose_profile=false", "density=0.156"])
    assert s.N == 500 and s.impose_profile is False and s.density == 0.156
    with pytest.raises(ParameterError):
        MDScene().with_overrides(["N=five"])
    with pytest.raises(ParameterError):
        MDScene().with_overrides(["N"])


def test_table1_presets_match_paper():
    assert len(TABLE1) == 9
    for k, (n, g, z, _) in TABLE1.items():
        s = MDScene.preset(f"table1-{k}")
        assert (s.density, s.shear_rate, s.dissipation) == (n, g, z)
    d = MDScene.preset("interface")
    assert (d.density, d.shear_rate, d.dissipation) == (0.305, 10**-0.2, 10**0.2)


def test_tracer_alternative_inputs():
    t = TracerScene.from_dict({"temperature": 2.0, "diffusion": 5.2})
    assert math.isclose(t.kappa, kappa_from_temperature(2.0))
    assert math.isclose(t.temperature, 2.0)
    f = TracerScene.from_dict({"friction_force": 6.76, "diffusion": 5.2})
    assert math.isclose(f.kappa, 1.3)
    with pytest.raises(ParameterError):
        TracerScene.from_dict({"temperature": 2.0, "kappa": 1.0})
    with pytest.raises(ParameterError):
        TracerScene.from_dict({"temperature": -2.0})


def test_dimensionless_reduction():
    s = TracerScene.preset("interface-tracer")
    p = s.dimensionless()
    k, D = s.kappa, s.diffusion
    assert math.isclose(p.g, s.shear_rate / (D * k * k))
    assert math.isclose(p.a, s.eps * s.gradient / k**4)
    assert p.nu == 0 and p.model == "full 2D"
    assert TracerScene().dimensionless().model.startswith("closed-form")


def test_atomic_write_leaves_no_temporary(tmp_path):
    atomic_write_text(tmp_path / "a.txt", "x")
    atomic_write_json(tmp_path / "sub" / "b.json", {"v": np.float64(1.5), "n": float("nan")})
    assert json.loads((tmp_path / "sub" / "b.json").read_text()) == {"v": 1.5, "n": None}
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["a.txt", "b.json"]


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    p = tmp_path / "r.json"
    atomic_write_json(p, {"ok": 1})

    class Boom:
        pass

    with pytest.raises(TypeError):
        atomic_write_json(p, {"bad": Boom()})
    assert json.loads(p.read_text()) == {"ok": 1}
    assert [q.name for q in tmp_path.iterdir()] == ["r.json"]


@pytest.mark.parametrize("pkg", ["kramers", "langevin", "md"])
def test_help_works(cli, pkg):
    r = cli(pkg, "--help")
    assert r.returncode == 0 and "usage" in r.stdout


@pytest.mark.parametrize("args,name", [
    (("md", "scene", "--set", "density=nan"), "density"),
    (("md", "scene", "--scene", "nope"), "scene"),
    (("md", "scene", "--set", "colour=red"), "colour"),
    (("kramers", "scene", "--set", "kappa=-1"), "kappa"),
])
def test_bad_input_exits_2_with_one_line(cli, args, name):
    r = cli(*args)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and name in lines[0] and "Traceback" not in r.stderr


def test_json_output_is_one_object(cli, tmp_path):
    r = cli("md", "scene", "--scene", "table1-c", "--set", "N=1000", "--json")
    assert r.returncode == 0
    obj = json.loads(r.stdout)
    assert obj["meta"]["scene"]["N"] == 1000 and obj["meta"]["toolkit_version"]
    toml = tmp_path / "s.toml"
    toml.write_text(obj["toml"])
    assert MDScene.from_toml(toml) == MDScene.preset("table1-c").replace(N=1000)
