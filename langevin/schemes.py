"""Time-stepping schemes of the tracer model (paper Sec. III B, Eq. EOM2 in the dimensionless
form of kramers.scene), as small named objects that declare their weak order (diffrax style).

* :class:`EulerMaruyama` -- the baseline, q += b(q) dtau + sqrt(2 dtau) xi, b(0) = 0.
  Weak order 1; at g = nu = 0 its stationary <|q|> is exactly 2 + dtau/2.
* :class:`ExactSplitting` -- Strang splitting F(h/2) L(h) F(h/2) of two exactly solved
  sub-flows: the dry friction F (|q| -> max(|q| - s, 0) along q/|q|, sticking at 0 as the
  Filippov solution does) and the linear part L (shear, viscous drag and noise together as one
  exact Gaussian step of a linear SDE, see :func:`linear_flow`). Weak order 2 for a smooth
  drift; the jump of the friction at q = 0 lowers the measured order of the stationary <q^2>
  bias to about 1.7 at dtau = 0.1-0.4 (docs/langevin.md), with a small constant (7.6e-4
  relative at dtau = 0.1, g = nu = 0).
* :class:`LieSplitting` -- L(h) then F(h): the same sub-flows, weak order 1 (for comparison).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from powdershear import ParameterError, check_real

__all__ = ["Scheme", "EulerMaruyama", "ExactSplitting", "LieSplitting", "SCHEMES", "get_scheme",
           "linear_flow"]


@dataclass(frozen=True)
class Scheme:
    """Base class: ``name``, kernel ``code``, nominal ``weak_order`` (for a smooth drift)."""

    name: ClassVar[str] = "scheme"
    code: ClassVar[int] = -1
    weak_order: ClassVar[float] = float("nan")
    measured_order: ClassVar[str] = ""

    def __str__(self) -> str:
        return self.name


@dataclass(frozen=True)
class EulerMaruyama(Scheme):
    name: ClassVar[str] = "EulerMaruyama"
    code: ClassVar[int] = 0
    weak_order: ClassVar[float] = 1.0
    measured_order: ClassVar[str] = "1 (<|q|> = 2 + dtau/2 exactly at g = nu = 0)"


@dataclass(frozen=True)
class ExactSplitting(Scheme):
    name: ClassVar[str] = "ExactSplitting"
    code: ClassVar[int] = 1
    weak_order: ClassVar[float] = 2.0
    measured_order: ClassVar[str] = "about 1.7 for <q^2> at g = nu = 0, dtau in [0.1, 0.4]"


@dataclass(frozen=True)
class LieSplitting(Scheme):
    name: ClassVar[str] = "LieSplitting"
    code: ClassVar[int] = 2
    weak_order: ClassVar[float] = 1.0
    measured_order: ClassVar[str] = "1"


SCHEMES = {"em": EulerMaruyama, "euler": EulerMaruyama, "eulermaruyama": EulerMaruyama,
           "strang": ExactSplitting, "splitting": ExactSplitting, "exactsplitting": ExactSplitting,
           "lie": LieSplitting, "liesplitting": LieSplitting}


def get_scheme(s: Scheme | type | str) -> Scheme:
    """A scheme object from an instance, a class or a name (em, strang, lie, ...)."""
    if isinstance(s, Scheme):
        return s
    if isinstance(s, type) and issubclass(s, Scheme) and s is not Scheme:
        return s()
    if isinstance(s, str) and s.lower() in SCHEMES:
        return SCHEMES[s.lower()]()
    raise ParameterError("scheme", s, "one of EulerMaruyama (em), ExactSplitting (strang), "
                         "LieSplitting (lie)")


def _moment_integral(k: int, h: float, nu: float) -> float:
    """I_k = int_0^h s^k exp(-2 nu s) ds."""
    if nu == 0.0:
        return h ** (k + 1) / (k + 1)
    from scipy.special import gammainc

    lam = 2.0 * nu
    return math.factorial(k) * float(gammainc(k + 1, lam * h)) / lam ** (k + 1)


def linear_flow(h: float, g: float, nu: float, diffusion: float = 1.0) -> np.ndarray:
    """Exact one-step law of dq = (A q) dtau + sqrt(2 D) dW, A = [[-nu, -g], [0, -nu]].

    q(h) = E q(0) + C xi with E = exp(A h) = exp(-nu h) [[1, -g h], [0, 1]] and C C^T =
    Sigma = 2 D int_0^h exp(A s) exp(A^T s) ds = 2 D [[I0 + g^2 I2, -g I1], [-g I1, I0]],
    I_k = int_0^h s^k exp(-2 nu s) ds. Returns [E_yy, E_yz, C_yy, C_yz, C_zz] with the lower
    triangular factor drawn z first (C_zy = 0): q_z += C_zz x2, q_y += C_yy x1 + C_yz x2.
    """
    h = check_real("dt", h, 0.0, lo_open=True)
    e = math.exp(-nu * h)
    i0, i1, i2 = (_moment_integral(k, h, nu) for k in range(3))
    s_yy = 2 * diffusion * (i0 + g * g * i2)
    s_yz = -2 * diffusion * g * i1
    s_zz = 2 * diffusion * i0
    c_zz = math.sqrt(s_zz)
    c_yz = s_yz / c_zz
    c_yy = math.sqrt(max(s_yy - c_yz * c_yz, 0.0))
    return np.array([e, -g * h * e, c_yy, c_yz, c_zz])
