"""Property-based check of the command-line contract, every subcommand of the three packages.

For generated values of every option (floats including huge, tiny, nan, inf; integers far out of
range; strings; paths that are files, folders, under a file, unwritable) and of the scene fields
(``--set``), the command must either succeed with finite results (exit 0, one strict JSON object)
or refuse with exit 2 and exactly one line on stderr, never a traceback or a numerical warning.

The mains run in this process (no interpreter start per example). Work is bounded by the
strategies: every size option draws either invalid values or tiny valid ones, physical values are
either moderate or far outside every range, and the commands whose smallest valid run is long
(the benches, ``md report``) always get at least one invalid value. Fixed example budgets,
``derandomize=True`` (the same examples in every run).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import itertools
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import kramers.__main__ as kramers_main
import langevin.__main__ as langevin_main
import md.__main__ as md_main
from kramers.scene import TracerScene
from langevin.spatial import SpatialTracerScene
from md.scene import MDScene

MAINS = {"kramers": kramers_main.main, "langevin": langevin_main.main, "md": md_main.main}
NUMERIC_WARNINGS = ("overflow", "invalid value", "divide by zero", "underflow")

# ---- value pools -------------------------------------------------------------------------------
SPECIAL_FLOATS = ["nan", "inf", "-inf", "1e308", "-1e308", "1e-308", "-1e-308", "5e-324", "0",
                  "-0.0", "1e20", "-1e20", "1.7976931348623157e308"]
BAD_INTS = ["-1", "-99999999999999999999", "99999999999999999999", "4294967296", "1e20", "1.5",
            "nan", "inf", "0x10", "1_000"]
STRINGS = ["", " ", "abc", "nan", "1,2", "=", "☃", "-", "1e", "..", "0,0"]


def floats():
    """Moderate values, values far outside every range, and the special ones."""
    return st.one_of(st.sampled_from(SPECIAL_FLOATS),
                     st.floats(-5, 5).map(repr),
                     st.floats(min_value=1e5, allow_infinity=False).map(repr),
                     st.floats(max_value=-1e5, allow_infinity=False).map(repr),
                     st.sampled_from(STRINGS))


def ints(small=(-2, 8)):
    """Tiny valid sizes or invalid ones (never a large valid size: the work stays bounded)."""
    return st.one_of(st.integers(*small).map(str), st.sampled_from(BAD_INTS),
                     st.sampled_from(STRINGS))


def choice(*good):
    return st.one_of(st.sampled_from(good), st.sampled_from(STRINGS))


# ---- files -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from md.analysis.synthetic import plate_frame
    from md.formats.writer import write_lammps_dump, write_xyz

    d = tmp_path_factory.mktemp("cli_props")
    frames = [plate_frame(L=12.0, n_l=0.8, n_g=0.05, h=3.0, seed=s, shear_rate=0.5)
              for s in range(2)]
    n = min(fr.N for fr in frames)  # one set of particles: the readers refuse a changing count
    frames = [dataclasses.replace(fr, positions=fr.positions[:n], velocities=fr.velocities[:n])
              for fr in frames]
    f = {"xyz": write_xyz(d / "plate.xyz", frames), "dump": write_lammps_dump(d / "plate.dump", frames)}
    rng = np.random.default_rng(0)
    for name in ("bin.xyz", "bin.dump", "bin.npz", "bin.toml"):
        (d / name).write_bytes(rng.bytes(3000))
    f.update(binxyz=d / "bin.xyz", bindump=d / "bin.dump", binnpz=d / "bin.npz", bintoml=d / "bin.toml")
    (d / "empty.toml").write_text("")
    (d / "file").write_text("x")
    (d / "folder.xyz").mkdir()
    (d / "folder.toml").mkdir()
    text = f["xyz"].read_text().splitlines()
    (d / "trunc.xyz").write_text("\n".join(text[:-3]) + "\n")
    f.update(empty=d / "empty.toml", file=d / "file", folderxyz=d / "folder.xyz",
             foldertoml=d / "folder.toml", trunc=d / "trunc.xyz", root=d)
    return f


_fresh = itertools.count()


def paths(files, kind):
    """Output folders/files (valid fresh ones and bad ones) or inputs (scene files, trajectories)."""
    root = files["root"]
    bad_out = [str(files["file"]), str(files["file"] / "sub"), "/proc/nope/x", "", str(files["foldertoml"])]
    if kind == "out":
        return st.one_of(st.sampled_from(bad_out[:4]),
                         st.builds(lambda: str(root / "out" / f"o{next(_fresh)}")))
    if kind == "png":
        return st.one_of(st.sampled_from(bad_out),
                         st.builds(lambda: str(root / "png" / f"p{next(_fresh)}.png")))
    if kind == "scene":
        return st.sampled_from([str(files[k]) for k in ("empty", "bintoml", "foldertoml", "file")]
                               + ["nope", "", str(root / "missing.toml")])
    if kind == "traj":
        return st.sampled_from([str(files[k]) for k in ("xyz", "dump", "binxyz", "bindump", "binnpz",
                                                        "folderxyz", "trunc", "file")]
                               + [str(root / "missing.xyz"), ""])
    raise AssertionError(kind)


def sets(scene_class):
    """--set KEY=VALUE with the scene's fields (values of every kind) and unknown keys."""
    keys = scene_class.field_names() + ["colour", "temperature", "kind", ""]
    return st.tuples(st.sampled_from(keys), st.one_of(floats(), ints(), st.sampled_from(
        ["true", "false", "lees-edwards", "walls"]))).map(lambda kv: f"{kv[0]}={kv[1]}")


