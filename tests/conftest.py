"""Shared fixtures. Small systems only; slow physics checks carry @pytest.mark.slow."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_cli(package: str, *args: str, timeout: float = 600, env=None):
    """Run ``python -m package args`` in a subprocess; return CompletedProcess (text)."""
    e = dict(os.environ)
    e.update(env or {})
    e.setdefault("CI", "true")
    return subprocess.run([sys.executable, "-m", package, *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=e, stdin=subprocess.DEVNULL)


@pytest.fixture
def cli():
    return run_cli
