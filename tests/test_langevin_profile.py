"""Tracers in tabulated profiles (langevin.profile): exact local laws for uniform profiles."""

import numpy as np
import pytest

from langevin.profile import closure_tables, run_tracers


@pytest.mark.parametrize("beta", [0.0, 1.0])
def test_uniform_profiles_give_the_local_law(beta):
    # uniform n, T, no flow: positions stay uniform, the velocity law is the closure's local law
    # (beta = 1: Maxwellian with <u_y^2> = T; beta = 0: exp(-kappa |w|) with kappa^2 = 3/T, whose
    # <u_y^2> = 3/kappa^2 = T and <u_y^4> = 45/kappa^4, docs/analytic.md)
    s = np.linspace(-2, 2, 41)
    T = 1.5
    tabs = closure_tables(s, np.ones_like(s), np.zeros_like(s), np.full_like(s, T), np.full_like(s, T),
                          relaxation=2.0, drag_share=beta)
    run = run_tracers(tabs, tracers=4000, time_units=20.0, burn_time=2.0, dt=0.01, seed=3)
    smp = run["samples"][::25]  # samples 5 t0 apart: nearly independent
    v = smp[:, :, 1:].reshape(-1, 2)
    n = len(v)
    m2 = np.mean(v**2, axis=0)
    assert np.all(np.abs(m2 - T) < 5 * T * np.sqrt(2 / n) * 2), m2
    # the fourth moment tells the two laws apart: <u^4>/<u^2>^2 = 3 (Gaussian), 45/9 = 5 (2D
    # exponential); tolerance ~5 sigma of 4000 x 8 correlated samples
    k4 = np.mean(v**4, axis=0) / m2**2
    want = 3.0 if beta == 1.0 else 5.0
    assert np.all(np.abs(k4 - want) < 0.25 * want), k4
    z = smp[:, :, 0].ravel()
    hist, _ = np.histogram(z, bins=8, range=(-2, 2))
    assert np.all(np.abs(hist / hist.mean() - 1) < 0.1)
