"""The knobs of the method: :class:`SolveOptions`, frozen and validated field by field."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from kramers.elements import MAX_ORDER
from kramers.fem.linear import MAX_INTORDER
from kramers.scene import A_MAX
from powdershear import ParameterError, check_choice, check_int, check_real

__all__ = ["SolveOptions"]


@dataclass(frozen=True)
class SolveOptions:
    """How :func:`kramers.fem.solve` discretises, estimates and refines; every field has a
    default chosen by measurement (docs/fem.md), and ``None`` lets the solver choose.

    Parameters
    ----------
    radius : float or None
        Radius of the disk (semi-major axis on the ellipse), in [1, 2000]. Default: from the
        tail, so that the truncated share of the mass and of <|q|^n>, n <= ``moment_order``,
        is below tol/10.
    order : int or None
        Element order 1..8 (P1 ... P4 scikit-fem's, P5 ... P8 :mod:`kramers.elements`).
        Default: 4, and 8 on the isotropic ellipse mesh at tol <= 1e-7.
    formulation : {"factored", "plain"}
        ``f = exp(-phi) u`` with the weight carrying the cusp and the Gaussian decay, or f.
    mesh : {"graded", "uniform", "image"}
        Rings graded toward q = 0 (isotropic in q on the ellipse), scikit-fem's uniformly
        refined disk, or on the ellipse the linear image of the graded disk mesh.
    h_max : float or None
        Largest spacing (> 0); default chosen from tol, g and nu.
    h_min : float
        Spacing at q = 0 (> 0).
    grading : float
        Growth of the spacing with |q| near q = 0 (> 0).
    intorder : int or None
        Quadrature order 1..19; default max(2 order, 6), + 4 with a source or on the ellipse.
    weight : {"auto", "ou", "iso", "none"}
        M of the weight exp(-|q| - q.M q/2): the inverse Ornstein-Uhlenbeck covariance
        ("auto", "ou"; nu > 0), nu I ("iso") or 0 ("none").
    estimate : bool
        Estimate the error (a second solve 1.5 times coarser; at g = 0 a second quadrature).
    adapt : bool
        Refine until the estimate meets tol or a budget is spent.
    max_dofs : int
        Dof budget of one mesh, >= 100.
    max_seconds : float
        Time budget of the solve in seconds, > 0: no level is started that the measured cost
        of the levels before predicts to end past it.
    study_radius : bool
        At nu = 0 and g != 0 also solve at 1.5 R and report the change (no steady state).
    refine : int
        Extra uniform refinements of the mesh, 0..4.
    shear_source : float
        Strength b of the order-shear source S_g (:func:`kramers.forms.source_shear`).
    tail : float or None
        Growth rate of the elements where f is small, in [0, 2] (see :func:`disk_mesh`).
    domain : {"auto", "disk", "ellipse"}
        The ellipse is the level set of the Ornstein-Uhlenbeck density (nu > 0); "auto" takes
        it where |g| > 2 nu.
    moment_order : int
        Highest n whose share of <|q|^n> the radius keeps below tol/10, 0..12.
    progress : bool
        Show a progress bar of the levels on a terminal (never under ``--json`` or in CI).

    Raises
    ------
    ParameterError
        A field outside its range, naming the field, the value and the range.
    """

    radius: float | None = None
    order: int | None = None
    formulation: str = "factored"
    mesh: str = "graded"
    h_max: float | None = None
    h_min: float = 2e-3
    grading: float = 0.3
    intorder: int | None = None
    weight: str = "auto"
    estimate: bool = True
    adapt: bool = True
    max_dofs: int = 150_000
    max_seconds: float = 50.0
    study_radius: bool = True
    refine: int = 0
    shear_source: float = 0.0
    tail: float | None = None
    domain: str = "auto"
    moment_order: int = 2
    progress: bool = False

    def __post_init__(self):
        checked = {
            "radius": None if self.radius is None else check_real("radius", self.radius, 1.0, 2000.0),
            "order": None if self.order is None else check_int("order", self.order, 1, MAX_ORDER),
            "formulation": check_choice("formulation", self.formulation, ("factored", "plain")),
            "mesh": check_choice("mesh", self.mesh, ("graded", "uniform", "image")),
            "h_max": None if self.h_max is None else check_real("h_max", self.h_max, 0.0,
                                                                 lo_open=True),
            "h_min": check_real("h_min", self.h_min, 0.0, lo_open=True),
            "grading": check_real("grading", self.grading, 0.0, lo_open=True),
            "intorder": None if self.intorder is None else check_int("intorder", self.intorder, 1,
                                                                     MAX_INTORDER),
            "weight": check_choice("weight", self.weight, ("auto", "iso", "ou", "none")),
            "max_dofs": check_int("max_dofs", self.max_dofs, 100),
            "max_seconds": check_real("max_seconds", self.max_seconds, 0.0, lo_open=True),
            "refine": check_int("refine", self.refine, 0, 4),
            "shear_source": check_real("shear_source", self.shear_source, -A_MAX, A_MAX),
            "tail": None if self.tail is None else check_real("tail", self.tail, 0.0, 2.0),
            "domain": check_choice("domain", self.domain, ("auto", "disk", "ellipse")),
            "moment_order": check_int("moment_order", self.moment_order, 0, 12),
        }
        for name in ("estimate", "adapt", "study_radius", "progress"):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(name, getattr(self, name), "true or false", "wrong type")
        for name, v in checked.items():
            object.__setattr__(self, name, v)

    def replace(self, **changes) -> SolveOptions:
        """A copy with the given fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
