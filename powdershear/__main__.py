"""The toolkit's one console script, ``powdershear PACKAGE COMMAND ...`` (also
``python -m powdershear``): ``powdershear kramers solve ...`` is ``python -m kramers solve ...``,
and likewise for ``langevin`` and ``md``.

This module sits above the three packages (the rest of powdershear sits below them): it imports
only the package asked for, when asked, so that one package's start-up does not pay for the
others'.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from powdershear.version import toolkit_version

__all__ = ["main", "PACKAGES"]


def _kramers(argv: list[str]) -> int:
    from kramers.__main__ import main as run

    return run(argv)


def _langevin(argv: list[str]) -> int:
    from langevin.__main__ import main as run

    return run(argv)


def _md(argv: list[str]) -> int:
    from md.cli import main as run

    return run(argv)


#: package -> (what it does, its command line)
PACKAGES = {
    "kramers": ("Kramers/Fokker-Planck solvers: closed form and FEM", _kramers),
    "langevin": ("tracer Langevin ensembles with Coulomb friction and shear", _langevin),
    "md": ("sheared MD of cohesive dissipative Lennard-Jones particles, and its analysis", _md),
}


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch ``argv`` (default: the process's arguments) to the command line of the package it
    names; returns that command's exit status (2 for an unknown package).

    Parameters
    ----------
    argv : sequence of str, optional
        ``[PACKAGE, COMMAND, ...]``; ``--help`` and ``--version`` are answered here.

    Returns
    -------
    int
        The exit status.
    """
    parser = argparse.ArgumentParser(
        prog="powdershear", description="Kinetic theory of cohesive fine powders under plane "
        "shear. One command line per package; 'powdershear PACKAGE --help' lists its commands.",
        epilog="packages: " + "; ".join(f"{k}: {v[0]}" for k, v in PACKAGES.items()))
    parser.add_argument("--version", action="version", version=f"powdershear {toolkit_version()}",
                        help="print the toolkit's version and exit")
    parser.add_argument("package", choices=list(PACKAGES), help="the package whose command to run")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="its command and options")
    ns = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    return PACKAGES[ns.package][1](ns.args)


if __name__ == "__main__":
    sys.exit(main())