# ---- one call --------------------------------------------------------------------------------
def call(pkg, argv):
    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err):
        warnings.simplefilter("always")
        try:
            rc = MAINS[pkg](argv)
        except SystemExit as e:  # argparse
            rc = e.code
    return rc, out.getvalue(), err.getvalue(), caught


def _finite(obj):
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite(v) for v in obj)
    if isinstance(obj, float):
        return math.isfinite(obj)
    return True


def _get(obj, path):
    for k in path.split("."):
        obj = obj[k]
    return obj


def check_contract(pkg, argv, required=()):
    rc, out, err, caught = call(pkg, argv)
    shown = f"{pkg} {' '.join(argv)}\nrc={rc}\nstderr:\n{err}"
    assert "Traceback" not in err, shown
    numeric = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)
               and any(s in str(w.message) for s in NUMERIC_WARNINGS)]
    assert not numeric, shown + f"\nnumerical warnings: {numeric}"
    assert rc in (0, 2), shown
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1, shown
        assert "error" in lines[0], shown
    else:
        res = json.loads(out)  # one strict JSON object (allow_nan=False when written)
        assert isinstance(res, dict), shown
        assert _finite(res), shown
        for path in required:
            v = _get(res, path)
            assert v is not None and all(x is not None for x in (v.values() if isinstance(v, dict) else [v])), \
                shown + f"\n{path} = {v}"
    return rc


def argv_strategy(base, options, always=None):
    """``base``, up to four of ``options`` (name -> strategy of the value; None: a flag) and the
    arguments ``always`` draws (a positional input, or an invalid value for the long commands)."""
    names = sorted(options)

    @st.composite
    def build(draw):
        argv = list(base)
        for n in draw(st.lists(st.sampled_from(names), max_size=4, unique=True)):
            argv += [n] if options[n] is None else [f"{n}={draw(options[n])}"]
        if always is not None:  # last: argparse keeps the last value of a repeated option
            argv += list(draw(always))
        return argv

    return build()


SETTINGS = dict(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])


