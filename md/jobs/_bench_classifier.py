"""Timing of the phase classifier (md.analysis.phases.classify, five variants per frame) and of
its two compiled steps against naive baselines that live here, side by side in one run.

``bench_classifier`` returns one row per size; ``main`` prints them as a table. The frames are
synthetic (md.analysis.synthetic.pattern_frame) at the density of Table I (about 0.3 sigma^-3),
with a non-zero Lees-Edwards offset. Per frame:

* the whole classifier, as the analyses call it;
* the connected components (``phases.components``, compiled) of the frame's dense and dilute
  cells against :func:`flood_fill_components`, a pure-Python flood fill with a deque that
  returns the same components, cell order and wrap vectors included;
* the cell histogram (``md.analysis._kernels.cell_counts``, compiled) against ``np.add.at``.
"""

from __future__ import annotations

import math
import statistics
import time
from collections import deque

import numpy as np

from md.analysis import phases
from md.analysis._kernels import cell_counts
from md.analysis.synthetic import pattern_frame

__all__ = ["bench_classifier", "flood_fill_components", "main", "table"]

#: per-frame time of the whole classifier aimed at [s]
TARGET_SECONDS = {10_000: 0.020, 100_000: 0.200}

_FACES = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


def flood_fill_components(mask: np.ndarray, s: float) -> list[dict]:
    """:func:`md.analysis.phases.components` in pure Python: a breadth-first flood fill with a
    deque over the face neighbours of a boolean M^3 grid in the Lees-Edwards box (across the z
    boundary the neighbour is the cell at y -+ ``s``, rounded, the rounding carried in the
    unwrapped position).

    Parameters
    ----------
    mask : numpy.ndarray
        Boolean grid of shape (M, M, M).
    s : float
        The Lees-Edwards offset in cells.

    Returns
    -------
    list of dict
        Largest first: ``size``, ``rank`` (of the wrap vectors), ``wraps`` (up to six integer
        lattice vectors, sorted), ``cells`` (flat indices in the order visited).
    """
    M = mask.shape[0]
    seen = np.full(mask.shape, False)
    pos = np.zeros(mask.shape + (3,))
    out = []
    for start in np.flatnonzero(mask):
        i0 = np.unravel_index(start, mask.shape)
        if seen[i0]:
            continue
        seen[i0] = True
        pos[i0] = i0
        q = deque([i0])
        cells = [start]
        wraps = set()
        while q:
            ix, iy, iz = q.popleft()
            U = pos[ix, iy, iz]
            for dx, dy, dz in _FACES:
                jx, jy, jz = ix + dx, iy + dy, iz + dz
                extra_y = 0.0
                if jz == M or jz == -1:
                    sign = 1 if jz == M else -1
                    jz = jz % M
                    t = iy - sign * s  # the cell at y - delta (above) or y + delta (below)
                    jy = int(round(t))
                    extra_y = jy - t
                    jy %= M
                jx %= M
                jy %= M
                if not mask[jx, jy, jz]:
                    continue
                Unew = U + np.array([dx, dy, dz], float) + np.array([0.0, extra_y, 0.0])
                if not seen[jx, jy, jz]:
                    seen[jx, jy, jz] = True
                    pos[jx, jy, jz] = Unew
                    q.append((jx, jy, jz))
                    cells.append(np.ravel_multi_index((jx, jy, jz), mask.shape))
                else:
                    W = Unew - pos[jx, jy, jz]
                    k = round(W[2] / M)
                    j = round((W[1] - k * s) / M)
                    i = round(W[0] / M)
                    if (i, j, k) != (0, 0, 0):
                        wraps.add((i, j, k))
        wl = sorted(wraps)
        rank = int(np.linalg.matrix_rank(np.array(wl, float), tol=0.5)) if wl else 0
        out.append({"size": len(cells), "rank": rank, "wraps": wl[:6], "cells": np.array(cells)})
    out.sort(key=lambda c: -c["size"])
    return out


def _cell_counts_add_at(positions, L, M):
    idx = np.floor((positions + 0.5 * L) / L * M).astype(int) % M
    counts = np.zeros((M, M, M))
    np.add.at(counts, (idx[:, 0], idx[:, 1], idx[:, 2]), 1.0)
    return counts


def _median_seconds(fn, repeats: int, budget: float = math.inf) -> tuple[float, float, int]:
    """(median wall seconds, median CPU seconds, repeats done) of ``fn()``; stops early once
    ``budget`` seconds are spent (after at least one call)."""
    wall, cpu = [], []
    t_start = time.perf_counter()
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        if time.perf_counter() - t_start > budget:
            break
    return statistics.median(wall), statistics.median(cpu), len(wall)


