"""The phase-diagram figure of a sweep (paper Fig. phasediagram).

One panel per density n*, axes log10 gamma-dot* (horizontal) and log10 zeta* (vertical), one
marker per state point with the paper's symbol for its steady pattern (caption of Fig.
phasediagram), and a cross where the seeds of one point disagree (the initial-velocity
dependence of Sec. III A). Points whose runs all failed are drawn as small grey dots; a point
with a run that reached its cap unsettled is drawn in grey (its last label's marker, hollow);
a point whose every run heats without bound (md.jobs.settle.HEATING) is an orange star.
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from md.jobs.settle import HEATING
from md.jobs.sweep import point_phases
from md.jobs.sweep_grid import load_result
from powdershear import atomic_write_bytes

__all__ = ["MARKERS", "VARIES", "UNSETTLED", "plot_phase_diagram", "points_from_dir"]

#: pattern -> (matplotlib marker, colour, filled), from the caption of Fig. phasediagram.
#: "black filled triangles" of the inverse droplet is read as upward triangles (the only black
#: filled triangle not yet taken); see docs/sweeps.md.
MARKERS: dict[str, tuple[str, str, bool]] = {
    "uniform": ("o", "red", True),
    "droplet+gas": ("o", "blue", False),
    "cylinder+gas": ("^", "blue", True),
    "plate+gas": ("s", "blue", False),
    "droplet": ("D", "black", False),
    "cylinder": ("^", "black", False),
    "plate": ("s", "black", True),
    "inverse-cylinder": ("v", "black", True),
    "inverse-droplet": ("^", "black", True),
    "unclear": ("$?$", "grey", True),
    # not a pattern of the paper: every seed blew up down the ladder of time steps
    HEATING: ("*", "darkorange", True),
}
#: the marker of a point whose seeds disagree
VARIES = ("x", "black", True)


#: prefix of the verdict of a point with a run that reached its cap unsettled (md.jobs.settle);
#: drawn in grey with the marker of its last label, never as a phase
UNSETTLED = "unsettled:"


def _style(phase: str | None) -> dict:
    if phase is None:
        return dict(marker=".", color="lightgrey", facecolors="lightgrey", s=30)
    if phase.startswith(UNSETTLED):
        marker = MARKERS.get(phase[len(UNSETTLED):], MARKERS["unclear"])[0]
        return dict(marker=marker, edgecolors="darkgrey", facecolors="none", s=45, linewidths=1.0)
    marker, color, filled = VARIES if phase == "varies" else MARKERS.get(phase, MARKERS["unclear"])
    if marker == "x":
        return dict(marker=marker, color=color, s=60, linewidths=1.5)
    return dict(marker=marker, edgecolors=color, facecolors=color if filled else "none", s=60,
                linewidths=1.2)


def points_from_dir(out: str | os.PathLike) -> list[dict]:
    """Per-point verdicts from every complete result file under ``out/runs``."""

    entries = []
    for p in sorted(Path(out).glob("runs/*/seed*.json")):
        rec = load_result(p)
        if rec is None:
            continue
        entries.append(dict(rec["point"], seed=rec["seed"], status=rec["status"],
                            phase=rec["phase"]))
    return point_phases(entries)


def plot_phase_diagram(points: Sequence[Mapping], path: str | os.PathLike | None = None,
                       title: str = "") -> bytes:
    """Draw the figure from ``points`` (as :func:`md.jobs.sweep.point_phases` gives) and return PNG
    bytes; write them atomically to ``path`` when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    densities = sorted({float(p["density"]) for p in points})
    ncol = max(1, len(densities))
    fig, axes = plt.subplots(1, ncol, figsize=(3.6 * ncol + 2.2, 3.6), squeeze=False)
    used = set()
    for ax, n in zip(axes[0], densities, strict=True):
        for p in points:
            if float(p["density"]) != n or p["shear_rate"] <= 0 or p["dissipation"] <= 0:
                continue
            ph = p.get("phase")
            used.add(ph)
            ax.scatter([math.log10(p["shear_rate"])], [math.log10(p["dissipation"])], **_style(ph))
        ax.set_title(f"$n^*={n:g}$")
        ax.set_xlabel(r"$\log_{10}\dot\gamma^*$")
        ax.margins(0.15)
    axes[0][0].set_ylabel(r"$\log_{10}\zeta^*$")
    handles = []
    if any(isinstance(u, str) and u.startswith(UNSETTLED) for u in used):
        used.add(UNSETTLED + "unclear")
    for name in [*MARKERS, "varies", UNSETTLED + "unclear", None]:
        if name not in used:
            continue
        st = _style(name)
        marker = st["marker"]
        face = st.get("facecolors", st.get("color"))
        edge = st.get("edgecolors", st.get("color"))
        label = {"varies": "depends on seed", None: "failed",
                 HEATING: "heats without bound",
                 UNSETTLED + "unclear": "unsettled at the cap (grey)"}.get(name, name)
        handles.append(Line2D([], [], linestyle="", marker=marker, markersize=7,
                              markerfacecolor=face, markeredgecolor=edge, color=edge, label=label))
    if handles:
        fig.legend(handles=handles, loc="center right", fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1 - 2.0 / (3.6 * ncol + 2.2), 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    data = buf.getvalue()
    if path is not None:
        atomic_write_bytes(path, data)
    return data


def _main(argv=None) -> int:  # python -m md.jobs.phase_diagram DIR [PNG]
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print("usage: python -m md.jobs.phase_diagram DIR [PNG]", file=sys.stderr)
        return 2
    png = args[1] if len(args) > 1 else str(Path(args[0]) / "phase_diagram.png")
    pts = points_from_dir(args[0])
    plot_phase_diagram(pts, png)
    print(json.dumps({"figure": png, "points": len(pts)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
