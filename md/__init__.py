"""md: sheared MD of cohesive dissipative Lennard-Jones particles (paper Sec. II) and its analysis."""

from kramers import __version__
from md.scene import TABLE1, MDScene

__all__ = ["__version__", "MDScene", "TABLE1"]
