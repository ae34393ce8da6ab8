"""Analysis of sheared MD (paper Sec. III): profiles, slab VDFs, rotated moments, interfaces,
the tracer-model fit and the classification of the nine steady patterns.

Compute classes follow freud: parameters in the constructor, ``compute(system, reset=False)``
returns self and accumulates, results are read-only properties that raise
:class:`NotComputedError` until computed. A system is a :class:`md.core.frame.Frame` (or anything
with ``.frame()``); the VDF classes also take Langevin samples (arrays of momenta).
"""

from md.analysis._common import NotComputedError
from md.analysis.interface import InterfaceFit, fit_interface
from md.analysis.models import HistogramDensity, central_moment, rotated_marginal
from md.analysis.pipeline import InterfaceAnalysis, analyse_interface
from md.analysis.profiles import Profiles, reference_coordinates
from md.analysis.vdf import RotatedMoments, SlabVDF, rotation_weights

__all__ = ["NotComputedError", "Profiles", "reference_coordinates", "SlabVDF", "RotatedMoments",
           "rotation_weights", "InterfaceFit", "fit_interface", "analyse_interface", "InterfaceAnalysis",
           "central_moment", "HistogramDensity", "rotated_marginal"]
