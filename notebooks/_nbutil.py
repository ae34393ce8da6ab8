"""Shared set-up of the notebooks (not a notebook itself).

* ``SMALL``: True unless ``POWDERSHEAR_FULL=1`` (small, quick runs by default; the tests run
  the notebooks small, docs/notebooks.md gives the full-size commands).
* ``OUT``: the folder for figures and result files, ``POWDERSHEAR_NB_OUT`` or notebooks/out/.
* :func:`savefig` writes a matplotlib figure as PNG atomically (powdershear.atomic_write_bytes).
  In Jupyter (``IN_KERNEL``) the figure stays open and appears inline below the cell (the
  inline backend shows it; under any other backend the saved PNG is displayed); run as a script
  the figures are drawn off-screen (Agg) and closed once saved. :func:`show_png` displays a PNG
  file that another function wrote (inline in Jupyter, nothing as a script).
* :func:`check` is the notebooks' assertion: it prints what was checked and raises
  ``AssertionError`` with the numbers when the check fails, so running a notebook is a test.
* :func:`record` collects the numbers a notebook measured; :func:`write_summary` writes them as
  ``<name>.json`` next to the figures.

The repository root is put on ``sys.path`` when the toolkit is not installed, so
``python notebooks/NN_x.py`` works from a plain checkout.
"""

from __future__ import annotations

import io
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
try:  # pragma: no cover - depends on how the toolkit is installed
    import kramers  # noqa: F401
except ImportError:  # pragma: no cover
    sys.path.insert(0, str(ROOT))

import matplotlib


def in_kernel() -> bool:
    """True when running inside a Jupyter (IPython) kernel."""
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    return shell is not None and getattr(shell, "kernel", None) is not None


IN_KERNEL = in_kernel()
if not IN_KERNEL:  # a script: figures go to files only
    matplotlib.use("Agg")

from powdershear import atomic_write_bytes, atomic_write_json, to_jsonable  # noqa: E402

SMALL = os.environ.get("POWDERSHEAR_FULL", "0") != "1"
OUT = Path(os.environ.get("POWDERSHEAR_NB_OUT", str(ROOT / "notebooks" / "out"))).resolve()
OUT.mkdir(parents=True, exist_ok=True)
#: progress bars only on a terminal and never under CI
PROGRESS = sys.stderr.isatty() and os.environ.get("CI", "") == ""

_RECORD: dict = {"size": "small" if SMALL else "full", "checks": []}


def show_png(path) -> None:
    """Display a PNG file inline when in Jupyter (nothing when run as a script)."""
    if IN_KERNEL:
        from IPython.display import Image, display

        display(Image(filename=str(path)))


def savefig(fig, name: str, dpi: int = 110) -> Path:
    """Write ``fig`` to OUT/name (PNG) atomically; returns the path.

    As a script the figure is closed. In Jupyter it stays open so that the inline backend shows
    it below the cell; under another backend (say ``MPLBACKEND=Agg``) the saved PNG is
    displayed instead and the figure closed, so each figure appears exactly once.
    """
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    path = atomic_write_bytes(OUT / name, buf.getvalue())
    print(f"[figure] {path}")
    if not IN_KERNEL:
        plt.close(fig)
    elif "inline" not in matplotlib.get_backend():
        show_png(path)
        plt.close(fig)
    return path


def check(condition: bool, what: str, **numbers) -> None:
    """Assert ``condition``; print ``what`` with ``numbers`` either way (and record them)."""
    text = ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}"
                     for k, v in numbers.items())
    ok = bool(condition)
    _RECORD["checks"].append({"check": what, "ok": ok, **to_jsonable(numbers)})
    print(f"[{'ok' if ok else 'FAILED'}] {what}" + (f": {text}" if text else ""))
    if not ok:
        raise AssertionError(f"{what}: {text}")


def record(**values) -> None:
    """Keep numbers for the summary file."""
    _RECORD.update(to_jsonable(values))


def write_summary(name: str) -> Path:
    """Write everything recorded (and the checks) to OUT/<name>.json."""
    path = atomic_write_json(OUT / f"{name}.json", _RECORD)
    print(f"[summary] {path}")
    return path
