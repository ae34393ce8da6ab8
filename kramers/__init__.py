"""kramers: the steady Kramers (Fokker-Planck) equation of a tracer with Coulomb friction and shear.

Paper: Takada, Saitoh, Hayakawa, "Simulation of cohesive fine powders under a plane shear",
Sec. III B and Appendices D-F. Dimensionless form (docs/units.md): q = kappa p,
tau = D kappa^2 t, g = gamma-dot / (D kappa^2), a = eps A / kappa^4, nu = gamma_v / (D kappa^2).
"""

from kramers.scene import TracerParams, TracerScene  # noqa: E402
from powdershear import ParameterError, __version__

__all__ = ["__version__", "ParameterError", "TracerScene", "TracerParams"]