def _same(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(
        (x["size"], x["rank"], x["wraps"]) == (y["size"], y["rank"], y["wraps"])
        and np.array_equal(x["cells"], y["cells"]) for x, y in zip(a, b, strict=True))


def bench_classifier(sizes=(10_000, 100_000), pattern: str = "plate+gas", repeats: int = 7,
                     old_repeats: int = 3, old_budget: float = 30.0, delta_fraction: float = 0.17,
                     seed: int = 1) -> list[dict]:
    """One row per size, median seconds per frame (wall and CPU).

    Parameters
    ----------
    sizes : sequence of int
        Particle numbers of the synthetic frames.
    pattern : str
        The pattern of :func:`md.analysis.synthetic.pattern_frame`.
    repeats, old_repeats : int
        Timed calls of the compiled code and of the baselines.
    old_budget : float
        The baselines stop repeating once this many seconds are spent.
    delta_fraction : float
        Lees-Edwards offset as a fraction of the box length.
    seed : int
        Seed of the synthetic frame.

    Returns
    -------
    list of dict
        ``N``, ``box_length``, ``cells_per_side``, ``pattern``, ``label``, ``classify_seconds``,
        ``classify_cpu_seconds``, ``target_seconds``, ``components_seconds`` and
        ``flood_fill_seconds`` (both masks of one grid), ``counts_seconds`` and
        ``add_at_seconds``, ``speedup`` (flood fill over compiled components), ``same`` (the
        compiled components equal the flood fill's), ``repeats``, ``old_repeats``.
    """
    rows = []
    for n in sizes:
        # n_dense 0.8 in 35 % of the volume, gas 0.04 elsewhere: 0.306 sigma^-3 on average
        L = (n / (0.35 * 0.8 + 0.65 * 0.04)) ** (1 / 3)
        f = pattern_frame(pattern, L=L, delta=delta_fraction * L, center=(0.3 * L, 0.1, 0.45 * L),
                          seed=seed)
        res = phases.classify(f)  # warm-up (numba cache load)
        t_cls, c_cls, n_cls = _median_seconds(lambda f=f: phases.classify(f), repeats)
        rho, _, M, s = phases.density_grid(f)
        dense = rho > phases.otsu_threshold(rho)
        masks = (dense, ~dense)
        t_cmp, _, _ = _median_seconds(lambda ms=masks, s=s: [phases.components(m, s) for m in ms],
                                      repeats)
        t_ff, _, n_ff = _median_seconds(
            lambda ms=masks, s=s: [flood_fill_components(m, s) for m in ms], old_repeats, old_budget)
        same = all(_same(phases.components(m, s), flood_fill_components(m, s)) for m in masks)
        pos = np.ascontiguousarray(f.positions, dtype=float)
        t_cnt, _, _ = _median_seconds(lambda p=pos, L=L, M=M: cell_counts(p, float(L), int(M)), repeats)
        t_add, _, _ = _median_seconds(lambda p=pos, L=L, M=M: _cell_counts_add_at(p, L, M),
                                      old_repeats, old_budget)
        rows.append({"N": f.N, "box_length": L, "cells_per_side": res.details["cells_per_side"],
                     "pattern": pattern, "label": res.label, "classify_seconds": t_cls,
                     "classify_cpu_seconds": c_cls, "target_seconds": TARGET_SECONDS.get(n),
                     "components_seconds": t_cmp, "flood_fill_seconds": t_ff,
                     "counts_seconds": t_cnt, "add_at_seconds": t_add,
                     "speedup": t_ff / t_cmp, "same": bool(same), "repeats": n_cls,
                     "old_repeats": n_ff})
    return rows


def table(rows: list[dict]) -> str:
    """The rows of :func:`bench_classifier` as a text table (milliseconds per frame)."""
    lines = [f"{'N':>7} {'M':>3} {'pattern':>12} {'classify':>9} {'cpu':>7} {'target':>7} "
             f"{'components':>10} {'flood fill':>10} {'speedup':>8} {'counts':>7} {'add.at':>7} "
             f"{'label':>14} same"]
    for r in rows:
        tgt = f"{r['target_seconds'] * 1e3:.0f}" if r["target_seconds"] else "-"
        lines.append(f"{r['N']:>7} {r['cells_per_side']:>3} {r['pattern']:>12} "
                     f"{r['classify_seconds'] * 1e3:>9.1f} {r['classify_cpu_seconds'] * 1e3:>7.1f} "
                     f"{tgt:>7} {r['components_seconds'] * 1e3:>10.2f} "
                     f"{r['flood_fill_seconds'] * 1e3:>10.1f} {r['speedup']:>8.1f} "
                     f"{r['counts_seconds'] * 1e3:>7.2f} {r['add_at_seconds'] * 1e3:>7.2f} "
                     f"{r['label']:>14} {'yes' if r['same'] else 'NO'}")
    return "\n".join(lines)


def main(sizes=(10_000, 100_000), patterns=("plate+gas", "cylinder+gas", "droplet+gas"),
         repeats: int = 7, old_repeats: int = 3, old_budget: float = 30.0) -> list[dict]:
    """Print the table (milliseconds per frame, medians) and return the rows."""
    rows = []
    for pattern in patterns:
        rows += bench_classifier(sizes, pattern, repeats, old_repeats, old_budget)
    print("phase classifier (5 variants per frame), and its compiled steps against pure-Python "
          "and NumPy baselines on the frame's grid; medians, milliseconds per frame")
    print(table(rows))
    return rows


if __name__ == "__main__":
    main()
