"""The OpenMP wait policy set before a runtime starts (md/core/omp.py)."""

import os

from md.core import omp


def test_bounded_spin_when_no_policy_is_set(monkeypatch):
    for k in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "KMP_BLOCKTIME"):
        monkeypatch.delenv(k, raising=False)
    omp.set_wait_policy()
    assert os.environ["GOMP_SPINCOUNT"] == str(omp.SPINCOUNT)
    assert os.environ["KMP_BLOCKTIME"] == "0"
    assert "OMP_WAIT_POLICY" not in os.environ


def test_a_policy_the_user_set_wins(monkeypatch):
    for k in ("GOMP_SPINCOUNT", "KMP_BLOCKTIME"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    omp.set_wait_policy()
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    assert "GOMP_SPINCOUNT" not in os.environ and "KMP_BLOCKTIME" not in os.environ


def test_a_spin_count_the_user_set_is_kept(monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.setenv("GOMP_SPINCOUNT", "500")
    omp.set_wait_policy()
    assert os.environ["GOMP_SPINCOUNT"] == "500"
