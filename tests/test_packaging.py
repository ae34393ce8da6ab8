"""Packaging: the license, the citation file, one version source and --version on every command."""

import contextlib
import importlib
import io
import json
import re
import tomllib
from pathlib import Path

import pytest
import yaml

import kramers
import powdershear

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_license_is_bsd3_and_declared_as_spdx():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License")
    assert "Neither the name of the copyright holder" in text
    proj = PYPROJECT["project"]
    assert proj["license"] == "BSD-3-Clause" and proj["license-files"] == ["LICENSE"]
    # SPDX expressions in project.license need setuptools >= 77 (PEP 639)
    req = PYPROJECT["build-system"]["requires"]
    m = [re.fullmatch(r"setuptools>=(\d+)(\.\d+)*", r) for r in req]
    assert any(x and int(x.group(1)) >= 77 for x in m), req


def test_citation_names_the_paper_and_the_toolkit():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    assert cff["title"].startswith("powdershear") and cff["license"] == PYPROJECT["project"]["license"]
    paper = cff["preferred-citation"]
    assert paper["title"] == "Simulation of cohesive fine powders under a plane shear"
    assert [a["family-names"] for a in paper["authors"]] == ["Takada", "Saitoh", "Hayakawa"]
    assert "version" not in cff  # one version source: powdershear/version.py


def test_one_version_source():
    proj = PYPROJECT["project"]
    assert "version" not in proj and "version" in proj["dynamic"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "powdershear.version.__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+", kramers.__version__)
    import langevin
    import md
    from powdershear import result_metadata

    assert langevin.__version__ == md.__version__ == kramers.__version__ == powdershear.__version__
    assert result_metadata(None, 0, {})["toolkit_version"] == kramers.__version__


def _entry(target: str):
    mod, func = target.split(":")
    return getattr(importlib.import_module(mod), func)


@pytest.mark.parametrize("target", ["kramers.__main__:main", "langevin.__main__:main", "md.__main__:main",
                                    PYPROJECT["project"]["scripts"]["powdershear"]])
def test_version_flag(target):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as e:
        _entry(target)(["--version"])
    assert e.value.code == 0
    assert out.getvalue().split()[:2] == ["powdershear", kramers.__version__]


def test_version_flag_from_the_shell(cli):
    r = cli("md", "--version")
    assert r.returncode == 0 and r.stdout.startswith(f"powdershear {kramers.__version__}")


def test_the_console_script_dispatches_to_each_package(cli, capsys):
    from powdershear.__main__ import main

    assert PYPROJECT["project"]["scripts"] == {"powdershear": "powdershear.__main__:main"}
    r = cli("powdershear", "--help")
    assert r.returncode == 0 and all(p in r.stdout for p in ("kramers", "langevin", "md"))
    for pkg in ("kramers", "langevin", "md"):  # the package's own parser answers
        with pytest.raises(SystemExit) as e:
            main([pkg, "--help"])
        assert e.value.code == 0 and capsys.readouterr().out.startswith(f"usage: {pkg}")
    assert main(["md", "presets"]) == 0 and "interface" in capsys.readouterr().out
    r = cli("powdershear", "langevin", "run", "--tracers", "200", "--steps", "20", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["tracers"] == 200
    r = cli("powdershear", "fem")
    assert r.returncode == 2 and "invalid choice" in r.stderr
