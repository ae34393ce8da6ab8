"""The module names md had before its modules moved into layer folders, as aliases.

``import md.io`` (or ``from md.io import write_xyz``) still works and gives the very module
``md.formats.io``: the finder below answers for the old names by importing the new module, so
old and new names are one module object (monkeypatching either patches both). New code uses the
new names; the layer test (tests/test_layers.py) reads them through this table.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys

#: old module name -> the module it now is
MOVED = {
    "md.box": "md.core.box", "md.frame": "md.core.frame", "md.pair": "md.core.pair",
    "md.errors": "md.core.errors", "md._kernels": "md.core._kernels", "md.neighbors": "md.core.neighbors",
    "md.observers": "md.engine.observers", "md.checkpoint": "md.engine.checkpoint",
    "md.driver": "md.engine.driver", "md.initial": "md.engine.initial",
    "md.io": "md.formats.io", "md.lammps": "md.formats.lammps",
    "md.restitution": "md.physics.restitution", "md.fcc": "md.physics.fcc",
    "md.analysis.patterns": "md.jobs.patterns", "md.report": "md.jobs.report", "md.sweep": "md.jobs.sweep",
    "md.phase_diagram": "md.jobs.phase_diagram", "md.bench": "md.jobs.bench",
    "md._bench_classifier": "md.jobs._bench_classifier",
    "md._cli_run": "md.cli.run", "md._cli_io": "md.cli.io", "md._cli_analysis": "md.cli.analysis",
    "md._cli_report": "md.cli.report", "md._cli_sweep": "md.cli.sweep",
}


class _AliasFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        if fullname in MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module):  # the module is the new one, already executed
        pass


def install() -> None:
    if not any(isinstance(f, _AliasFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _AliasFinder())
