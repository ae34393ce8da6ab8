"""The setup of one solve: the inputs validated, and the model chosen from them (domain and
radius, weight, element order, quadrature, first spacing and mesh scale), and the mesh of the
domain at a scale."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from skfem import MeshTri

from kramers.fem.domain import choose_domain, domain_radius, ou_covariance
from kramers.fem.estimate import ERR_AT_SCALE1, ERR_AT_SCALE1_ELLIPSE, RATE
from kramers.fem.linear import MAX_INTORDER
from kramers.fem.mesh import disk_mesh, ellipse_mesh
from kramers.fem.options import SolveOptions
from kramers.fem.solution import model_name
from kramers.scene import A_MAX, NU_MAX
from powdershear import ParameterError, check_real

__all__ = ["Setup", "make_setup", "mesh_at", "HIGH_ORDER_TOL"]


@dataclass
class Setup:
    """The validated parameters of one :func:`solve` call and the model choices made from them."""

    g: float
    nu: float
    a: float
    shear_source: float
    tol: float
    order: int
    formulation: str
    mesh_kind: str
    intorder: int
    M: np.ndarray | None
    model: str
    domain: str
    radius: float
    auto_radius: bool
    radius_unit: float  # R_x of the ellipse q.Sigma^-1 q <= R_x^2 (nan on the disk)
    L: np.ndarray | None  # q = L x on the ellipse
    h_max: float
    h_min: float
    grading: float
    tail: float
    refine: int
    scale0: float
    s2: float | None
    estimate: bool
    adapt: bool
    max_dofs: int
    study_radius: bool
    moment_order: int
    max_seconds: float = math.inf
    auto_h: bool = True  # h_max chosen by the solver (not given)
    bar: Any = None  # the progress bar of the levels
    stopped: str = ""  # which budget stopped the adaptive loop, and where
    colamd: bool = False  # the LU takes COLAMD at once (linear.sparse_solve)



def make_setup(g, nu, a, tol, o: SolveOptions) -> Setup:
    if not isinstance(o, SolveOptions):
        raise ParameterError("options", o, "a kramers.fem.SolveOptions")
    g = check_real("g", g, -200.0, 200.0)
    nu = check_real("nu", nu, 0.0, NU_MAX)
    a = check_real("a", a, -A_MAX, A_MAX)
    tol = check_real("tol", tol, 1e-13, 0.1)
    formulation, mesh_kind, shear_source = o.formulation, o.mesh, o.shear_source
    domain = choose_domain(o.domain, g, nu, formulation)
    order = choose_order(domain, mesh_kind, tol) if o.order is None else o.order
    intorder = o.intorder
    if intorder is None:  # sources are not smooth at q = 0; the ellipse's elements are long
        hard = a != 0 or shear_source != 0 or domain == "ellipse"  # (measured: docs/fem.md;
        # on the isotropic ellipse mesh too: intorder 8 left 4.6e-6 in the moments at 11.5k dofs)
        intorder = min(max(2 * order, 6) + (4 if hard else 0), MAX_INTORDER)
    R, Rx, L = domain_radius(domain, o.radius, g, nu, tol, o.moment_order)
    h_max, max_dofs = o.h_max, o.max_dofs
    explicit_h = h_max is not None
    iso_ellipse = domain == "ellipse" and mesh_kind == "graded"
    scale0 = 1.0 if explicit_h else first_scale(order, tol, iso_ellipse)
    if g == 0 and a == 0 and shear_source == 0 and formulation == "factored" and not explicit_h:
        scale0 = max(scale0, 1.0)  # u = const is in every space: only quadrature errs
    if not explicit_h:  # on a small disk (strong drag) at least 4 elements across the radius
        h_max = default_h(g, nu, order, tol, iso_ellipse)
        if domain == "disk":
            h_max = min(h_max, R / 4)
    if explicit_h and (R / h_max) ** 2 * order**2 * math.pi > 10 * max_dofs:  # ~ uniform-mesh dofs
        raise ParameterError("h_max", h_max, f">= {R * order * math.sqrt(math.pi / (10 * max_dofs)):.3g}"
                             f" at radius {R:.3g} and order {order}",
                             f"about {(R / h_max) ** 2 * order**2 * math.pi:.2g} dofs; max_dofs = {max_dofs}")
    if h_max > R / 2 and domain == "disk":
        raise ParameterError("h_max", h_max, f"<= radius/2 = {R / 2:g}",
                             "mesh too coarse to mean anything")
    tail = o.tail
    if tail is None:  # coarsen the tail only where it is diffusive (measured: docs/fem.md)
        mild = g == 0 or (nu > 0 and abs(g) <= 2 * nu)
        tail = 0.5 / (order + 1) if formulation == "factored" and mild else 0.0
    return Setup(
        g=g, nu=nu, a=a, shear_source=shear_source, tol=tol, order=order,
        formulation=formulation, mesh_kind=mesh_kind, intorder=intorder,
        M=choose_weight(formulation, o.weight, g, nu), model=model_name(g, nu, a),
        domain=domain, radius=R, auto_radius=o.radius is None, radius_unit=Rx, L=L,
        h_max=h_max, h_min=o.h_min, grading=o.grading, tail=tail, refine=o.refine,
        scale0=scale0, s2=float(np.linalg.eigvalsh(ou_covariance(g, nu)).max()) if nu > 0 else None,
        estimate=o.estimate, adapt=o.adapt, max_dofs=max_dofs, max_seconds=o.max_seconds,
        study_radius=o.study_radius, moment_order=o.moment_order, auto_h=not explicit_h)



#: on the ellipse (strong shear) the default order is 8 at tol <= this, else 4: P8 is faster
#: there and reaches 1e-8 at (10, 1) where P4 stops at max_dofs; at looser tol P4's coarser
#: first meshes win (docs/fem.md)
HIGH_ORDER_TOL = 1e-7



def choose_order(domain: str, mesh_kind: str, tol: float) -> int:
    """The element order when none is given: 4, or 8 on the isotropic ellipse mesh at tight tol."""
    if domain == "ellipse" and mesh_kind == "graded" and tol <= HIGH_ORDER_TOL * (1 + 1e-9):
        return 8
    return 4



def choose_weight(formulation: str, weight: str, g: float, nu: float) -> np.ndarray | None:
    """M of the factored weight exp(-|q| - q.M q/2); None for M = 0 or the plain form."""
    if formulation != "factored" or weight == "none" or nu == 0:
        return None
    if weight in ("ou", "auto"):
        return np.linalg.inv(ou_covariance(g, nu))
    return nu * np.eye(2)



def default_h(g: float, nu: float, order: int, tol: float, iso_ellipse: bool = False) -> float:
    """Spacing far from q = 0 at scale 1 (measured, docs/fem.md): coarser for higher order.

    On the ellipse with the isotropic mesh (:func:`ellipse_mesh`) the spacing is in q: 1.4
    sqrt(lambda_min(Sigma)) for P4 (1.0 at (10, 1): relative L2 error 6.6e-6 with 24k dofs),
    grown with the square root of the aspect ratio beyond 10 so that the first mesh keeps
    about the same number of dofs at larger g/nu."""
    base = {1: 0.25, 2: 0.4, 3: 0.6}.get(order, 0.7)  # P5 ... P8: P4's spacing, the scales of docs/fem.md
    if iso_ellipse:
        lam = np.linalg.eigvalsh(ou_covariance(g, nu))
        aspect = math.sqrt(float(lam[1] / lam[0]))
        return base / 0.7 * 1.4 * math.sqrt(float(lam[0])) * max(1.0, math.sqrt(aspect / 10.0))
    if abs(g) > 1:
        base /= min(4.0, math.sqrt(abs(g)))
    return base



def first_scale(order: int, tol: float, iso_ellipse: bool = False) -> float:
    """The mesh scale expected to give an error of 0.3 tol at (g, nu) = (1, 1) (on the
    isotropic ellipse mesh: at (10, 1))."""
    e1 = (ERR_AT_SCALE1_ELLIPSE if iso_ellipse else ERR_AT_SCALE1)[order]
    s = (0.3 * tol / e1) ** (1.0 / (2 * RATE[order]))
    return min(max(s, 0.3), 1.5)  # above 1.5 the coarse mesh of the estimate stops coarsening



def mesh_at(st: Setup, scale: float, rad: float) -> MeshTri:
    """The mesh of the domain of radius ``rad`` with all spacings (but h_min) times ``scale``."""
    h = st.h_max * scale
    grading = min(0.7, st.grading * scale)
    kw = dict(h_min=st.h_min, grading=grading, kind=st.mesh_kind, refine=st.refine, tail=st.tail)
    if st.domain == "ellipse":
        rx = st.radius_unit * rad / st.radius
        if st.mesh_kind == "graded":
            minor = rx * math.sqrt(float(np.linalg.eigvalsh(st.L @ st.L.T).min()))
            return ellipse_mesh(st.L, rx, h_max=min(h, minor / 2), h_min=st.h_min,
                                grading=grading, tail=st.tail)
        # "image": the linear image q = L x of the graded disk mesh
        kw["kind"] = "graded" if st.mesh_kind == "image" else st.mesh_kind
        msh = disk_mesh(rx, h_max=min(h, rx / 4), s2=1.0, **kw)
        return MeshTri(np.ascontiguousarray(st.L @ msh.p), msh.t)
    if st.mesh_kind == "image":
        kw["kind"] = "graded"
    return disk_mesh(rad, h_max=min(h, rad / 4), s2=st.s2, **kw)
