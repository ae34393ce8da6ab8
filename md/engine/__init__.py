"""The MD engine layer: the simulation (:mod:`md.engine.simulation`), its observers,
checkpoints, initial shapes and the one run driver (:mod:`md.engine.driver`)."""

from md.engine.driver import simulate
from md.engine.simulation import WCA_CUTOFF, BlowUpError, Simulation
from md.engine.summary import block_average, summarize

__all__ = ["Simulation", "simulate", "summarize", "BlowUpError", "WCA_CUTOFF", "block_average"]
