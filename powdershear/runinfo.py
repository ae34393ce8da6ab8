"""What every saved result carries: the toolkit version, the scene, the seed, timings; timers and
progress bars."""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Iterable, Mapping
from typing import Any

from powdershear.jsonfiles import to_jsonable
from powdershear.version import toolkit_version

__all__ = [
    "Timer",
    "progress",
    "result_metadata",
    "set_quiet",
]


def result_metadata(scene: Any = None, seed: int | None = None,
                    timings: Mapping[str, float] | None = None, **extra) -> dict[str, Any]:
    """What every saved result carries: scene, toolkit version, seed, timings, platform."""
    import numpy as np

    meta = {
        "toolkit_version": toolkit_version(),
        "scene": to_jsonable(scene) if scene is not None else None,
        "seed": seed,
        "timings": dict(timings or {}),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }
    meta.update(extra)
    return meta


class Timer:
    """``with Timer() as t: ...; t.seconds``"""

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.seconds = float("nan")
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0
        return False


_QUIET = False


def set_quiet(flag: bool) -> None:
    """Silence progress bars (``--json``: stdout carries one JSON object and nothing else)."""
    global _QUIET
    _QUIET = bool(flag)


def progress(iterable: Iterable | None = None, total: int | None = None, desc: str = "",
             enabled: bool | None = None):
    """A tqdm bar on a terminal; silent under ``--json``, in CI and when stderr is not a tty."""
    from tqdm.auto import tqdm

    if enabled is None:
        enabled = (not _QUIET) and sys.stderr.isatty() and not os.environ.get("CI")
    return tqdm(iterable, total=total, desc=desc, disable=not enabled, leave=False)


