"""Analysis of sheared MD (paper Sec. III): profiles, slab VDFs, rotated moments, interfaces,
the tracer-model fit and the classification of the nine steady patterns.

Compute classes follow freud: parameters in the constructor, ``compute(system, reset=False)``
returns self and accumulates, results are read-only properties that raise
:class:`NotComputedError` until computed. A system is a :class:`md.core.frame.Frame` (or anything
with ``.frame()``); the VDF classes also take Langevin samples (arrays of momenta).

Examples
--------
The pattern of a configuration (paper Fig. steady), the density profile of a plate and its
interface, on synthetic frames (:mod:`md.analysis.synthetic`):

>>> from md.analysis.phases import classify
>>> from md.analysis.synthetic import pattern_frame, plate_frame
>>> classify(pattern_frame("plate+gas", L=16.0, seed=0)).label
'plate+gas'
>>> p = Profiles(bin_width=1.0).compute(plate_frame(L=16.0, n_l=0.8, n_g=0.05, h=4.0, seed=1))
>>> round(p.interface().half_thickness, 1)
3.9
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
