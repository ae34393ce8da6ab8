"""langevin: tracer Langevin ensembles of the paper's stochastic model (Sec. III B, EOM1-EOM2).

:func:`integrate` runs an ensemble of a :class:`kramers.scene.TracerScene` (momenta only, in the
dimensionless units q = kappa p, tau = D kappa^2 t) with one of the :class:`Scheme` s;
:func:`integrate_spatial` runs tracers with positions across an interface
(:class:`SpatialTracerScene`); :func:`stationary_chain_moments` gives the exact stationary
moments of a scheme's discrete chain at g = nu = 0 (its bias).

Examples
--------
>>> from kramers.scene import TracerScene
>>> r = integrate(TracerScene.preset("free"), tracers=2000, steps=200, dt=0.1, seed=1)
>>> r.scheme, r.tracers
('ExactSplitting', 2000)
"""

from kramers import __version__
from langevin.chain import stationary_chain_moments
from langevin.ensemble import EnsembleResult, Save, integrate
from langevin.schemes import EulerMaruyama, ExactSplitting, LieSplitting, Scheme
from langevin.spatial import SpatialResult, SpatialTracerScene, integrate_spatial

__all__ = ["__version__", "integrate", "Save", "EnsembleResult", "Scheme", "EulerMaruyama",
           "ExactSplitting", "LieSplitting", "SpatialTracerScene", "SpatialResult",
           "integrate_spatial", "stationary_chain_moments"]
