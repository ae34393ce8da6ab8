"""Energy of a gas particle above an FCC wall of the dense phase (paper Appendix B, Fig. fcc).

The wall is a rigid, unrelaxed, semi-infinite FCC crystal of number density ``density``
(lattice constant a = (4 / n)^(1/3)), cut along a (100) or (111) plane. A gas particle at
lateral position (x, y) and height h above the top layer interacts with every wall particle
closer than r_c through the truncated LJ potential of Eq. (LJ). For each lateral site the
height is relaxed (the particle sits at the minimum of E(x, y, h) over h). Two energies are
reported per face:

* ``binding``: -E at the most stable site (hollow), the energy to desorb the particle from its
  trap into the gas (the "activation energy from the most stable trapped configuration" of the
  paper's Appendix B, read literally);
* ``hop_barrier``: E(bridge) - E(hollow), the saddle between adjacent hollow sites, the energy
  to slide along the wall.

``activation_table`` lists both for a range of densities; docs/analysis.md says which density
and face reproduce Delta E ~ 3.5 eps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from md.core.pair import lj_pair
from powdershear import ParameterError, check_choice, check_real

__all__ = ["FCCWall", "SiteEnergy", "activation_table", "bulk_lattice_energy"]

FACES = ("100", "111")
QUANTITIES = ("binding", "hop_barrier", "top_barrier", "bridge_binding", "top_binding")


def _lj(r2: np.ndarray, cutoff: float) -> float:
    m = r2 < cutoff * cutoff
    return float(np.sum(lj_pair(r2[m])[0]))


@dataclass(frozen=True)
class SiteEnergy:
    site: str
    x: float
    y: float
    height: float
    energy: float


class FCCWall:
    """A semi-infinite FCC crystal below z = 0 with its top layer at z = 0.

    Parameters: ``density`` n* of the crystal, ``face`` '100' or '111', ``cutoff`` r_c.
    ``nn`` is the nearest-neighbour distance a / sqrt(2); in-plane coordinates have the
    origin on a surface atom.
    """

    def __init__(self, density: float = 1.0, face: str = "111", cutoff: float = 3.0):
        self.density = check_real("density", density, 0.3, 2.0)
        self.face = check_choice("face", face, FACES)
        self.cutoff = check_real("cutoff", cutoff, 1.2, 6.0)
        self.a = (4.0 / self.density) ** (1.0 / 3.0)
        self.nn = self.a / math.sqrt(2.0)
        self.atoms = self._build()

    # ---- lattice ------------------------------------------------------------------------
    def _build(self) -> np.ndarray:
        a, rc, d = self.a, self.cutoff, self.nn
        reach = rc + 2.0 * d  # lateral margin around the surface unit cell
        pts = []
        if self.face == "100":
            dz = a / 2.0
            nlayers = int(rc / dz) + 2
            m = int(reach / d) + 2
            i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="ij")
            base = np.stack([i.ravel() * d, j.ravel() * d], axis=1)
            for k in range(nlayers):
                shift = 0.5 * d if k % 2 else 0.0  # ABAB stacking: the next layer sits in hollows
                xy = base + shift
                pts.append(np.column_stack([xy, np.full(len(xy), -k * dz)]))
        else:
            dz = a / math.sqrt(3.0)
            nlayers = int(rc / dz) + 2
            a1 = np.array([d, 0.0])
            a2 = np.array([0.5 * d, 0.5 * math.sqrt(3.0) * d])
            m = int(reach / d) + 3
            i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="ij")
            base = i.ravel()[:, None] * a1 + j.ravel()[:, None] * a2
            # ABC stacking going down: layer k is shifted by k (a1 + a2) / 3
            for k in range(nlayers):
                xy = base + (k % 3) * (a1 + a2) / 3.0
                pts.append(np.column_stack([xy, np.full(len(xy), -k * dz)]))
        return np.concatenate(pts)

    def sites(self) -> dict[str, tuple[float, float]]:
        """Lateral positions of the high-symmetry sites of the face."""
        d = self.nn
        if self.face == "100":
            return {"top": (0.0, 0.0), "bridge": (0.5 * d, 0.0), "hollow": (0.5 * d, 0.5 * d)}
        a1 = np.array([d, 0.0])
        a2 = np.array([0.5 * d, 0.5 * math.sqrt(3.0) * d])
        fcc = (a1 + a2) * 2.0 / 3.0  # above a third-layer atom (layer k = 2 is shifted by 2/3)
        hcp = (a1 + a2) / 3.0  # above a second-layer atom
        bridge = 0.5 * a1
        return {"top": (0.0, 0.0), "bridge": tuple(bridge), "hollow-fcc": tuple(fcc),
                "hollow-hcp": tuple(hcp)}

    # ---- energies -------------------------------------------------------------------------
    def energy(self, x: float, y: float, h: float) -> float:
        """E(x, y, h) = sum over wall particles within r_c of U_LJ (Eq. LJ)."""
        if not h > 0.3:
            raise ParameterError("h", h, "> 0.3 sigma above the top layer")
        r2 = np.sum((self.atoms - np.array([x, y, h])) ** 2, axis=1)
        return _lj(r2, self.cutoff)

    def relaxed(self, x: float, y: float, site: str = "") -> SiteEnergy:
        """min over h of E(x, y, h): the energy of the particle held at (x, y)."""
        hs = np.linspace(0.4, 2.5, 85)
        es = np.array([self.energy(x, y, h) for h in hs])
        k = int(np.argmin(es))
        lo, hi = hs[max(k - 1, 0)], hs[min(k + 1, len(hs) - 1)]
        r = minimize_scalar(lambda h: self.energy(x, y, h), bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-9})
        return SiteEnergy(site, float(x), float(y), float(r.x), float(r.fun))

    def site_energies(self) -> dict[str, SiteEnergy]:
        return {name: self.relaxed(x, y, name) for name, (x, y) in self.sites().items()}

    def activation(self) -> dict:
        """Binding energy at the most stable site and the hop barrier through the bridge."""
        se = self.site_energies()
        hollows = {k: v for k, v in se.items() if k.startswith("hollow")}
        best = min(hollows.values(), key=lambda s: s.energy)
        return {"density": self.density, "face": self.face, "lattice_constant": self.a,
                "sites": {k: {"height": v.height, "energy": v.energy} for k, v in se.items()},
                "most_stable": best.site, "binding": -best.energy,
                "hop_barrier": se["bridge"].energy - best.energy,
                "top_barrier": se["top"].energy - best.energy,
                "bridge_binding": -se["bridge"].energy, "top_binding": -se["top"].energy}

    def relaxed_map(self, n: int = 24) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """min_h E over an n x n grid of the surface unit cell (x, y, E)."""
        d = self.nn
        u = np.linspace(0.0, 1.0, n, endpoint=False)
        if self.face == "100":
            X, Y = np.meshgrid(u * d, u * d, indexing="ij")
        else:
            U, V = np.meshgrid(u, u, indexing="ij")
            X = U * d + V * 0.5 * d
            Y = V * 0.5 * math.sqrt(3.0) * d
        E = np.array([[self.relaxed(X[i, j], Y[i, j]).energy for j in range(n)] for i in range(n)])
        return X, Y, E


def bulk_lattice_energy(density: float, cutoff: float = 3.0) -> float:
    """Energy of one particle inside a perfect FCC crystal, sum over neighbours within r_c
    (a check of the lattice construction: every wall energy is a partial sum of this)."""
    n = check_real("density", density, 0.3, 2.0)
    a = (4.0 / n) ** (1.0 / 3.0)
    m = int(cutoff / a) + 2
    r = np.arange(-m, m + 1)
    I, J, K = np.meshgrid(r, r, r, indexing="ij")
    cells = np.stack([I.ravel(), J.ravel(), K.ravel()], axis=1).astype(float)
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    pts = (cells[:, None, :] + basis[None, :, :]).reshape(-1, 3) * a
    r2 = np.sum(pts**2, axis=1)
    r2 = r2[r2 > 1e-12]
    return _lj(r2, cutoff)


def activation_table(densities=(0.8, 0.9, 1.0, 1.05, 1.1), faces=FACES, cutoff: float = 3.0) -> list:
    return [FCCWall(n, f, cutoff).activation() for n in densities for f in faces]


def density_for(target: float = 3.5, face: str = "111", quantity: str = "binding",
                lo: float = 0.35, hi: float = 1.3, cutoff: float = 3.0) -> float | None:
    """The crystal density at which ``quantity`` (binding, hop_barrier or top_barrier) equals
    ``target``, by bisection on [lo, hi]; None if it does not cross there."""
    from scipy.optimize import brentq

    check_choice("quantity", quantity, QUANTITIES)
    f = lambda n: FCCWall(n, face, cutoff).activation()[quantity] - target
    flo, fhi = f(lo), f(hi)
    if flo * fhi > 0:
        return None
    return float(brentq(lambda n: f(n), lo, hi, xtol=1e-4))
