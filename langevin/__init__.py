"""langevin: tracer Langevin ensembles of the paper's stochastic model (Sec. III B, EOM1-EOM2)."""

from kramers import __version__
from langevin.chain import stationary_chain_moments
from langevin.ensemble import EnsembleResult, Save, integrate
from langevin.schemes import EulerMaruyama, ExactSplitting, LieSplitting, Scheme
from langevin.spatial import SpatialResult, SpatialTracerScene, integrate_spatial

__all__ = ["__version__", "integrate", "Save", "EnsembleResult", "Scheme", "EulerMaruyama",
           "ExactSplitting", "LieSplitting", "SpatialTracerScene", "SpatialResult",
           "integrate_spatial", "stationary_chain_moments"]
