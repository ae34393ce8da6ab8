"""The grid of a phase-diagram sweep and its result files (:mod:`md.jobs.sweep` runs it).

A sweep is the product of the axes (n*, gamma-dot*, zeta*) times the initial-velocity seeds, on
top of a base scene (:class:`SweepGrid`). Every run has a deterministic result file
``DIR/runs/<point>-<scene hash>/seed<k>.json`` (:func:`result_path`), a complete record or none
(:func:`load_result`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from md.scene import MDScene
from powdershear import ParameterError, check_int, check_real, check_seed, to_jsonable, toolkit_version

__all__ = ["PHASES", "HEATING", "VERDICTS", "RESULT_KEYS", "SweepGrid", "parse_axis", "scene_hash",
           "point_key", "result_path", "load_result", "make_record"]

#: The nine steady patterns of the paper (Fig. steady (a)-(i)) and "unclear".
PHASES = ("uniform", "droplet+gas", "cylinder+gas", "plate+gas", "droplet", "cylinder", "plate",
          "inverse-cylinder", "inverse-droplet", "unclear")
#: The verdict of a run without a steady state (md.jobs.settle: it blew up on every rung of
#: its ladder of time steps, the gas heating past what the smallest step resolves).
HEATING = "heating"
#: What a task may return as a record's phase.
VERDICTS = (*PHASES, HEATING)

#: Keys every complete result file has.
RESULT_KEYS = ("status", "phase", "point", "seed", "scene", "summary", "message",
               "toolkit_version", "timings", "created", "complete")


# --------------------------------------------------------------------------------------------
# the grid
# --------------------------------------------------------------------------------------------
def parse_axis(name: str, text: str | float | Sequence[float], log_range: bool = True,
               lo: float = 0.0, hi: float = math.inf, lo_open: bool = False) -> tuple[float, ...]:
    """Values of one axis of the grid.

    ``"0.1,0.3"`` is a comma list of values; ``"start:stop:count"`` (when ``log_range``) is
    ``count`` values evenly spaced in log10 from 10^start to 10^stop, as on the paper's axes
    (``"-2:0:5"`` gives 10^-2, 10^-1.5, ..., 10^0). Each value must lie in [lo, hi].
    """
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        vals = [float(text)]
    elif isinstance(text, str):
        s = text.strip()
        if log_range and s.count(":") == 2:
            try:
                a, b, c = s.split(":")
                start, stop, count = float(a), float(b), int(c)
            except ValueError:
                raise ParameterError(name, text, "start:stop:count in log10 (e.g. -2:0:5)") from None
            check_real(f"{name} start (log10)", start, -20, 20)
            check_real(f"{name} stop (log10)", stop, -20, 20)
            check_int(f"{name} count", count, 1, 10000)
            vals = [float(10.0**x) for x in np.linspace(start, stop, count)]
        else:
            try:
                vals = [float(v) for v in s.split(",") if v.strip()]
            except ValueError:
                form = "a comma list of numbers" + (" or start:stop:count in log10" if log_range else "")
                raise ParameterError(name, text, form) from None
    else:
        vals = [float(v) for v in text]
    if not vals:
        raise ParameterError(name, text, "at least one value")
    out = []
    for v in vals:
        out.append(check_real(name, v, lo, None if math.isinf(hi) else hi, lo_open=lo_open))
    if len(set(out)) != len(out):
        raise ParameterError(name, text, "distinct values", "a value is repeated")
    return tuple(out)


@dataclass(frozen=True)
class SweepGrid:
    """The product grid of state points times seeds, on top of a base scene.

    ``densities``, ``shear_rates``, ``dissipations``: the axes (n*, gamma-dot*, zeta*);
    ``seeds``: the initial-velocity seeds run at every point; ``base``: the MDScene whose other
    fields (N, steps, dt, boundary, ...) every run shares.
    """

    densities: tuple[float, ...]
    shear_rates: tuple[float, ...]
    dissipations: tuple[float, ...]
    seeds: tuple[int, ...]
    base: MDScene = dataclasses.field(default_factory=MDScene)

    def __post_init__(self):
        for name in ("densities", "shear_rates", "dissipations"):
            vals = tuple(float(v) for v in getattr(self, name))
            if not vals:
                raise ParameterError(name, vals, "at least one value")
            object.__setattr__(self, name, vals)
        seeds = tuple(check_seed("seeds", s) for s in self.seeds)
        if not seeds or len(set(seeds)) != len(seeds):
            raise ParameterError("seeds", self.seeds, "at least one seed, all distinct")
        object.__setattr__(self, "seeds", seeds)
        if not isinstance(self.base, MDScene):
            raise ParameterError("base", self.base, "an MDScene")
        self.scenes()  # validates every point (e.g. the minimum-image limit)

    def points(self) -> list[tuple[float, float, float]]:
        return [(n, g, z) for n in self.densities for g in self.shear_rates for z in self.dissipations]

    def scenes(self) -> list[MDScene]:
        return [self.base.replace(density=n, shear_rate=g, dissipation=z) for n, g, z in self.points()]

    def runs(self) -> list[tuple[MDScene, int]]:
        """Every (scene, seed) of the sweep, in a deterministic order."""
        return [(s, k) for s in self.scenes() for k in self.seeds]

    def to_dict(self) -> dict:
        return {"densities": list(self.densities), "shear_rates": list(self.shear_rates),
                "dissipations": list(self.dissipations), "seeds": list(self.seeds),
                "base": self.base.to_dict()}


# --------------------------------------------------------------------------------------------
# deterministic paths and result files
# --------------------------------------------------------------------------------------------
def scene_hash(scene: MDScene) -> str:
    """First 10 hex digits of the SHA-256 of the scene's canonical JSON."""
    text = json.dumps(to_jsonable(scene.to_dict()), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def point_key(scene: MDScene) -> str:
    """Folder name of a state point: readable values plus the hash of the whole scene."""
    return (f"n{scene.density:.6g}_g{scene.shear_rate:.6g}_z{scene.dissipation:.6g}"
            f"-{scene_hash(scene)}")


def result_path(out: str | os.PathLike, scene: MDScene, seed: int) -> Path:
    """``out/runs/<point_key>/seed<k>.json``; the run's own files go in ``.../seed<k>/``."""
    return Path(out) / "runs" / point_key(scene) / f"seed{int(seed)}.json"


def load_result(path: str | os.PathLike, scene: MDScene | None = None,
                seed: int | None = None) -> dict | None:
    """The record in ``path`` if it is complete (and of this scene and seed), else None."""
    try:
        rec = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(rec, dict) or any(k not in rec for k in RESULT_KEYS) or rec["complete"] is not True:
        return None
    if rec["status"] not in ("done", "failed"):
        return None
    if scene is not None and rec["scene"] != to_jsonable(scene.to_dict()):
        return None
    if seed is not None and rec["seed"] != int(seed):
        return None
    return rec


def make_record(scene: MDScene, seed: int, status: str, phase: str | None, summary: Any,
            message: str, seconds: float, host: str = "") -> dict:
    return {
        "status": status,
        "phase": phase,
        "point": {"density": scene.density, "shear_rate": scene.shear_rate,
                  "dissipation": scene.dissipation},
        "seed": int(seed),
        "scene": scene.to_dict(),
        "summary": summary,
        "message": message,
        "toolkit_version": toolkit_version(),
        "timings": {"run_seconds": seconds},
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "host": host or os.uname().nodename,
        "pid": os.getpid(),
        "complete": True,
    }