def _cases(files):
    """(package, base argv, options, examples, required result keys, always-bad extras)."""
    out, png, scene, traj = (paths(files, k) for k in ("out", "png", "scene", "traj"))
    tracer, md_set = sets(TracerScene), sets(MDScene)
    bad_seed = st.sampled_from(["-1", "99999999999999999999", "abc", "4294967296"]).map(lambda v: ["--seed=" + v])
    return {
        "kramers scene": ("kramers", ["scene"], {"--scene": scene, "--set": tracer, "--write": png}, 40, ()),
        "kramers analytic": ("kramers", ["analytic", "--theta-points=5", "--marginal-points=11", "--rays=4"],
                             {"--g": floats(), "--a": floats(), "--psi": floats(), "--set": tracer,
                              "--theta-points": ints(), "--marginal-points": ints(), "--rays": ints(),
                              "--marginal-max": floats(), "--scene": scene, "--out": out},
                             30, ("summary_moments.quadrature",)),
        "kramers solve": ("kramers", ["solve", "--tol=1e-2", "--order=1"],
                          {"--g": floats(), "--nu": floats(), "--a": floats(), "--tol": floats(),
                           "--radius": floats(), "--order": ints((0, 2)), "--h-max": floats(),
                           "--formulation": choice("factored", "plain"), "--mesh": choice("graded", "uniform"),
                           "--out": out}, 25, ("mass", "moments"),
                          st.sampled_from(["--g=1e308", "--nu=-1", "--tol=0", "--order=9", "--a=nan",
                                           "--radius=inf", "--h-max=1e-9", "--out=/proc/nope/x"]).map(lambda v: [v])),
        "kramers bench": ("kramers", ["bench", "--quick"], {"--png": png, "--out": out}, 6, (),
                          st.sampled_from(["/proc/nope/x.png", str(files["file"] / "x.png")]).map(lambda v: ["--png=" + v])),
        "langevin run": ("langevin", ["run", "--tracers=64", "--steps=16", "--burn-in=4", "--bins=4"],
                         {"--g": floats(), "--nu": floats(), "--dt": floats(), "--tracers": ints((1, 64)),
                          "--steps": ints((0, 16)), "--burn-in": ints(), "--seed": ints(), "--bins": ints(),
                          "--q-max": floats(), "--scheme": choice("strang", "em", "lie"), "--set": tracer,
                          "--scene": scene, "--out": out}, 30, ("moments",)),
        "langevin spatial": ("langevin", ["spatial", "--tracers=32", "--steps=8"],
                             {"--dt": floats(), "--tracers": ints((1, 32)), "--steps": ints((0, 8)),
                              "--burn-in": ints(), "--seed": ints(), "--set": sets(SpatialTracerScene),
                              "--out": out}, 15, ()),
        "langevin scene": ("langevin", ["scene"], {"--scene": scene, "--set": tracer, "--write": png}, 20, ()),
        "langevin bench": ("langevin", ["bench", "--quick"], {"--png": png, "--seed": ints()}, 4, (), bad_seed),
        "md scene": ("md", ["scene"], {"--scene": scene, "--set": md_set, "--write": png}, 40, ()),
        "md run": ("md", ["run", "--N=125", "--steps=5", "--set=equilibration_time=0.05", "--thermo-every=5"],
                   {"--N": ints((50, 120)), "--steps": ints((0, 5)), "--dt": floats(), "--seed": ints(),
                    "--thermo-every": ints((0, 5)), "--trajectory-every": ints((0, 5)),
                    "--checkpoint-every": ints((0, 5)), "--set": md_set, "--scene": scene,
                    "--threads": ints((0, 2))},
                   15, ("energy_budget_residual",), out.map(lambda v: ["--out=" + v])),
        "md export-lammps": ("md", ["export-lammps", "--N=200"],
                             {"--seed": ints(), "--steps": ints(), "--thermo-every": ints(), "--dump-every": ints(),
                              "--skin": floats(), "--set": md_set, "--from": traj, "--scene": scene},
                             25, ("deck",), out.map(lambda v: ["--out=" + v])),
        # --no-slabs and --models first-order in the base: the contract is the command line's, the
        # per-slab and FEM fits (tens of seconds an example) are tested in test_md_analysis_cli
        "md analyze": ("md", ["analyze", "--no-slabs", "--models=first-order"],
                       {"--shear-rate": floats(), "--classify-every": ints(), "--skip": floats(),
                        "--orders": choice("2", "3", "4", "0", "5", "-1"), "--fit": None,
                        "--snapshot": png, "--out": out, "--drop-truncated": None}, 15, (),
                       traj.map(lambda v: [v])),
        "md restitution": ("md", ["restitution"], {"--zeta": floats(), "--speed": floats(), "--cutoff": floats(),
                                                   "--plot": png, "--out": out}, 20, ("e",)),
        "md fcc-energy": ("md", ["fcc-energy", "--face=100", "--density=0.9"], {"--density": floats(), "--cutoff": floats(),
                                                                "--target": floats(), "--out": out}, 10, ()),
        "md patterns": ("md", ["patterns", "table1-a", "--N=100", "--time=0.05", "--equilibration=0.01",
                               "--frames=1"],
                        {"--N": ints((50, 120)), "--time": floats(), "--equilibration": floats(),
                         "--frames": ints((0, 2)), "--seed": ints(), "--dt": floats(), "--skin": floats(),
                         "--hold": floats(), "--out": out},
                        6, (), st.sampled_from(["--time=1e308", "--N=1", "--frames=0", "--seed=-1", "--hold=nan",
                                                "nope", "--dir=/proc/nope/x", f"--dir={files['file']}"]).map(lambda v: [v])),
        "md sweep": ("md", ["sweep", "--N=125", "--steps=5", "--set=equilibration_time=0.05",
                            "--scheduler=synchronous", "--no-figure"],
                     {"--density": floats(), "--shear-rate": floats(), "--dissipation": floats(),
                      "--seeds": ints((0, 1)), "--first-seed": ints(), "--workers": ints(),
                      "--checkpoint-every": ints(), "--set": md_set, "--scheduler": choice("synchronous")},
                     6, (), out.map(lambda v: ["--out=" + v])),
        "md report": ("md", ["report", "--quick"], {"--seed": ints(), "--N": ints(), "--steps": ints(),
                                                    "--set": md_set, "--out": out}, 5, (), bad_seed),
        "md bench": ("md", ["bench", "--N=200", "--steps=5", "--sizes=200", "--size-steps=5", "--no-lammps"],
                     {"--N": ints(), "--steps": ints(), "--sizes": st.sampled_from(STRINGS + ["1e308", "-1"]),
                      "--skins": st.sampled_from(STRINGS + ["1e308", "nan"]), "--equilibration-time": floats()},
                     4, (), bad_seed),
    }


