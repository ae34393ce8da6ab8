"""The MD state point (paper Sec. II): LJ reduced units, sigma = epsilon = m = 1.

Axes as in the paper: flow along y, velocity gradient along z, x is the vorticity direction.
"""

from __future__ import annotations

from dataclasses import dataclass

from powdershear import ParameterError, Scene, param

__all__ = ["MDScene", "TABLE1"]

#: The paper's Table I: phase label -> (n*, gamma-dot*, zeta*), with the pattern of Fig. steady.
TABLE1 = {
    "a": (0.305, 10**-1, 10**-2, "uniform"),
    "b": (0.0904, 10**-0.5, 10**0.5, "droplet+gas"),
    "c": (0.156, 10**-0.5, 10**0, "cylinder+gas"),
    "d": (0.305, 10**-0.2, 10**0.2, "plate+gas"),
    "e": (0.0904, 10**-2, 10**-1, "droplet"),
    "f": (0.156, 10**-1, 10**-0.75, "cylinder"),
    "g": (0.305, 10**-1, 10**-1, "plate"),
    "h": (0.723, 10**-2, 10**-1, "inverse-cylinder"),
    "i": (0.723, 10**-2, 10**-2, "inverse-droplet"),
}

_PRESETS = {
    "interface": ("the paper's interface point (n*, gamma-dot*, zeta*) = (0.305, 10^-0.2, 10^0.2),"
                  " plate+gas coexistence (Table I (d))",
                  dict(density=0.305, shear_rate=10**-0.2, dissipation=10**0.2)),
}
_PRESETS["initial-configuration"] = (
    "the paper's Fig. initial_configuration point (n*, gamma-dot*, zeta*) = (0.305, 10^-3, 10^-2),"
    " where the pattern depends on the initial velocities", dict(density=0.305, shear_rate=1e-3,
                                                                 dissipation=1e-2))
for _k, (_n, _g, _z, _phase) in TABLE1.items():
    _PRESETS[f"table1-{_k}"] = (f"Table I ({_k}): expected pattern {_phase}",
                                dict(density=_n, shear_rate=_g, dissipation=_z))


@dataclass(frozen=True)
class MDScene(Scene):
    """A sheared cohesive dissipative LJ system (Sec. II). All values in LJ reduced units."""

    KIND = "md"
    PRESETS = _PRESETS

    density: float = param(0.305, lo=0.0, hi=1.2, lo_open=True, doc="number density n*")
    shear_rate: float = param(10**-0.2, lo=0.0, hi=10.0, doc="gamma-dot*", unit="1/t0")
    dissipation: float = param(10**0.2, lo=0.0, hi=100.0, doc="dashpot zeta*", unit="sqrt(m eps)/sigma")
    N: int = param(10000, lo=2, hi=10**7, doc="number of particles")
    boundary: str = param("lees-edwards", choices=("lees-edwards", "walls"),
                          doc="Lees-Edwards (paper) or the flat moving walls of Appendix A")
    dt: float = param(0.005, lo=0.0, hi=0.02, lo_open=True, doc="time step", unit="t0")
    cutoff: float = param(3.0, lo=1.2, hi=6.0, doc="LJ cutoff r_c", unit="sigma")
    skin: float = param(0.5, lo=0.0, hi=2.0, lo_open=True,
                       doc="Verlet skin (0.5: fastest exact setting measured by md bench)",
                       unit="sigma")
    equilibration_time: float = param(100.0, lo=0.0, hi=1e6, doc="WCA equilibration at T_init",
                                      unit="t0")
    init_temperature: float = param(1.0, lo=0.0, hi=100.0, lo_open=True,
                                    doc="temperature of the WCA stage (the paper: 1)")
    steps: int = param(20000, lo=0, hi=10**9, doc="sheared steps after equilibration")
    rebuild_rule: str = param("adaptive", choices=("affine", "profile", "adaptive"),
                              doc="Verlet-list rebuild test: displacements against the affine flow "
                              "gamma-dot z (affine), or against the streaming profile measured at "
                              "each build with one skin (profile) or skins by speed (adaptive, the "
                              "fastest measured by md bench with skin 0.5); all exact")
    impose_profile: bool = param(False, doc="add the linear profile gamma-dot z e_y at the switch "
                                 "(false: the paper's start, shear enters through the boundary only)")

    @property
    def start(self) -> str:
        """Which start protocol runs: ``boundary-driven`` (the paper's, Sec. II B: after the WCA
        stage only the sheared boundary is switched on) or ``imposed-profile``."""
        return "imposed-profile" if self.impose_profile else "boundary-driven"

    @property
    def box_length(self) -> float:
        return (self.N / self.density) ** (1.0 / 3.0)

    def _check(self):
        L = self.box_length
        need = 2.0 * (self.cutoff + self.skin)
        if L < need:
            raise ParameterError("N", self.N, f"a box of length >= 2 (cutoff + skin) = {need:g}"
                                 f" at density {self.density:g}, i.e. N >= "
                                 f"{int(self.density * need**3) + 1}",
                                 f"box length {L:.3g} is below the minimum-image limit")
