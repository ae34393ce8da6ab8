"""Classification of a configuration into the nine steady patterns of the paper's Fig. steady.

Labels: ``uniform``, ``droplet+gas``, ``cylinder+gas``, ``plate+gas``, ``droplet``,
``cylinder``, ``plate``, ``inverse-cylinder``, ``inverse-droplet``, or ``unclear`` with the
reason. The criterion (docs/phases.md), for one frame:

1. **Uniform?** Count particles in coarse cells of side ~L/4 (at least 2 sigma); the Fano
   factor F = var/mean is 1 for an ideal gas, below 1 for a dense liquid and >> 1 when the
   system is split into dense and dilute regions. F < ``fano_uniform`` (default 3) -> uniform.
2. **Density field.** Cell counts on an M^3 grid (cells of ~``cell`` sigma), smoothed by the
   binomial kernel [1, 2, 1]/4 along each axis; along z the wrapped neighbour layer is shifted
   by the Lees-Edwards offset (linear interpolation in y), so the field is that of the sheared
   periodic system. Dense cells: smoothed density above Otsu's threshold (the split that
   maximises the between-class variance).
3. **Topology.** Connected components (face neighbours; across the z boundary the neighbour is
   the cell at y - delta) of the dense and of the dilute cells. A breadth-first search carries
   the unwrapped position of each cell; reaching a cell again at another position gives a
   lattice vector of the sheared box (i a + j b + k c, c = (0, delta, L)) around which the
   component wraps. The rank of these vectors is the component's dimensionality: a droplet
   wraps 0 directions, a cylinder 1, a plate 2, a percolating matrix 3.
4. **Label** from the ranks (r_dense, r_dilute) of the largest components: (0, 3) droplet,
   (1, 3) cylinder, (2, 2) plate, (3, 1) inverse-cylinder, (3, 0) inverse-droplet; anything
   else is unclear (e.g. (3, 3) a bicontinuous or perforated structure). Droplet, cylinder and
   plate get ``+gas`` when the dilute phase (dilute cells not touching a dense cell) has a
   density above ``gas_density`` (default 0.01 sigma^-3). A plate also needs a liquid-like dense
   region: its cells' mean density at least :data:`LIQUID_DENSITY`, else the frame is unclear
   (the unsheared plug of the first t0 after the boundary-driven onset).
5. **Clarity.** The same steps are repeated with the threshold scaled by 0.8 and 1.25 and the
   cell size by 0.8 and 1.25; ``confidence`` is the fraction of these 5 analyses that give the
   label. ``margins`` lists how far each decisive number lies from its threshold (log ratios of
   F, of the gas density, the share of the dense cells in the largest component).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from md.analysis._common import Compute, as_frame
from md.analysis._kernels import _DIRS, cell_counts, label_components
from powdershear import ParameterError, check_real

__all__ = ["PHASES", "LIQUID_DENSITY", "PhaseResult", "PhaseClassifier", "classify", "density_grid",
           "components",
           "otsu_threshold", "orientation", "density_modes"]

PHASES = ("uniform", "droplet+gas", "cylinder+gas", "plate+gas", "droplet", "cylinder", "plate",
          "inverse-cylinder", "inverse-droplet", "unclear")

#: density (sigma^-3) the dense region of a plate must reach to be a liquid. Fixed before any run
#: was looked at: the critical density of the truncated LJ fluid is about 0.32 and its coexisting
#: liquid is denser than 0.5 below T ~ 1.1, while the plug that the boundary-driven start leaves
#: in the first t0 of shear is at the box's mean density (0.305 at the interface point).
LIQUID_DENSITY = 0.5

_SHAPE = {(0, 3): "droplet", (1, 3): "cylinder", (2, 2): "plate", (3, 1): "inverse-cylinder",
          (3, 0): "inverse-droplet"}


@dataclass
class PhaseResult:
    label: str
    reason: str
    confidence: float
    margins: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)
    variants: list = field(default_factory=list)

    def __str__(self):
        return self.label

    def to_dict(self) -> dict:
        return {"phase": self.label, "reason": self.reason, "confidence": self.confidence,
                "margins": self.margins, "details": self.details, "variants": self.variants}


# ---- density field ---------------------------------------------------------------------------
def _shift_y(layer: np.ndarray, t: float) -> np.ndarray:
    """out[:, iy] = layer[:, iy + t] (periodic, linear interpolation)."""
    f = math.floor(t)
    w = t - f
    a = np.roll(layer, -f, axis=1)
    b = np.roll(layer, -(f + 1), axis=1)
    return (1 - w) * a + w * b


def _smooth(c: np.ndarray, s: float) -> np.ndarray:
    out = (2 * c + np.roll(c, 1, 0) + np.roll(c, -1, 0)) / 4
    out = (2 * out + np.roll(out, 1, 1) + np.roll(out, -1, 1)) / 4
    up = np.roll(out, -1, 2)
    down = np.roll(out, 1, 2)
    M = c.shape[2]
    up[:, :, M - 1] = _shift_y(out[:, :, 0], -s)
    down[:, :, 0] = _shift_y(out[:, :, M - 1], s)
    return (2 * out + up + down) / 4


def _grid_size(L: float, cell: float) -> int:
    return int(min(max(round(L / cell), 4), 64))


def _cell_counts(positions: np.ndarray, L: float, M: int) -> np.ndarray:
    """Particles per cell of an M^3 grid over [-L/2, L/2)^3 (floats; exact integers)."""
    return cell_counts(np.ascontiguousarray(positions, dtype=float), float(L), int(M))


def density_grid(frame, cell: float = 1.6, smooth: bool = True):
    """(density on an M^3 grid [sigma^-3], raw counts, M, shift in cells) of a frame."""
    f = as_frame(frame)
    L = f.box_length
    M = _grid_size(L, cell)
    counts = _cell_counts(f.positions, L, M)
    s = (f.shear_offset / L) * M
    vol = (L / M) ** 3
    field_ = _smooth(counts, s) if smooth else counts
    return field_ / vol, counts, M, s


def otsu_threshold(values: np.ndarray, bins: int = 256) -> float:
    v = np.asarray(values, float).ravel()
    lo, hi = v.min(), v.max()
    if hi <= lo:
        return float(lo)
    h, e = np.histogram(v, bins=bins, range=(lo, hi))
    c = 0.5 * (e[1:] + e[:-1])
    w0 = np.cumsum(h)
    w1 = w0[-1] - w0
    m0 = np.cumsum(h * c)
    mt = m0[-1]
    with np.errstate(invalid="ignore", divide="ignore"):
        mu0 = m0 / w0
        mu1 = (mt - m0) / w1
        between = w0 * w1 * (mu0 - mu1) ** 2
    between = np.nan_to_num(between[:-1], nan=-1.0)
    best = np.flatnonzero(between >= between.max() * (1 - 1e-12))
    # a plateau of equal splits (empty bins between the modes): take its middle
    return float(0.5 * (e[best[0] + 1] + e[best[-1] + 1]))


def _rank(vectors: list[np.ndarray]) -> int:
    if not vectors:
        return 0
    A = np.array(vectors, dtype=float)
    return int(np.linalg.matrix_rank(A, tol=0.5))


def components(mask: np.ndarray, s: float) -> list[dict]:
    """Connected components of a boolean M^3 grid in the Lees-Edwards box (module docstring),
    largest first: {"size", "rank", "wraps" (integer lattice vectors), "cells" (flat indices)}.

    Compiled breadth-first search (md.analysis._kernels.label_components); the tests check it,
    cell order and wrap vectors included, against a pure-Python flood fill."""
    mask = np.ascontiguousarray(mask, dtype=np.bool_)
    if mask.ndim != 3 or len(set(mask.shape)) != 1:
        raise ParameterError("mask", f"shape {mask.shape}", "a boolean M x M x M grid")
    order, starts, wraps, wstarts = label_components(mask, float(s), _DIRS)
    sizes = np.diff(starts)
    out = []
    for c in np.argsort(-sizes, kind="stable"):
        w = wraps[wstarts[c]:wstarts[c + 1]]
        wl = sorted(tuple(int(a) for a in row) for row in w)
        out.append({"size": int(sizes[c]), "rank": _rank([np.array(v) for v in wl]), "wraps": wl[:6],
                    "cells": order[starts[c]:starts[c + 1]]})
    return out


def _fano(frame, L: float) -> float:
    f = as_frame(frame)
    K = max(2, min(int(L // 2.0), 4)) if L < 8 else 4
    counts = _cell_counts(f.positions, L, K)
    m = counts.mean()
    return float(counts.var(ddof=1) / m) if m > 0 else math.inf


def _erode_touching(dense: np.ndarray, s: float) -> np.ndarray:
    """Dilute cells that have no dense face neighbour (LE-aware along z)."""
    d = dense.astype(float)
    near = d.copy()
    for ax in (0, 1):
        near += np.roll(d, 1, ax) + np.roll(d, -1, ax)
    up = np.roll(d, -1, 2)
    down = np.roll(d, 1, 2)
    M = d.shape[2]
    up[:, :, M - 1] = _shift_y(d[:, :, 0], -s)
    down[:, :, 0] = _shift_y(d[:, :, M - 1], s)
    near += up + down
    return (~dense) & (near < 1e-9)


def _analyse(frame, cell: float, threshold_scale: float, fano_uniform: float, gas_density: float,
             fano: float, grids: dict | None = None) -> dict:
    """One analysis (steps 2-4); ``grids`` caches density_grid by grid size across variants."""
    f = as_frame(frame)
    L = f.box_length
    M = _grid_size(L, cell)
    if grids is None:
        grids = {}
    if M not in grids:
        grids[M] = density_grid(f, cell)
    rho, counts, M, s = grids[M]
    vol = (L / M) ** 3
    t = otsu_threshold(rho) * threshold_scale
    dense = rho > t
    res = {"cells_per_side": M, "threshold": t, "dense_fraction": float(dense.mean()), "fano": fano}
    if fano < fano_uniform:
        res.update(label="uniform", reason=f"Fano factor {fano:.3g} < {fano_uniform:g}: no "
                   "dense/dilute split on the scale L/4")
        return res
    if dense.all() or not dense.any():
        res.update(label="unclear", reason="the threshold leaves only one phase")
        return res
    cd = components(dense, s)
    cg = components(~dense, s)
    nd, ng = int(dense.sum()), int((~dense).sum())
    share_d = cd[0]["size"] / nd
    share_g = cg[0]["size"] / ng
    rd, rg = cd[0]["rank"], cg[0]["rank"]
    far = _erode_touching(dense, s)
    gas_cells = far if far.any() else ~dense
    n_gas = float(counts[gas_cells].sum() / (gas_cells.sum() * vol))
    res.update(rank_dense=rd, rank_dilute=rg, dense_components=len(cd), dilute_components=len(cg),
               largest_dense_share=share_d, largest_dilute_share=share_g, gas_density=n_gas,
               dense_density=float(counts[dense].sum() / (nd * vol)),
               wraps_dense=cd[0]["wraps"], wraps_dilute=cg[0]["wraps"])
    shape = _SHAPE.get((rd, rg))
    if shape is None:
        res.update(label="unclear", reason=f"largest dense region wraps {rd} and largest dilute "
                   f"region {rg} directions (no pattern of Fig. steady)")
        return res
    minority_share = share_g if shape.startswith("inverse") else share_d
    if minority_share < 0.5:
        what = "vacancy" if shape.startswith("inverse") else "dense"
        res.update(label="unclear", reason=f"fragmented: the largest {what} region holds only "
                   f"{minority_share:.0%} of the {what} cells ({len(cg) if what == 'vacancy' else len(cd)} "
                   "regions)")
        return res
    dense_density = res["dense_density"]
    if shape == "plate" and dense_density < LIQUID_DENSITY:
        res.update(label="unclear", reason=f"a plate-shaped dense region at density "
                   f"{dense_density:.3g} < {LIQUID_DENSITY:g}: not a liquid (an unsheared plug)")
        return res
    label = shape
    if shape in ("droplet", "cylinder", "plate") and n_gas > gas_density:
        label += "+gas"
    res.update(label=label, reason=f"dense region wraps {rd}, dilute region {rg} directions; "
               f"gas density {n_gas:.3g}")
    return res


def classify(frame, cell: float = 1.6, fano_uniform: float = 3.0, gas_density: float = 0.01,
             variants: bool = True) -> PhaseResult:
    """Label one configuration (module docstring); ``variants=False`` skips step 5."""
    f = as_frame(frame)
    cell = check_real("cell", cell, 0.5, f.box_length / 4)
    fano_uniform = check_real("fano_uniform", fano_uniform, 0.0, lo_open=True)
    gas_density = check_real("gas_density", gas_density, 0.0, lo_open=True)
    if f.N < 8:
        raise ParameterError("frame", f"N = {f.N}", "a configuration of >= 8 particles")
    fano = _fano(f, f.box_length)
    grids = {}
    main = _analyse(f, cell, 1.0, fano_uniform, gas_density, fano, grids)
    runs = [main]
    if variants:
        for cs, ts in ((1.0, 0.8), (1.0, 1.25), (0.8, 1.0), (1.25, 1.0)):
            c = min(max(cell * cs, 0.5), f.box_length / 4)
            runs.append(_analyse(f, c, ts, fano_uniform, gas_density, fano, grids))
    agree = sum(r["label"] == main["label"] for r in runs) / len(runs)
    margins = {"log_fano_over_threshold": math.log(fano / fano_uniform) if fano > 0 else -math.inf}
    if "gas_density" in main:
        g = main["gas_density"]
        margins["log_gas_over_threshold"] = math.log(g / gas_density) if g > 0 else -math.inf
        margins["largest_dense_share"] = main["largest_dense_share"]
        margins["largest_dilute_share"] = main["largest_dilute_share"]
    details = {k: v for k, v in main.items() if k not in ("label", "reason")}
    return PhaseResult(main["label"], main["reason"], agree, margins, details,
                       [r["label"] for r in runs])


_AXES = "xyz"


def orientation(result: PhaseResult, box_length: float, shear_offset: float = 0.0) -> dict:
    """How a classified pattern lies in the box: a plate's normal, a cylinder's axis (for the
    inverse patterns the hole's). From the lattice vectors i a + j b + k c (a = (L, 0, 0),
    b = (0, L, 0), c = (0, delta, L)) that the largest region wraps (step 3): a cylinder's axis
    is its wrap vector, a plate's normal the cross product of two independent ones.

    Returns {"shape", "kind" ("normal", "axis" or None), "axis" ("x", "y", "z": the Cartesian
    axis nearest the vector, or None), "vector" (unit, real space), "alignment" (|cosine| with
    that axis)}. Droplets, uniform and unclear frames have no orientation (kind None).
    """
    shape = result.label.split("+")[0]
    out = {"shape": shape, "kind": None, "axis": None, "vector": None, "alignment": None}
    if shape not in ("cylinder", "plate", "inverse-cylinder"):
        return out
    L = check_real("box_length", box_length, 0.0, lo_open=True)
    delta = check_real("shear_offset", shear_offset)
    key = "wraps_dilute" if shape == "inverse-cylinder" else "wraps_dense"
    lattice = np.array([[L, 0.0, 0.0], [0.0, L, 0.0], [0.0, delta, L]])
    vecs = [np.asarray(w, dtype=float) @ lattice for w in result.details.get(key, [])]
    vecs = [v for v in vecs if np.linalg.norm(v) > 0]
    if not vecs:
        return out
    v = min(vecs, key=np.linalg.norm)  # the shortest wrap: the primitive direction
    kind = "axis"
    if shape == "plate":
        kind, best = "normal", None
        for w in vecs:  # the second wrap most independent of the first
            c = np.cross(v, w)
            if best is None or np.linalg.norm(c) > np.linalg.norm(best):
                best = c
        if best is None or np.linalg.norm(best) < 1e-9 * L * L:
            return out
        v = best
    u = v / np.linalg.norm(v)
    if u[int(np.argmax(np.abs(u)))] < 0:
        u = -u
    k = int(np.argmax(np.abs(u)))
    out.update(kind=kind, axis=_AXES[k], vector=[float(x) for x in u], alignment=float(abs(u[k])))
    return out


#: a mode amplitude counts only above this many times 1/sqrt(N) (random positions give
#: Rayleigh-distributed amplitudes of scale 1/sqrt(2N): 5/sqrt(N) is ~7 of those)
MODE_NOISE = 5.0
#: a mode dominates another when its amplitude is at least this many times larger
MODE_DOMINANCE = 2.0


def density_modes(frame) -> dict:
    """Amplitudes of the longest-wavelength density modes along the three lattice directions,
    and the shape they lean to, for any frame (unclear ones included).

    a_x = |<exp(i k x)>|, a_y = |<exp(i k (y - delta z / L))>|, a_z = |<exp(i k z)>|, averages
    over the particles and k = 2 pi / L. These are the reciprocal vectors of the sheared lattice
    a = (L, 0, 0), b = (0, L, 0), c = (0, delta, L), so each mode is periodic under the
    Lees-Edwards images. A plate normal to z has a large a_z and small a_x and a_y. A cylinder
    along y has large a_x and a_z. A droplet, or a bicontinuous network without a preferred
    axis, has three comparable amplitudes. Random positions give amplitudes of order
    1/sqrt(N).

    Returns {"amplitudes": {"x", "y", "z"}, "noise": MODE_NOISE / sqrt(N), "leaning"}.
    ``leaning`` is decided with the amplitudes sorted a1 >= a2 >= a3:
    - "none" when a1 is below the noise level;
    - "slab normal to A" when a1 >= MODE_DOMINANCE a2;
    - "tube along A" when a2 >= MODE_DOMINANCE a3, A being the axis of a3;
    - "isotropic" otherwise.

    Only the three lattice directions are looked at, so a slab tilted away from all of them
    shows up as weak.
    """
    f = as_frame(frame)
    pos, L, delta = f.positions, f.box_length, f.shear_offset
    k = 2.0 * np.pi / L
    phases = {"x": k * pos[:, 0], "y": k * (pos[:, 1] - delta * pos[:, 2] / L), "z": k * pos[:, 2]}
    amp = {a: float(abs(np.exp(1j * ph).mean())) for a, ph in phases.items()}
    noise = MODE_NOISE / np.sqrt(len(pos))
    (a1, v1), (a2, _), (a3, ax3) = sorted(((v, a) for a, v in amp.items()), reverse=True)
    if a1 < noise:
        leaning = "none"
    elif a1 >= MODE_DOMINANCE * a2:
        leaning = f"slab normal to {v1}"
    elif a2 >= MODE_DOMINANCE * a3:
        leaning = f"tube along {ax3}"
    else:
        leaning = "isotropic"
    return {"amplitudes": amp, "noise": float(noise), "leaning": leaning}


class PhaseClassifier(Compute):
    """Per-frame labels accumulated over a trajectory (freud style).

    Results: ``labels`` (one per frame), ``confidences``, ``results`` (PhaseResult objects),
    ``label`` (the last frame's), ``majority`` (most frequent label and its share).
    """

    def __init__(self, cell: float = 1.6, fano_uniform: float = 3.0, gas_density: float = 0.01,
                 variants: bool = True):
        super().__init__()
        self.cell, self.fano_uniform, self.gas_density = cell, fano_uniform, gas_density
        self.variants = variants
        self._results = []

    def _reset(self):
        self._results = []

    def compute(self, system, reset: bool = False):
        if reset:
            self.reset()
        self._results.append(classify(system, self.cell, self.fano_uniform, self.gas_density,
                                      self.variants))
        self._frames += 1
        return self

    @property
    def results(self) -> list[PhaseResult]:
        self._need()
        return list(self._results)

    @property
    def labels(self) -> list[str]:
        self._need()
        return [r.label for r in self._results]

    @property
    def confidences(self) -> np.ndarray:
        self._need()
        return np.array([r.confidence for r in self._results])

    @property
    def label(self) -> str:
        self._need()
        return self._results[-1].label

    @property
    def majority(self) -> tuple[str, float]:
        self._need()
        labels = self.labels
        best = max(set(labels), key=labels.count)
        return best, labels.count(best) / len(labels)
