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

from powdershear import ParameterError, Scene, check_real, param

__all__ = ["TracerScene", "TracerParams", "kappa_from_temperature", "temperature_from_kappa",
           "G_MAX", "A_MAX", "NU_MAX"]

#: Ranges of the dimensionless parameters: far beyond every physical case (the paper's
#: interface point has g ~ 0.3, a ~ 0.006), and small enough that powers of them stay finite.
G_MAX = 1e4
A_MAX = 1e4
NU_MAX = 1e4


def kappa_from_temperature(temperature: float, mass: float = 1.0) -> float:
    """kappa = sqrt(3 / (m T)): the fluctuation-dissipation relation D = mu F0 sqrt(m T/(d+1))
    of the paper with d = 2, i.e. T = <p_y^2>/m = <p_z^2>/m of exp(-kappa |p|).

    Parameters
    ----------
    temperature : float
        T > 0 (energy units).
    mass : float
        m, in [1e-6, 1e6].

    Returns
    -------
    float
        kappa, in [1e-6, 1e6].

    Raises
    ------
    ParameterError
        A value out of range, or a kappa outside [1e-6, 1e6].
    """
    t = check_real("temperature", temperature, 0.0, lo_open=True)
    m = check_real("mass", mass, 1e-6, 1e6)
    k = math.sqrt(3.0 / (m * t)) if m * t > 0 else math.inf
    if not 1e-6 <= k <= 1e6:  # the range of TracerScene.kappa
        raise ParameterError("temperature", temperature, f"[{3e-12 / m:.3g}, {3e12 / m:.3g}] at "
                             f"mass {m:g}", "kappa = sqrt(3/(m T)) must be in [1e-6, 1e6]")
    return k


def temperature_from_kappa(kappa: float, mass: float = 1.0) -> float:
    """T = 3 / (m kappa^2), the inverse of :func:`kappa_from_temperature`.

    Parameters
    ----------
    kappa : float
        The friction's momentum scale.
    mass : float
        m.

    Returns
    -------
    float
    """
    return 3.0 / (mass * kappa**2)


def _number(name, v):
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            raise ParameterError(name, v, "a number", "wrong type") from None
    return v


@dataclass(frozen=True)
class TracerParams:
    """The dimensionless parameters (g, a, nu, psi) and the units that convert back.

    momentum_unit = 1/kappa, time_unit = 1/(D kappa^2), density_unit = kappa^2 (a density in
    q is multiplied by kappa^2 to become a density in p).

    Parameters
    ----------
    g, a, nu, psi : float
        Shear, gradient, drag and node angle (dimensionless, docs/units.md).
    momentum_unit, time_unit : float
        1/kappa and 1/(D kappa^2).

    Raises
    ------
    ParameterError
        A value out of range.
    """

    g: float = 0.0
    a: float = 0.0
    nu: float = 0.0
    psi: float = 0.0
    momentum_unit: float = 1.0
    time_unit: float = 1.0

    def __post_init__(self):
        check_real("g", self.g, -G_MAX, G_MAX)
        check_real("a", self.a, -A_MAX, A_MAX)
        check_real("nu", self.nu, 0.0, NU_MAX)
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

    kappa: float = param(1.0, lo=1e-6, hi=1e6, doc="mu F0 / D", unit="1/momentum")
    diffusion: float = param(1.0, lo=1e-6, hi=1e6, doc="momentum diffusion D",
                             unit="momentum^2/time")
    shear_rate: float = param(0.0, lo=-1e6, hi=1e6, doc="gamma-dot (negative: mirror image)",
                              unit="1/time")
    eps: float = param(0.0, lo=0.0, hi=1e3, doc="interface steepness sigma/lambda")
    gradient: float = param(0.0, lo=-1e6, hi=1e6, doc="gradient coefficient A of Eq. (def_A)",
                            unit="kappa^4")
    psi: float = param(0.0, lo=-2 * math.pi, hi=2 * math.pi, doc="node angle psi", unit="rad")
    mass: float = param(1.0, lo=1e-6, hi=1e6, doc="tracer mass m", unit="mass")
    viscous_drag: float = param(0.0, lo=0.0, hi=1e6, doc="gamma_v, not in the paper", unit="1/time")

    def _check(self):
        # the dimensionless numbers must be in their ranges too; blame the physical field
        k2d = self.diffusion * self.kappa**2
        k4 = self.kappa**4 / self.eps if self.eps > 0 else math.inf
        for name, unit, lim, field_, by in (
                ("g", k2d, G_MAX, "shear_rate", "diffusion kappa^2"),
                ("a", k4, A_MAX, "gradient", "kappa^4 / eps"),
                ("nu", k2d, NU_MAX, "viscous_drag", "diffusion kappa^2")):
            value = getattr(self, field_)
            if not abs(value) <= lim * unit:
                raise ParameterError(field_, value, f"|{field_}| <= {lim:g} {by} = "
                                     f"{lim * unit:.4g} at this scene",
                                     f"the dimensionless |{name}| <= {lim:g}, docs/units.md")

    @classmethod
    def _translate(cls, d):
        d = dict(d)
        if "temperature" in d:
            if "kappa" in d:
                raise ParameterError("temperature", d["temperature"], "either kappa or temperature")
            t = _number("temperature", d.pop("temperature"))
            d["kappa"] = kappa_from_temperature(t, _number("mass", d.get("mass", 1.0)))
        if "friction_force" in d:
            if "kappa" in d:
                raise ParameterError("friction_force", d["friction_force"],
                                     "either kappa or friction_force")
            f = check_real("friction_force", _number("friction_force", d.pop("friction_force")),
                           0.0, 1e12, lo_open=True)
            dd = check_real("diffusion", _number("diffusion", d.get("diffusion", 1.0)), 1e-6, 1e6)
            d["kappa"] = f / dd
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
