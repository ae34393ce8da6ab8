"""The tracer scene of the paper's stochastic model (Sec. III B, Eqs. EOM1-EOM2) and its reduction.

Physical model (2D momentum p = (p_y, p_z), flow along y, gradient along z)::

    dp/dt = -mu F0 p/|p| - gamma_v p - gamma-dot p_z e_y + xi,   <xi xi> = 2 D delta(t - t')

kappa = mu F0 / D. The viscous drag gamma_v is not in the paper (default 0).

Dimensionless form used by every solver (derivation and test: tests/test_scene.py)::

    q = kappa p,  tau = D kappa^2 t,
    g = gamma-dot / (D kappa^2),  a = eps A / kappa^4,  nu = gamma_v / (D kappa^2)
    dq = (-q/|q| - nu q - g q_z e_y) dtau + sqrt(2) dW

With g = a = nu = 0 the steady density is exactly exp(-|q|) / (2 pi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from kramers.common import ParameterError, Scene, check_real, param

__all__ = ["TracerScene", "TracerParams", "kappa_from_temperature", "temperature_from_kappa"]


def kappa_from_temperature(temperature: float, mass: float = 1.0) -> float:
    """kappa = sqrt(3 / (m T)): the fluctuation-dissipation relation D = mu F0 sqrt(m T/(d+1))
    of the paper with d = 2, i.e. T = <p_y^2>/m = <p_z^2>/m of exp(-kappa |p|)."""
    t = check_real("temperature", temperature, 0.0, lo_open=True)
    m = check_real("mass", mass, 0.0, lo_open=True)
    return math.sqrt(3.0 / (m * t))


def temperature_from_kappa(kappa: float, mass: float = 1.0) -> float:
    return 3.0 / (mass * kappa**2)


@dataclass(frozen=True)
class TracerParams:
    """The dimensionless parameters (g, a, nu, psi) and the units that convert back.

    momentum_unit = 1/kappa, time_unit = 1/(D kappa^2), density_unit = kappa^2 (a density in
    q is multiplied by kappa^2 to become a density in p).
    """

    g: float = 0.0
    a: float = 0.0
    nu: float = 0.0
    psi: float = 0.0
    momentum_unit: float = 1.0
    time_unit: float = 1.0

    def __post_init__(self):
        check_real("g", self.g)
        check_real("a", self.a)
        check_real("nu", self.nu, 0.0)
        check_real("psi", self.psi, -2 * math.pi, 2 * math.pi)
        check_real("momentum_unit", self.momentum_unit, 0.0, lo_open=True)
        check_real("time_unit", self.time_unit, 0.0, lo_open=True)

    @property
    def density_unit(self) -> float:
        return 1.0 / self.momentum_unit**2

    @property
    def model(self) -> str:
        """Which reduced model the parameters need (solvers report it)."""
        if self.g == 0 and self.a == 0 and self.nu == 0:
            return "closed-form exp(-|q|)/(2 pi)"
        if self.g == 0 and self.a == 0:
            return "radial (isotropic, nu > 0)"
        return "full 2D"


@dataclass(frozen=True)
class TracerScene(Scene):
    """A tracer near the interface, in physical (LJ reduced) units.

    Instead of ``kappa`` a file or override may give ``temperature`` (kappa = sqrt(3/(m T))) or
    ``friction_force`` = mu F0 (kappa = mu F0 / D).
    """

    KIND = "tracer"
    PRESETS = {
        "interface-tracer": (
            "fitted tracer parameters of the paper's interface point (Sec. III B): eps ~ 0.20, "
            "mu ~ 1.3 (read as kappa, see docs/errata.md), D = 5.2, A ~ 0.088, psi = 2 pi/9, "
            "gamma-dot* = 10^-0.2",
            dict(kappa=1.3, diffusion=5.2, shear_rate=10**-0.2, eps=0.20, gradient=0.088,
                 psi=2 * math.pi / 9),
        ),
        "free": ("no shear, no gradient: f = kappa^2 exp(-kappa p) / (2 pi) exactly", {}),
    }

    kappa: float = param(1.0, lo=0.0, lo_open=True, doc="mu F0 / D", unit="1/momentum")
    diffusion: float = param(1.0, lo=0.0, lo_open=True, doc="momentum diffusion D",
                             unit="momentum^2/time")
    shear_rate: float = param(0.0, doc="gamma-dot (negative: mirror image)", unit="1/time")
    eps: float = param(0.0, lo=0.0, doc="interface steepness sigma/lambda")
    gradient: float = param(0.0, doc="gradient coefficient A of Eq. (def_A)", unit="kappa^4")
    psi: float = param(0.0, lo=-2 * math.pi, hi=2 * math.pi, doc="node angle psi", unit="rad")
    mass: float = param(1.0, lo=0.0, lo_open=True, doc="tracer mass m", unit="mass")
    viscous_drag: float = param(0.0, lo=0.0, doc="gamma_v, not in the paper", unit="1/time")

    @classmethod
    def _translate(cls, d):
        d = dict(d)
        if "temperature" in d:
            if "kappa" in d:
                raise ParameterError("temperature", d["temperature"], "either kappa or temperature")
            t = d.pop("temperature")
            t = float(t) if isinstance(t, str) else t
            m = d.get("mass", 1.0)
            d["kappa"] = kappa_from_temperature(t, float(m) if isinstance(m, str) else m)
        if "friction_force" in d:
            if "kappa" in d:
                raise ParameterError("friction_force", d["friction_force"],
                                     "either kappa or friction_force")
            f = d.pop("friction_force")
            f = check_real("friction_force", float(f) if isinstance(f, str) else f, 0.0,
                           lo_open=True)
            dd = d.get("diffusion", 1.0)
            d["kappa"] = f / (float(dd) if isinstance(dd, str) else dd)
        return d

    @property
    def temperature(self) -> float:
        return temperature_from_kappa(self.kappa, self.mass)

    @property
    def friction_force(self) -> float:
        """mu F0 = kappa D."""
        return self.kappa * self.diffusion

    def dimensionless(self) -> TracerParams:
        k, D = self.kappa, self.diffusion
        return TracerParams(
            g=self.shear_rate / (D * k**2),
            a=self.eps * self.gradient / k**4,
            nu=self.viscous_drag / (D * k**2),
            psi=self.psi,
            momentum_unit=1.0 / k,
            time_unit=1.0 / (D * k**2),
        )
