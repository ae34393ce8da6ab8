"""md: sheared MD of cohesive dissipative Lennard-Jones particles (paper Sec. II) and its analysis.

Layers (docs/architecture.md), each importing only those above it:
``md.core`` (box, frames, pair laws, kernels, neighbour lists) -> ``md.formats`` (files) ->
``md.engine`` (the simulation, observers, checkpoints, the one run driver) ->
``md.analysis`` (compute classes) and ``md.physics`` (restitution, FCC trap) -> ``md.jobs``
(report, patterns, sweeps, phase diagrams, benchmarks) -> ``md.cli`` (the command line).
"""

from kramers import __version__
from md.scene import TABLE1, MDScene

__all__ = ["__version__", "MDScene", "TABLE1"]
