"""Checkpoints that restart bit for bit and load without pickle.

Format (version 1): an ``.npz`` archive (``numpy.savez``, loaded with ``allow_pickle=False``, so
opening a file never runs code from it) with the float64/int64 arrays of the state and one
``header`` entry: the UTF-8 bytes of a JSON object with

* ``magic`` = ``"powdershear-md-checkpoint"`` and ``format_version`` = 1,
* ``scene_toml`` (the full MDScene), ``seed``, ``step``, ``initial`` (how the configuration
  was made: ``random`` or the name of a given one; absent in older files, read as ``random``),
  the scalars of the state, the numpy
  ``rng`` state, and
* ``checksum``: SHA-256 over the names, dtypes, shapes and bytes of every array in sorted order
  and over the JSON of the scalars.

A truncated, foreign or corrupted file raises :class:`powdershear.ParameterError` naming the
file. The arrays are stored in the engine's current (cell-sorted) order with the forces of the
last step; the engine rebuilds its neighbour list when it saves and when it loads, so both runs
sum forces in the same order afterwards (md/engine/simulation.py).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import numpy as np

from md.scene import MDScene
from powdershear import ParameterError, atomic_savez, toolkit_version

__all__ = ["save_checkpoint", "load_checkpoint", "MAGIC", "FORMAT_VERSION"]

MAGIC = "powdershear-md-checkpoint"
FORMAT_VERSION = 1
_VALID = "a powdershear MD checkpoint (.npz written by Simulation.save_checkpoint)"


def _checksum(arrays: dict, scalars: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    h.update(json.dumps(scalars, sort_keys=True).encode())
    return h.hexdigest()


def save_checkpoint(sim, path) -> Path:
    """Write ``sim.state`` to ``path`` atomically (temporary file, fsync, rename)."""
    st = sim.state
    arrays = {k: np.ascontiguousarray(v) for k, v in st["arrays"].items()}
    scalars = {k: (float(v) if isinstance(v, float) else int(v)) for k, v in st["scalars"].items()}
    header = {
        "magic": MAGIC,
        "format_version": FORMAT_VERSION,
        "toolkit_version": toolkit_version(),
        "scene_toml": sim.scene.to_toml(),
        "seed": sim.seed,
        "step": sim.step,
        "initial": getattr(sim, "initial", "random"),
        "scalars": scalars,
        "rng": st["rng"],
        "checksum": _checksum(arrays, scalars),
    }
    raw = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    return atomic_savez(path, header=raw, **arrays)


def load_checkpoint(path) -> dict:
    """Read and verify a checkpoint; returns {scene, seed, step, arrays, scalars, rng, path}."""
    p = Path(path)
    if p.is_dir():
        raise ParameterError("checkpoint", str(path), _VALID, "a folder, not a file")
    if not p.is_file():
        raise ParameterError("checkpoint", str(path), _VALID, "no such file")
    try:
        with np.load(p, allow_pickle=False) as z:
            if "header" not in z.files:
                raise ParameterError("checkpoint", str(path), _VALID, "no header: a foreign file")
            arrays = {k: z[k] for k in z.files if k != "header"}
            header_bytes = z["header"].tobytes()
    except ParameterError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as e:
        raise ParameterError("checkpoint", str(path), _VALID,
                             f"unreadable (truncated or not an npz archive): {e}") from None
    try:
        header = json.loads(header_bytes.decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ParameterError("checkpoint", str(path), _VALID, "header is not JSON") from None
    if not isinstance(header, dict) or header.get("magic") != MAGIC:
        raise ParameterError("checkpoint", str(path), _VALID, "wrong magic string: a foreign file")
    if header.get("format_version") != FORMAT_VERSION:
        raise ParameterError("checkpoint", str(path), _VALID,
                             f"format version {header.get('format_version')!r}, this toolkit "
                             f"reads {FORMAT_VERSION}")
    if _checksum(arrays, header["scalars"]) != header.get("checksum"):
        raise ParameterError("checkpoint", str(path), _VALID, "checksum mismatch: corrupted")
    import tomllib

    scene = MDScene.from_dict(tomllib.loads(header["scene_toml"]), source=str(path))
    rng = header["rng"]
    return {"scene": scene, "seed": int(header["seed"]), "step": int(header["step"]),
            "arrays": arrays, "scalars": header["scalars"], "rng": rng, "path": str(p),
            "header": header}
