"""Finite-element solver (scikit-fem) of the steady 2D Kramers equation in q for any shear.

Solves (dimensionless, docs/units.md; paper Eq. (exponential) at steady state with kappa = 1,
plus the optional viscous drag nu and the first-order sources of App. A)::

    div_q( grad f + (q/|q|) f + nu q f + g q_z e_y f ) = S   on the domain,
    zero normal flux on its boundary,   integral of f = 1,

with the weak forms of :mod:`kramers.forms`, ``f = exp(-phi) u`` by default (the cusp and
the Gaussian decay in the weight, u smooth). The modules follow the method (docs/fem.md):

* :mod:`~kramers.fem.mesh`: the graded disk and the ellipse mesh isotropic in q;
* :mod:`~kramers.fem.domain`: the tails that set the radius, the disk or the ellipse;
* :mod:`~kramers.fem.locate`: which triangle holds a point;
* :mod:`~kramers.fem.linear`: assembly and the unit-mass sparse solve;
* :mod:`~kramers.fem.solution`: :class:`FEMSolution`, its moments and boundary integrals;
* :mod:`~kramers.fem.estimate`: the Richardson estimate, the exact error at g = 0, the
  truncated share;
* :mod:`~kramers.fem.options`: :class:`SolveOptions`, the method's knobs and budgets;
* :mod:`~kramers.fem.setup`: the inputs validated and the model chosen from them;
* :mod:`~kramers.fem.adaptive`: :func:`solve`, the adaptive loop;
* :mod:`~kramers.fem.affine`: :class:`AffineSolver`, many (g, nu) on one mesh.

Each module imports only the ones above it.
"""

from kramers.fem.adaptive import DEFAULT_OPTIONS, radius_study, solve, solve_scene
from kramers.fem.affine import AffineSolver
from kramers.fem.domain import choose_radius, exact_g0, ou_covariance, strong_shear
from kramers.fem.mesh import disk_mesh, ellipse_mesh
from kramers.fem.options import SolveOptions
from kramers.fem.solution import FEMSolution, relative_l2_difference

__all__ = [
    "FEMSolution",
    "SolveOptions",
    "DEFAULT_OPTIONS",
    "solve",
    "solve_scene",
    "disk_mesh",
    "ellipse_mesh",
    "ou_covariance",
    "choose_radius",
    "strong_shear",
    "radius_study",
    "exact_g0",
    "relative_l2_difference",
    "AffineSolver",
]

