"""langevin: tracer Langevin ensembles of the paper's stochastic model (Sec. III B, EOM1-EOM2)."""

from kramers import __version__

__all__ = ["__version__"]
