"""No lost or mixed runs (docs/reliability.md): OS errors on output and bad start-up variables
are one line with exit status 2 on every command, and under --json only the JSON object reaches
stdout, whatever native code writes to file descriptor 1."""

from __future__ import annotations

import errno
import json
import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from powdershear import Command, ParameterError, check_output_dir, check_output_file, cli_main
from powdershear.environment import THREADS_MAX, environment_error

# ---- start-up variables --------------------------------------------------------------------


@given(st.text(max_size=12))
@settings(max_examples=200, deadline=None)
def test_numba_num_threads_is_an_integer_in_range_or_refused(value):
    msg = environment_error({"NUMBA_NUM_THREADS": value})
    try:
        n = int(value.strip())
    except ValueError:
        n = None
    if value.strip() == "" or (n is not None and 1 <= n <= THREADS_MAX):
        assert msg is None
    else:
        assert msg is not None and "NUMBA_NUM_THREADS" in msg and repr(value) in msg
        assert "\n" not in msg


def test_threading_layer_is_checked():
    assert environment_error({"NUMBA_THREADING_LAYER": "omp"}) is None
    assert "NUMBA_THREADING_LAYER" in environment_error({"NUMBA_THREADING_LAYER": "bogus"})


@pytest.mark.parametrize("package,command", [("md", "run"), ("langevin", "run"),
                                             ("kramers", "solve")])
@pytest.mark.parametrize("value", ["0", "abc", "-3"])
def test_bad_numba_num_threads_is_one_line_and_exit_2(cli, tmp_path, package, command, value):
    r = cli(package, command, "--out", str(tmp_path / "o"), "--json", timeout=120,
            env={"NUMBA_NUM_THREADS": value})
    assert r.returncode == 2, r.stderr
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "NUMBA_NUM_THREADS" in lines[0] and repr(value) in lines[0]
    assert not (tmp_path / "o").exists()  # refused before any work


# ---- OS errors on output -------------------------------------------------------------------

def _command(run, **kw):
    return Command("go", "a test command", lambda p: None, run, **kw)


_ERRNOS = [errno.ENOSPC, errno.EFBIG, errno.ENAMETOOLONG, errno.EACCES, errno.EROFS, errno.EDQUOT,
           errno.EIO, errno.EPERM]


@given(st.sampled_from(_ERRNOS), st.booleans(), st.booleans())
@settings(max_examples=40, deadline=None)
def test_every_os_error_is_one_line_naming_the_path(tmp_path_factory, code, named, as_json):
    out = tmp_path_factory.mktemp("o")
    target = out / "trajectory.xyz"

    def run(args):
        if named:
            raise OSError(code, os.strerror(code), str(target))
        raise OSError(code, os.strerror(code))  # a write() on a full disk names no file

    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()) as o:
        rc = cli_main("tool", "", [_command(run)], ["go", "--out", str(out)]
                      + (["--json"] if as_json else []))
    assert rc == 2
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("tool go: error: cannot write ")
    assert str(target if named else out) in lines[0]
    assert errno.errorcode[code] in lines[0]
    assert o.getvalue() == ""


def test_result_json_on_a_full_disk_is_one_line(tmp_path, monkeypatch, capsys):
    import powdershear.cli as pcli

    def full(path, obj):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(pcli, "atomic_write_json", full)
    rc = cli_main("tool", "", [_command(lambda a: {"x": 1})], ["go", "--out", str(tmp_path)])
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == ""
    assert cap.err.count("\n") == 1 and "result.json" in cap.err and "ENOSPC" in cap.err


def test_atomic_write_names_the_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    from powdershear import atomic_write_bytes

    def fail(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", fail)
    (tmp_path / "r.json").write_text("old")
    with pytest.raises(OSError) as e:
        atomic_write_bytes(tmp_path / "r.json", b"new")
    assert e.value.filename == str(tmp_path / "r.json") and e.value.errno == errno.ENOSPC
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]
    assert (tmp_path / "r.json").read_text() == "old"  # the last complete file survives


