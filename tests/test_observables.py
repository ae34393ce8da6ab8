"""Generic observables (kramers.observables) on densities whose moments and marginals are exact."""

import math

import numpy as np
import pytest
from scipy.special import k1

from kramers.observables import (
    DensityObservables,
    MarginalQuadrature,
    PolarQuadrature,
    marginal,
    polar_moment,
    rotated_moments,
    summary_moments,
)
from powdershear import ParameterError


def expo_polar(q, phi):
    return np.exp(-q) / (2 * np.pi) + 0 * phi


def expo_cart(qy, qz):
    return np.exp(-np.hypot(qy, qz)) / (2 * np.pi)


# an anisotropic, shifted Gaussian: every rotated moment follows from its mean and covariance
MEAN = np.array([0.3, -0.2])
COV = np.array([[1.3, 0.4], [0.4, 0.7]])
ICOV = np.linalg.inv(COV)


def gauss_cart(qy, qz):
    dy, dz = qy - MEAN[0], qz - MEAN[1]
    e = ICOV[0, 0] * dy * dy + 2 * ICOV[0, 1] * dy * dz + ICOV[1, 1] * dz * dz
    return np.exp(-0.5 * e) / (2 * np.pi * math.sqrt(np.linalg.det(COV)))


def gauss_polar(q, phi):
    return gauss_cart(q * np.cos(phi), q * np.sin(phi))


def gauss_rotated_exact(n, theta, axis):
    """Raw moments of the projection X = e . q, e = (cos th, sin th) or (-sin th, cos th)."""
    th = np.asarray(theta, float)
    ey, ez = (np.cos(th), np.sin(th)) if axis == "y" else (-np.sin(th), np.cos(th))
    m = ey * MEAN[0] + ez * MEAN[1]
    s2 = ey * ey * COV[0, 0] + 2 * ey * ez * COV[0, 1] + ez * ez * COV[1, 1]
    return {2: m**2 + s2, 3: m**3 + 3 * m * s2, 4: m**4 + 6 * m**2 * s2 + 3 * s2**2}[n]


GAUSS_QUAD = PolarQuadrature(qmax=14.0, panels=14, order=20, nphi=96)


@pytest.mark.parametrize("n", [0, 1, 2, 3, 4, 6])
@pytest.mark.parametrize("axis", ["y", "z"])
def test_polar_moment_of_exponential_is_factorial(n, axis):
    theta = np.linspace(0, 2 * np.pi, 9)
    c_n = math.comb(n, n // 2) / 2**n if n % 2 == 0 else 0.0
    exact = math.factorial(n + 1) * c_n  # (n+1)! (1/2pi) int cos^n
    got = polar_moment(expo_polar, n, theta, axis)
    assert got.shape == theta.shape
    np.testing.assert_allclose(got, exact, rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_rotated_moments_of_shifted_gaussian(n):
    theta = np.linspace(-1.0, 4.0, 11)
    got = rotated_moments(gauss_polar, theta, orders=(n,), quad=GAUSS_QUAD)
    for axis in "yz":
        np.testing.assert_allclose(got[f"{axis}{n}"], gauss_rotated_exact(n, theta, axis),
                                   rtol=1e-11, atol=1e-12)


def test_summary_moments_of_gaussian():
    s = summary_moments(gauss_polar, GAUSS_QUAD)
    assert s["mass"] == pytest.approx(1.0, abs=1e-13)
    assert s["mean_q2"] == pytest.approx(np.trace(COV) + MEAN @ MEAN, rel=1e-12)
    assert s["mean_qy_qz"] == pytest.approx(COV[0, 1] + MEAN[0] * MEAN[1], rel=1e-12)
    e = summary_moments(expo_polar)
    assert e["mean_abs_q"] == pytest.approx(2.0, rel=1e-13)


@pytest.mark.parametrize("axis", ["y", "z"])
def test_marginal_of_exponential_against_bessel_k1(axis):
    # int exp(-sqrt(x^2 + t^2)) dt = 2 |x| K_1(|x|); at x = 0 the limit is 2
    x = np.array([0.0, 1e-12, 1e-7, 1e-3, 0.05, 0.5, 1.0, 3.0, 10.0, 40.0, -2.0])
    ax = np.abs(x)
    exact = np.where(ax > 0, 2 * ax * k1(np.where(ax > 0, ax, 1.0)), 2.0) / (2 * np.pi)
    got = marginal(expo_cart, axis, x)
    np.testing.assert_allclose(got, exact, rtol=1e-12)


def test_marginal_of_gaussian_and_shape():
    x = np.linspace(-4, 4, 12).reshape(3, 4)
    got_y = marginal(gauss_cart, "y", x)
    got_z = marginal(gauss_cart, "z", x)
    assert got_y.shape == x.shape
    gy = np.exp(-0.5 * (x - MEAN[0]) ** 2 / COV[0, 0]) / math.sqrt(2 * np.pi * COV[0, 0])
    gz = np.exp(-0.5 * (x - MEAN[1]) ** 2 / COV[1, 1]) / math.sqrt(2 * np.pi * COV[1, 1])
    np.testing.assert_allclose(got_y, gy, rtol=1e-11)
    np.testing.assert_allclose(got_z, gz, rtol=1e-11)


def test_marginal_compact_support_stops_at_qmax():
    R = 2.5
    disk = lambda qy, qz: np.where(np.hypot(qy, qz) <= R, 1.0 / (np.pi * R * R), 0.0)
    x = np.array([0.0, 0.3, 1.7, 2.4])
    got = marginal(disk, "y", x, MarginalQuadrature(qmax=R))
    np.testing.assert_allclose(got, 2 * np.sqrt(R * R - x * x) / (np.pi * R * R), rtol=1e-12)


def test_mixin_provides_the_shared_contract():
    class Gauss(DensityObservables):
        polar_quadrature = GAUSS_QUAD

        def evaluate(self, qy, qz):
            return gauss_cart(np.asarray(qy), np.asarray(qz))

    g = Gauss()
    th = np.array([0.2, 1.1])
    np.testing.assert_allclose(g.moment(2, th, "z"), gauss_rotated_exact(2, th, "z"), rtol=1e-11)
    rm = g.rotated_moments(th)
    assert set(rm) == {"y2", "z2", "y3", "z3", "y4", "z4"}
    assert g.summary_moments()["mass"] == pytest.approx(1.0, abs=1e-13)
    assert g.marginal("y", 0.3) == pytest.approx(1 / math.sqrt(2 * np.pi * COV[0, 0]), rel=1e-11)


@pytest.mark.parametrize("call", [
    lambda: polar_moment(expo_polar, -1, 0.0),
    lambda: polar_moment(expo_polar, 2, 0.0, axis="x"),
    lambda: polar_moment(expo_polar, 2, np.nan),
    lambda: marginal(expo_cart, "y", [np.inf]),
    lambda: PolarQuadrature(qmax=0.0),
    lambda: MarginalQuadrature(panels=0),
])
def test_bad_input_raises_parameter_error(call):
    with pytest.raises(ParameterError):
        call()
