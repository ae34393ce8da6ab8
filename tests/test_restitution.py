"""Head-on two-body collision (md.physics.restitution): exact limits, a first-order identity, agreement
between the event-driven integration and velocity-Verlet, and the command line."""

import json
import math

import pytest

from md.physics.restitution import (
    FIG1_SPEEDS,
    first_order_loss,
    restitution_coefficient,
    restitution_verlet,
)
from powdershear import ParameterError


def test_elastic_without_dashpot():
    for v in (0.3, 1.0, 3.0):
        c = restitution_coefficient(0.0, v)
        assert abs(c.e - 1.0) < 1e-9 and abs(c.e_contact - 1.0) < 1e-9


def test_slow_pair_turns_before_contact_and_is_elastic():
    # v_inf^2 < -2 U(r_c) / m_r: the turning point lies outside sigma, where no dashpot acts
    u_rc = 4 * (3.0**-12 - 3.0**-6)
    v_crit = math.sqrt(-2 * u_rc / 0.5)
    c = restitution_coefficient(3.0, 0.9 * v_crit)
    assert not c.touched and c.e == 1.0 and c.min_distance > 1.0
    c = restitution_coefficient(3.0, 1.1 * v_crit)
    assert c.touched and c.e < 1.0 and c.min_distance < 1.0


def test_energy_bookkeeping_between_definitions():
    # outside sigma energy is conserved: v_out(inf)^2 - v_out(sigma)^2 = v_in(inf)^2 - v_in(sigma)^2
    c = restitution_coefficient(1.0, 1.0)
    lhs = c.speed_out**2 - c.speed_contact_out**2
    rhs = c.speed**2 - c.speed_contact_in**2
    assert abs(lhs - rhs) < 1e-12
    assert c.e > c.e_contact  # the attraction adds the same energy to both legs


def test_first_order_in_zeta():
    # (1 - e_contact^2) / zeta -> the dashpot work on the undamped orbit, with an O(zeta) error
    slope = first_order_loss(1.0)
    d1 = abs((1 - restitution_coefficient(0.02, 1.0).e_contact ** 2) / 0.02 - slope)
    d2 = abs((1 - restitution_coefficient(0.01, 1.0).e_contact ** 2) / 0.01 - slope)
    assert d2 < 0.6 * d1 and d2 < 1e-2 * slope


def test_monotone_in_zeta_and_speed():
    es = [restitution_coefficient(z, 1.0).e for z in (0.1, 0.5, 1.0, 2.0, 3.2)]
    assert all(a > b for a, b in zip(es, es[1:], strict=False))
    e1, e2 = (restitution_coefficient(1.0, v).e for v in FIG1_SPEEDS)
    assert e1 > e2


def test_velocity_verlet_converges_to_event_driven():
    ref = restitution_coefficient(1.0, 1.0).e
    assert abs(restitution_verlet(1.0, 1.0, 1e-4) - ref) < 2e-3


def test_bad_input():
    for kw in ({"zeta": -1.0, "speed": 1.0}, {"zeta": 1.0, "speed": 0.0},
               {"zeta": float("nan"), "speed": 1.0}):
        with pytest.raises(ParameterError):
            restitution_coefficient(**kw)


def test_cli(cli):
    r = cli("md", "restitution", "--zeta", "1", "--speed", "1", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert abs(d["e"] - restitution_coefficient(1.0, 1.0).e) < 1e-12
    r = cli("md", "restitution", "--zeta", "-1", "--json")
    assert r.returncode == 2 and "zeta" in r.stderr and "Traceback" not in r.stderr