NEED_OUT = ("md run", "md export-lammps", "md sweep")
#: commands whose every generated example has an invalid value (their smallest valid run is long)
ALWAYS_INVALID = ("kramers solve", "kramers bench", "langevin bench", "md patterns", "md report", "md bench")

CASE_NAMES = ["kramers scene", "kramers analytic", "kramers solve", "kramers bench", "langevin run",
              "langevin spatial", "langevin scene", "langevin bench", "md scene", "md run",
              "md export-lammps", "md analyze", "md restitution", "md fcc-energy", "md patterns",
              "md sweep", "md report", "md bench"]


@pytest.mark.parametrize("name", CASE_NAMES)
def test_cli_contract_on_generated_inputs(name, files):
    case = _cases(files)[name]
    pkg, base, options, n, required = case[:5]
    bad = case[5] if len(case) > 5 else None

    @settings(max_examples=n, **SETTINGS)
    @given(argv_strategy(base, options, bad))
    def prop(argv):
        check_contract(pkg, [*argv, "--json"], required)

    prop()
    if name not in ALWAYS_INVALID:  # the base alone is valid: it must succeed
        first = [str(files["xyz"])] if name == "md analyze" else []
        outs = [f"--out={files['root'] / 'out' / f'base{next(_fresh)}'}"] if name in NEED_OUT else []
        assert check_contract(pkg, [*base, *first, *outs, "--json"], required) == 0


def test_cli_contract_without_generated_values(files):
    """The issue's own probes, run in-process (the hand-picked cases the generator may miss)."""
    out = files["root"] / "probes"
    for pkg, argv in [
        ("kramers", ["solve", "--a=1e308"]), ("kramers", ["solve", "--g=20", "--nu=0.01"]),
        ("kramers", ["analytic", "--g=1e308"]), ("kramers", ["analytic", "--marginal-max=1e20"]),
        ("langevin", ["run", "--g=1e308"]), ("langevin", ["run", "--nu=1e20"]),
        ("langevin", ["run", "--steps=99999999999999999999"]),
        ("md", ["analyze", str(files["xyz"]), "--shear-rate=nan"]),
        ("md", ["analyze", str(files["xyz"]), "--fit", "--orders", "5"]),
        ("md", ["export-lammps", "--seed=100000000000000000000", f"--out={out}"]),
        ("md", ["export-lammps", "--skin=1e308", f"--out={out}"]),
        ("md", ["run", f"--out={files['file']}"]), ("md", ["run", "--out=/proc/nope/x"]),
        ("md", ["run", "--set=init_temperature=1e308", f"--out={out}"]),
        ("md", ["scene", f"--scene={files['foldertoml']}"]), ("md", ["scene", f"--scene={files['empty']}"]),
        ("md", ["analyze", str(files["binxyz"])]), ("md", ["analyze", str(files["binnpz"])]),
    ]:
        rc, _, err, _ = call(pkg, [*argv, "--json"])
        assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (argv, err)
    rc, _, err, _ = call("md", ["run", "--set=init_temperature=1e308", f"--out={out}", "--json"])
    assert "init_temperature" in err
    rc, _, err, _ = call("md", ["analyze", str(files["trunc"]), "--json"])
    assert rc == 2 and "drop_truncated=True" not in err and "trunc.xyz" in err
    rc, _, err, _ = call("kramers", ["solve", "--g=20", "--nu=0.01", "--json"])
    assert "'mesh'" not in err
    assert not Path(files["file"] / "sub").exists()


def test_documented_default_scene_is_the_default():
    """`langevin run` and `kramers analytic` without --scene run the preset their --help names
    ('free': g = a = nu = 0), and a no-op --set does not switch to another scene."""
    for pkg, argv, key in [("langevin", ["run", "--tracers=64", "--steps=16", "--burn-in=4"], "params"),
                           ("kramers", ["analytic", "--theta-points=5", "--rays=4"], "parameters")]:
        rc, out, err, _ = call(pkg, [*argv, "--help"])
        assert "default: free" in " ".join(out.split())  # what --help says
        results = []
        for extra in ([], ["--set=mass=1"], ["--scene=free"]):
            rc, out, err, _ = call(pkg, [*argv, *extra, "--json"])
            assert rc == 0, err
            results.append(json.loads(out)[key])
        free = TracerScene.preset("free").dimensionless()
        for r in results:
            assert r["g"] == free.g == 0.0 and r["a"] == free.a == 0.0
