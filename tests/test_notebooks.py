"""Each notebook (jupytext percent script in notebooks/) runs at its small size, through a real
Jupyter kernel, and as a plain script.

A notebook is a check: it asserts its own sanity numbers (exact limits, agreement between
methods within standard errors) and fails otherwise. Here each one is converted with jupytext
and executed cell by cell by nbclient in an ipykernel kernel, with ``POWDERSHEAR_NB_OUT`` set
to a temporary folder and ``CI=true``; the test asserts that no cell failed, that every figure
appears inline (one ``image/png`` output per ``[figure]`` line the notebook prints), that every
expected figure was also written as a non-empty PNG, and that the notebook's summary file
records only passed checks. One notebook also runs as a script (``python notebooks/NN.py``,
off-screen), which must write the same files.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

NOTEBOOKS = {
    "01_restitution": ["fig1_restitution.png", "restitution_speed.png"],
    "02_patterns": ["02_classifier_synthetic.png", "02_patterns_md.png"] + [f"patterns/table1-{k}.png" for k in "abcdefghi"],
    "03_phase_diagram": ["03_phase_diagram.png"],
    "04_interface": ["04_profiles.png", "04_vdf_interface.png", "04_moments.png", "04_parameters.png",
                     "04_prob.png"],
    "05_theory_beyond_perturbation": ["05_moments_nu1.png", "05_moments_nu0.png", "05_relative_error.png",
                                      "05_radius_dependence.png", "05_langevin_stationarity.png"],
}


def run_notebook(name: str, out: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("POWDERSHEAR_FULL", None)
    env.pop("MPLBACKEND", None)  # the notebook helper chooses Agg itself outside a kernel
    env.update(POWDERSHEAR_NB_OUT=str(out), CI="true",
               PYTHONPATH=str(ROOT) + os.pathsep + env.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, str(ROOT / "notebooks" / f"{name}.py")],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env,
                          stdin=subprocess.DEVNULL)


def check_outputs(name: str, out: Path) -> None:
    for png in NOTEBOOKS[name]:
        p = out / png
        assert p.is_file(), f"{name} did not write {png}; wrote {sorted(x.name for x in out.iterdir())}"
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 2000, f"{png} is not a real PNG"
    summary = json.loads((out / f"{name}.json").read_text())
    assert summary["size"] == "small"
    assert summary["checks"], "the notebook checked nothing"
    assert all(c["ok"] for c in summary["checks"])


def run_in_kernel(name: str, out: Path, monkeypatch, timeout: float = 900):
    """Execute the notebook with nbclient in an ipykernel kernel; returns the executed notebook."""
    import jupytext
    import nbclient

    monkeypatch.delenv("POWDERSHEAR_FULL", raising=False)
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's own (inline) backend
    monkeypatch.setenv("POWDERSHEAR_NB_OUT", str(out))
    monkeypatch.setenv("CI", "true")
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # the kernelspec starts "python": this interpreter's
    monkeypatch.setenv("PATH", str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    nbk = jupytext.read(ROOT / "notebooks" / f"{name}.py")
    client = nbclient.NotebookClient(nbk, timeout=timeout, kernel_name="python3",
                                     resources={"metadata": {"path": str(ROOT / "notebooks")}})
    client.execute()
    return nbk


def outputs(nbk, kind: str) -> list:
    return [o for c in nbk.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if o.get("output_type") == kind]


@pytest.mark.notebook
@pytest.mark.parametrize("name", sorted(NOTEBOOKS))
def test_notebook_runs_in_a_kernel(name, tmp_path, monkeypatch):
    nbk = run_in_kernel(name, tmp_path, monkeypatch)
    assert not outputs(nbk, "error")
    text = "".join(o.get("text", "") for o in outputs(nbk, "stream"))
    assert "[FAILED]" not in text and "[ok]" in text
    shown = [o for o in outputs(nbk, "display_data") + outputs(nbk, "execute_result")
             if "image/png" in o.get("data", {})]
    printed = text.count("[figure] ")
    assert printed >= 1 and len(shown) == printed, (
        f"{name}: {len(shown)} inline images for {printed} figures")
    for o in shown:
        import base64

        assert base64.b64decode(o["data"]["image/png"]).startswith(PNG_MAGIC)
    check_outputs(name, tmp_path)


@pytest.mark.notebook
def test_notebook_runs_as_a_script(tmp_path):
    """As a plain script (off-screen, Agg) a notebook writes its figures and summary."""
    name = "01_restitution"
    r = run_notebook(name, tmp_path)
    assert r.returncode == 0, f"{name} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    assert "[FAILED]" not in r.stdout
    check_outputs(name, tmp_path)


def test_notebooks_are_jupytext_percent_scripts():
    """Every notebook opens as a notebook (jupytext) and has the size switch at the top."""
    import jupytext

    for name in NOTEBOOKS:
        path = ROOT / "notebooks" / f"{name}.py"
        nbk = jupytext.read(path)
        kinds = {c.cell_type for c in nbk.cells}
        assert {"markdown", "code"} <= kinds, name
        src = path.read_text()
        assert "_nbutil" in src and "SMALL" in src, name
    helper = (ROOT / "notebooks" / "_nbutil.py").read_text()
    assert 'os.environ.get("POWDERSHEAR_FULL", "0") != "1"' in helper


def test_notebook_failure_is_reported(tmp_path):
    """The notebooks' check() makes a failing sanity number a non-zero exit (a check can fail)."""
    script = tmp_path / "failing.py"
    nbdir = str(ROOT / "notebooks")
    script.write_text(f"import sys\nsys.path.insert(0, {nbdir!r})\nimport _nbutil as nb\n"
                      "nb.check(1 + 1 == 3, 'arithmetic', value=2.0)\n")
    env = dict(os.environ, POWDERSHEAR_NB_OUT=str(tmp_path), CI="true",
               PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode != 0 and "arithmetic" in r.stderr and "[FAILED]" in r.stdout