@given(st.integers(256, 6000), st.booleans())
@settings(max_examples=25, deadline=None)
def test_too_long_paths_are_refused_not_raised(tmp_path_factory, n, nested):
    """A component beyond 255 bytes, or a whole path beyond PATH_MAX (4096) of short ones."""
    base = tmp_path_factory.mktemp("long")
    name = ("a/" * ((n + 4200) // 2)) if nested else "d" * n
    for check in (check_output_dir, check_output_file):
        with pytest.raises(ParameterError) as e:
            check(check.__name__, base / name)
        assert "\n" not in str(e.value) and len(str(e.value)) < 600
    assert list(base.iterdir()) == []  # nothing left behind


def test_kramers_solve_with_a_300_character_out_is_one_line(cli, tmp_path):
    r = cli("kramers", "solve", "--tol", "1e-4", "--out", str(tmp_path / ("x" * 300)), "--json",
            timeout=120)
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.strip().splitlines()) == 1 and "'out'" in r.stderr


# ---- stdout under --json -------------------------------------------------------------------

def test_native_output_to_fd_1_goes_to_stderr_under_json(capfd):
    def run(args):
        os.write(1, b"** On entry to DTRSV parameter number 6 had an illegal value\n")
        print("python noise")
        return {"x": 1.5}

    rc = cli_main("tool", "", [_command(run, saves=False)], ["go", "--json"])
    cap = capfd.readouterr()
    assert rc == 0
    assert json.loads(cap.out)["x"] == 1.5 and cap.out.count("\n") == 1
    assert "DTRSV" in cap.err and "python noise" in cap.err
    os.write(1, b"after\n")  # fd 1 is back where it was
    assert capfd.readouterr().out == "after\n"


def test_fd_1_is_restored_after_a_failure(capfd):
    def run(args):
        os.write(1, b"native\n")
        raise ParameterError("x", 1, "2")

    assert cli_main("tool", "", [_command(run, saves=False)], ["go", "--json"]) == 2
    cap = capfd.readouterr()
    assert cap.out == "" and "native" in cap.err
    os.write(1, b"back\n")
    assert capfd.readouterr().out == "back\n"


# ---- degenerate ensembles are not stationary -----------------------------------------------

@given(st.floats(-1e3, 1e3), st.floats(0.0, 1e6), st.floats(0.0, 1e6),
       st.floats(1e-4, 100.0))
@settings(max_examples=200, deadline=None)
def test_resolution_needs_a_standard_error_and_a_state_wider_than_a_kick(m, se, q2, dt):
    from langevin.ensemble import RELATIVE_STDERR_MAX, resolution

    r = resolution({"mean_abs_q": m, "mean_abs_q_stderr": se, "mean_q2": q2,
                    "mean_q2_stderr": se}, dt)
    ok = (m != 0 and q2 != 0 and se / abs(m) <= RELATIVE_STDERR_MAX
          and se / q2 <= RELATIVE_STDERR_MAX and q2 ** 0.5 >= dt)
    assert r["resolved"] == ok
    assert (r["reason"] == "") == ok


@given(st.sampled_from([1.0, 30.0, 1e3, 1e4]), st.sampled_from([0.0, 1.0, 1e4]),
       st.sampled_from([0.02, 0.1, 0.5, 3.0]))
@settings(max_examples=12, deadline=None)
def test_stationary_means_the_ensemble_resolved_the_state(nu, g, dt):
    import math

    from langevin.ensemble import integrate

    r = integrate({"g": g, "nu": nu}, tracers=500, steps=100, dt=dt, burn_in=100, warn=False)
    m = r.moments
    if r.stationary:
        assert math.sqrt(m["mean_q2"]) >= dt and m["mean_q2_stderr"] > 0
        assert r.resolution["resolved"]
    if m["mean_q2"] == 0 or math.sqrt(m["mean_q2"]) < dt:
        assert not r.stationary and r.resolution["reason"]


def test_langevin_run_at_nu_1e4_is_not_stationary(cli):
    for extra in (["--nu", "1e4"], ["--nu", "1e4", "--tracers", "100", "--steps", "100"]):
        r = cli("langevin", "run", *extra, "--json", timeout=120)
        assert r.returncode == 0, r.stderr
        d = json.loads(r.stdout)
        assert d["stationary"] is False and d["resolution"]["resolved"] is False
        assert "friction kick" in d["resolution"]["reason"]


# ---- borderline inputs ---------------------------------------------------------------------

@given(st.floats(1e-12, 0.03))
@settings(max_examples=8, deadline=None)
def test_a_skin_too_small_for_the_step_names_skin(skin):
    from md.core.errors import SkinTooSmallError
    from md.engine import Simulation
    from md.scene import MDScene

    sim = Simulation(MDScene(N=200, density=0.305, equilibration_time=0.2, steps=10, skin=skin), 0)
    with pytest.raises(SkinTooSmallError) as e:
        sim.equilibrate()
    assert e.value.name == "skin" and "parameter 'skin'" in str(e.value)
    assert "\n" not in str(e.value)


def test_md_run_with_skin_1e_9_is_refused_naming_skin(cli, tmp_path):
    r = cli("md", "run", "--N", "200", "--steps", "20", "--set", "equilibration_time=0.2",
            "--set", "skin=1e-9", "--out", str(tmp_path / "o"), "--json", timeout=300)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "parameter 'skin': got 1e-09" in lines[0]
    assert "parameter 'dt'" not in lines[0]


def _frame(n, step, L=10.0, seed=0):
    import numpy as np

    from md.core.frame import Frame

    rng = np.random.default_rng(seed + n)
    return Frame(rng.uniform(-L / 2, L / 2, (n, 3)), rng.normal(size=(n, 3)), L, step=step,
                 time=0.005 * step)


@given(st.lists(st.integers(1, 12), min_size=2, max_size=4), st.sampled_from(["dump", "xyz"]))
@settings(max_examples=30, deadline=None)
def test_a_trajectory_whose_atom_count_changes_is_refused(tmp_path_factory, counts, fmt):
    from md.formats.trajectory import read_trajectory
    from md.formats.writer import write_lammps_dump, write_xyz

    path = tmp_path_factory.mktemp("n") / f"t.{fmt}"
    frames = [_frame(n, 10 * i) for i, n in enumerate(counts)]
    (write_lammps_dump if fmt == "dump" else write_xyz)(path, frames)
    if len(set(counts)) == 1:
        assert [f.N for f in read_trajectory(path)] == counts
        return
    k = next(i for i, n in enumerate(counts) if n != counts[0])
    with pytest.raises(ParameterError) as e:
        read_trajectory(path)
    msg = str(e.value)
    assert "\n" not in msg and f"frame {k + 1} (step {10 * k}) has {counts[k]} atoms" in msg
    assert f"frame 1 has {counts[0]}" in msg


def test_md_analyze_of_a_dump_with_a_changing_atom_count_is_one_line(cli, tmp_path):
    from md.formats.writer import write_lammps_dump

    path = tmp_path / "t.dump"
    write_lammps_dump(path, [_frame(50, 0), _frame(49, 10)])
    r = cli("md", "analyze", str(path), "--json", timeout=300)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "frame 2 (step 10) has 49 atoms" in lines[0]
