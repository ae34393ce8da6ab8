"""FCC wall energies (md.physics.fcc, paper Appendix B): a lattice-sum identity against the bulk crystal,
periodicity, the cutoff, and the site ordering."""

import math

import numpy as np
import pytest

from md.physics.fcc import FCCWall, bulk_lattice_energy
from powdershear import ParameterError


def _inplane_sum(face, d, cutoff=3.0):
    m = int(cutoff / d) + 2
    i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="ij")
    if face == "100":
        x, y = i * d, j * d
    else:
        x, y = i * d + 0.5 * j * d, 0.5 * math.sqrt(3) * j * d
    r2 = (x**2 + y**2).ravel()
    r2 = r2[(r2 > 1e-12) & (r2 < cutoff**2)]
    return float(np.sum(4 * (r2**-6 - r2**-3)))


@pytest.mark.parametrize("face", ["100", "111"])
@pytest.mark.parametrize("density", [0.8, 1.0915])
def test_half_crystal_identity(face, density):
    # a site of the next layer sees the half crystal below; bulk = 2 * half + its own layer
    w = FCCWall(density, face)
    if face == "100":
        x, y, h = 0.5 * w.nn, 0.5 * w.nn, w.a / 2
    else:
        (x, y), h = w.sites()["hollow-fcc"], w.a / math.sqrt(3)
    half = w.energy(x, y, h)
    assert abs(bulk_lattice_energy(density) - (2 * half + _inplane_sum(face, w.nn))) < 1e-9


@pytest.mark.parametrize("face", ["100", "111"])
def test_periodic_and_cutoff(face):
    w = FCCWall(1.0, face)
    a1 = np.array([w.nn, 0.0])
    a2 = np.array([0.0, w.nn]) if face == "100" else np.array([0.5 * w.nn, 0.5 * math.sqrt(3) * w.nn])
    p = np.array([0.13, 0.37])
    e0 = w.energy(*p, 1.1)
    for t in (a1, a2, a1 - a2):
        assert abs(w.energy(*(p + t), 1.1) - e0) < 1e-12
    assert w.energy(*p, 3.0001) == 0.0


@pytest.mark.parametrize("face", ["100", "111"])
def test_site_ordering_and_map(face):
    w = FCCWall(0.9, face)
    act = w.activation()
    s = act["sites"]
    hollow = s[act["most_stable"]]["energy"]
    assert hollow < s["bridge"]["energy"] < s["top"]["energy"] < 0
    # the relaxed map has its minimum at a hollow site and its maximum at the top site
    _, _, E = w.relaxed_map(8)
    assert abs(E.min() - hollow) < 0.05 * abs(hollow) and abs(E.max() - s["top"]["energy"]) < 1e-6


def test_bad_input():
    with pytest.raises(ParameterError):
        FCCWall(1.0, "110")
    with pytest.raises(ParameterError):
        FCCWall(-1.0)
