"""kramers.elements: Lagrange triangles of any order for scikit-fem."""

import numpy as np
import pytest
from skfem import Basis, ElementTriP2, ElementTriP3, ElementTriP4, MeshTri

from kramers import fem
from kramers.elements import MAX_ORDER, lagrange_triangle
from kramers.fem import linear
from powdershear import ParameterError


@pytest.mark.parametrize("p,skfem_element", [(2, ElementTriP2), (3, ElementTriP3), (4, ElementTriP4)])
def test_same_basis_as_scikit_fem(p, skfem_element):
    """Same nodes, same order of the local dofs, same functions and gradients as scikit-fem's
    own P2 ... P4."""
    X = np.random.default_rng(p).random((2, 64)) * 0.5
    a, b = skfem_element(), lagrange_triangle(p)()
    assert np.array_equal(a.doflocs, b.doflocs)
    for i in range(a.doflocs.shape[0]):
        pa, ga = a.lbasis(X, i)
        pb, gb = b.lbasis(X, i)
        assert np.abs(pa - pb).max() <= 1e-12 and np.abs(np.asarray(ga) - gb).max() <= 1e-11


@pytest.mark.parametrize("p", [5, 6, 8])
def test_polynomials_of_degree_p_are_reproduced_on_a_mesh(p):
    """Interpolating a polynomial of degree p at the global dof locations and evaluating the
    interpolant anywhere gives the polynomial back: the basis spans P_p on every element, and
    the dofs shared by two elements (the edge nodes, oriented by scikit-fem's sorted elements)
    are the same points seen from both sides. A degree p + 1 term is not reproduced."""
    m = MeshTri.init_circle(2)
    basis = Basis(m, lagrange_triangle(p)(), intorder=2 * p)
    y, z = basis.doflocs

    def poly(y, z, extra=0.0):
        return sum((k + 1) * 0.3 * y**k * z ** (p - k) for k in range(p + 1)) + 0.7 * y - 1.1 \
            + extra * y ** (p + 1)

    x = np.asarray(basis.global_coordinates())  # quadrature points of every element
    u = basis.interpolate(poly(y, z))
    assert np.abs(np.asarray(u) - poly(x[0], x[1])).max() <= 1e-10
    v = basis.interpolate(poly(y, z, 100.0))
    assert np.abs(np.asarray(v) - poly(x[0], x[1], 100.0)).max() > 1e-8
    g = np.asarray(u.grad)
    gy = sum((k + 1) * 0.3 * k * x[0] ** max(k - 1, 0) * x[1] ** (p - k) for k in range(p + 1)) + 0.7
    assert np.abs(g[0] - gy).max() <= 1e-8


def test_order_out_of_range_is_one_clear_error():
    with pytest.raises(ValueError, match="1 <= p <= 8"):
        lagrange_triangle(MAX_ORDER + 1)
    with pytest.raises(ParameterError, match="order"):
        fem.solve(g=1.0, nu=1.0, options=fem.SolveOptions(order=9))


def test_high_order_solve_agrees_with_p4():
    """At (1, 1) on one mesh, P6 and P8 agree with a fine P4 solve to far below P4's own
    error on that mesh (P4: ~1e-8 here), and P8 is closer than P6."""
    o = fem.SolveOptions(radius=9.0, adapt=False, estimate=False, study_radius=False)
    ref = fem.solve(1.0, 1.0, options=o.replace(order=4, h_max=0.25, grading=0.1))
    e = {p: fem.relative_l2_difference(fem.solve(1.0, 1.0, options=o.replace(order=p, h_max=1.0)),
                                       ref) for p in (4, 6, 8)}
    assert e[8] < e[6] < e[4] / 10, e


def test_an_unresolved_level_is_refused():
    """A level whose dropped conservation equation keeps a residual above the threshold is not
    used: with the threshold below every real residual, no level is resolved, and solve says so
    in one ParameterError on g instead of returning an estimate built on it."""
    old = linear.UNRESOLVED_MULTIPLIER
    try:
        linear.UNRESOLVED_MULTIPLIER = -1.0
        with pytest.raises(ParameterError, match="conservation equation"):
            fem.solve(g=1.0, nu=1.0, tol=1e-4, options=fem.SolveOptions(max_dofs=20_000))
        with pytest.raises(ParameterError, match="conservation equation"):
            fem.solve(g=1.0, nu=1.0, options=fem.SolveOptions(h_max=1.0, adapt=False))
    finally:
        linear.UNRESOLVED_MULTIPLIER = old
    s = fem.solve(g=1.0, nu=1.0, tol=1e-4)
    assert s.multiplier < linear.UNRESOLVED_MULTIPLIER


@pytest.mark.slow
def test_p8_at_large_shear_meets_tol_1e8():
    """(10, 1) at tol 1e-8 (the default order there is 8): converged, the true error against
    a finer P8 solve (itself checked against a second one) below tol, the estimate within 3x;
    and (20, 1) at tol 1e-7, whose first P8 meshes are unresolved, converges from finer ones."""
    R = fem.choose_radius(10.0, 1.0, 1e-12, moment_order=2)
    o = fem.SolveOptions(radius=R, adapt=False, estimate=False, study_radius=False,
                         domain="ellipse", order=8, max_dofs=10**6, max_seconds=1e4)
    ref, ref2 = (fem.solve(10.0, 1.0, options=o.replace(h_max=h)) for h in (0.7, 0.9))
    acc = fem.relative_l2_difference(ref2, ref)
    s = fem.solve(g=10.0, nu=1.0, tol=1e-8)
    err = fem.relative_l2_difference(s, ref)
    assert s.order == 8 and s.converged and err <= 1e-8 and err > 3 * acc
    assert err / 3 <= s.discretization_error <= 3 * err, (s.discretization_error, err)
    s20 = fem.solve(g=20.0, nu=1.0, tol=1e-7)
    assert s20.order == 8 and s20.converged and s20.multiplier < 1e-12
    assert s20.min_f / s20.max_f > -1e-8
