"""Timing of the phase classifier (md.analysis.phases.classify, five variants per frame): the
compiled labelling against the pure-Python flood fill it replaced, side by side in one run.

``bench_classifier`` returns one row per size; ``main`` prints them as a table. The frames are
synthetic (md.analysis.synthetic.pattern_frame) at the density of Table I (about 0.3 sigma^-3),
with a non-zero Lees-Edwards offset. The baseline swaps in the reference flood fill
(``phases._components_reference``) and the ``np.add.at`` cell histogram; the grid cache shared
by the variants stays, so the baseline is, if anything, faster than the old code.
"""

from __future__ import annotations

import math
import statistics
import time
from unittest import mock

import numpy as np

from md.analysis import phases
from md.analysis.synthetic import pattern_frame

__all__ = ["bench_classifier", "main"]

TARGET_SECONDS = {10_000: 0.020, 100_000: 0.200}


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


def bench_classifier(sizes=(10_000, 100_000), pattern: str = "plate+gas", repeats: int = 7,
                     old_repeats: int = 3, old_budget: float = 30.0, delta_fraction: float = 0.17,
                     seed: int = 1) -> list[dict]:
    """One row per size: {N, box_length, cells_per_side, pattern, old_seconds, new_seconds,
    old_cpu_seconds, new_cpu_seconds, speedup, target_seconds, label_old, label_new, same,
    repeats, old_repeats} (median seconds per classified frame, wall and CPU). The baseline stops
    repeating once ``old_budget`` seconds are spent."""
    rows = []
    for n in sizes:
        # n_dense 0.8 in 35 % of the volume, gas 0.04 elsewhere: 0.306 sigma^-3 on average
        L = (n / (0.35 * 0.8 + 0.65 * 0.04)) ** (1 / 3)
        f = pattern_frame(pattern, L=L, delta=delta_fraction * L, center=(0.3 * L, 0.1, 0.45 * L),
                          seed=seed)
        new = phases.classify(f)  # warm-up (numba cache load)
        t_new, c_new, n_new = _median_seconds(lambda f=f: phases.classify(f), repeats)
        with mock.patch.object(phases, "components", phases._components_reference), \
                mock.patch.object(phases, "_cell_counts", _cell_counts_add_at):
            old = phases.classify(f)
            t_old, c_old, n_old = _median_seconds(lambda f=f: phases.classify(f), old_repeats,
                                                  old_budget)
        rows.append({"N": f.N, "box_length": L, "cells_per_side": new.details["cells_per_side"],
                     "pattern": pattern, "old_seconds": t_old, "new_seconds": t_new,
                     "old_cpu_seconds": c_old, "new_cpu_seconds": c_new,
                     "speedup": t_old / t_new, "target_seconds": TARGET_SECONDS.get(n),
                     "label_old": old.label, "label_new": new.label,
                     "same": old.to_dict() == new.to_dict(), "repeats": n_new,
                     "old_repeats": n_old})
    return rows


def table(rows: list[dict]) -> str:
    lines = [f"{'N':>7} {'M':>3} {'pattern':>12} {'old [ms]':>9} {'new [ms]':>9} {'speedup':>8} "
             f"{'old cpu':>9} {'new cpu':>8} {'target':>7} {'labels (old/new)':>26} same"]
    for r in rows:
        tgt = f"{r['target_seconds'] * 1e3:.0f}" if r["target_seconds"] else "-"
        lines.append(f"{r['N']:>7} {r['cells_per_side']:>3} {r['pattern']:>12} "
                     f"{r['old_seconds'] * 1e3:>9.1f} {r['new_seconds'] * 1e3:>9.1f} "
                     f"{r['speedup']:>8.1f} {r['old_cpu_seconds'] * 1e3:>9.1f} "
                     f"{r['new_cpu_seconds'] * 1e3:>8.1f} {tgt:>7} "
                     f"{r['label_old'] + '/' + r['label_new']:>26} {'yes' if r['same'] else 'NO'}")
    return "\n".join(lines)


def main(sizes=(10_000, 100_000), patterns=("plate+gas", "cylinder+gas", "droplet+gas"),
         repeats: int = 7, old_repeats: int = 3, old_budget: float = 30.0) -> list[dict]:
    """Print the table (milliseconds per frame, medians; 'cpu' = process time) and return rows."""
    rows = []
    for pattern in patterns:
        rows += bench_classifier(sizes, pattern, repeats, old_repeats, old_budget)
    print("phase classifier (5 variants per frame): old = pure-Python flood fill, new = compiled "
          "labelling; medians, wall and CPU milliseconds per frame")
    print(table(rows))
    return rows


if __name__ == "__main__":
    main()
