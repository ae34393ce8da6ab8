"""Phase classifier (md.analysis.phases) on synthetic configurations of the nine patterns of the
paper's Fig. steady, with random Lees-Edwards offsets and random translations."""

import zlib

import numpy as np
import pytest

from md.analysis import NotComputedError, phases
from md.analysis.phases import (
    PHASES,
    PhaseClassifier,
    classify,
    components,
    otsu_threshold,
)
from md.analysis.synthetic import PATTERN_SHAPES, pattern_frame
from md.core.frame import Frame
from md.jobs._bench_classifier import bench_classifier, flood_fill_components
from powdershear import ParameterError


@pytest.mark.parametrize("pattern", list(PATTERN_SHAPES))
def test_nine_patterns_with_shift_and_translation(pattern):
    rng = np.random.default_rng(zlib.crc32(pattern.encode()))  # deterministic per pattern
    for trial in range(2):
        L = 16.0
        delta = rng.uniform(-L / 2, L / 2)
        center = rng.uniform(-L / 2, L / 2, 3)
        f = pattern_frame(pattern, L=L, delta=delta, center=center, seed=trial, fraction=0.2)
        r = classify(f, variants=trial == 0)
        assert r.label == pattern, (trial, delta, center, r.reason, r.variants)
        assert r.confidence >= 0.6
        assert r.label in PHASES


def test_lees_edwards_matters():
    # a cylinder along x lying on the z boundary with delta = L/2: across the boundary it
    # continues shifted by L/2 in y. A plain periodic analysis (delta ignored) joins the wrong
    # halves and sees something else.
    L = 16.0
    f = pattern_frame("cylinder", L=L, delta=L / 2, center=(0.0, 3.0, 7.9), fraction=0.2, seed=3)
    assert classify(f).label == "cylinder"
    naive = Frame(f.positions, f.velocities, L, shear_offset=0.0)
    assert classify(naive).label != "cylinder"


def test_wrap_rank_of_simple_masks():
    M = 8
    m = np.zeros((M, M, M), bool)
    m[2:4, 2:4, 2:4] = True
    assert components(m, 0.0)[0]["rank"] == 0
    m[:] = False
    m[:, 3:5, 3:5] = True  # a rod along x
    c = components(m, 0.0)[0]
    assert c["rank"] == 1 and c["size"] == 4 * M
    m[:] = False
    m[:, :, 3:5] = True  # a slab normal to z
    assert components(m, 2.5)[0]["rank"] == 2
    assert components(~m, 2.5)[0]["rank"] == 2


def test_otsu_separates_two_modes():
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.normal(0.05, 0.01, 700), rng.normal(0.8, 0.05, 300)])
    t = otsu_threshold(v)
    assert 0.1 < t < 0.65


def test_classifier_accumulates_and_raises_before_compute():
    pc = PhaseClassifier(variants=False)
    with pytest.raises(NotComputedError):
        _ = pc.labels
    for s in range(2):
        pc.compute(pattern_frame("droplet+gas", seed=s, fraction=0.2))
    assert pc.labels == ["droplet+gas"] * 2 and pc.majority == ("droplet+gas", 1.0)
    pc.compute(pattern_frame("plate", seed=0), reset=True)
    assert pc.frames == 1 and pc.label == "plate"


def test_bad_input():
    f = pattern_frame("uniform", L=12.0, n_dense=0.3)
    with pytest.raises(ParameterError):
        classify(f, cell=-1.0)
    with pytest.raises(ParameterError):
        classify(np.zeros((5, 3)))


# ---- compiled labelling against the pure-Python flood fill --------------------------------------
def _same_components(mask, s):
    new, ref = components(mask, s), flood_fill_components(mask, s)
    assert len(new) == len(ref)
    for a, b in zip(new, ref, strict=True):
        assert (a["size"], a["rank"], a["wraps"]) == (b["size"], b["rank"], b["wraps"])
        assert np.array_equal(a["cells"], b["cells"])  # same BFS order, cell for cell
    return new


@pytest.mark.parametrize("M", [5, 8, 11])
def test_compiled_components_equal_flood_fill_on_random_masks(M):
    # random masks near the percolation threshold: many components, loops across every face;
    # offsets integer, half-integer (rounding ties), negative and larger than the box
    rng = np.random.default_rng(M)
    for s in (0.0, 2.5, -3.5, 1.3, M + 0.7, -2 * M - 0.25):
        for p in (0.25, 0.5, 0.75):
            m = rng.uniform(size=(M, M, M)) < p
            _same_components(m, s)
            _same_components(~m, s)


@pytest.mark.parametrize("pattern", ["droplet", "cylinder", "plate", "inverse-cylinder", "inverse-droplet",
                                     "droplet+gas", "plate+gas"])
def test_compiled_classifier_equals_flood_fill_across_corners(pattern, monkeypatch):
    # shapes centred on a periodic corner and on the Lees-Edwards boundary with non-zero offsets
    L = 12.0
    for k, (delta, center) in enumerate([(3.7, (L / 2, L / 2, L / 2)), (-5.5, (0.0, L / 2, L / 2 - 0.3)),
                                         (L / 2, (L / 2 - 0.1, 0.0, L / 2))]):
        f = pattern_frame(pattern, L=L, delta=delta, center=center, seed=k, fraction=0.2)
        new = classify(f).to_dict()
        with monkeypatch.context() as mp:
            mp.setattr(phases, "components", flood_fill_components)
            ref = classify(f).to_dict()
        assert new == ref
        assert new["phase"] == pattern, (delta, center, new["reason"])
        rho, _, M, s = phases.density_grid(f)
        dense = rho > phases.otsu_threshold(rho)
        _same_components(dense, s)
        _same_components(~dense, s)


def test_cell_counts_match_numpy_histogram():
    f = pattern_frame("droplet+gas", L=12.0, delta=2.0, seed=5, fraction=0.2)
    L = f.box_length
    for M in (4, 7, 13):
        idx = np.floor((f.positions + 0.5 * L) / L * M).astype(int) % M
        ref = np.zeros((M, M, M))
        np.add.at(ref, (idx[:, 0], idx[:, 1], idx[:, 2]), 1.0)
        assert np.array_equal(phases._cell_counts(f.positions, L, M), ref)


@pytest.mark.parametrize("pattern, shape, delta, kind, axis", [
    ("plate+gas", "plate-z", 5.3, "normal", "z"),
    ("plate", "plate-x", -6.1, "normal", "x"),
    ("plate", "plate-y", 0.0, "normal", "y"),
    ("cylinder+gas", "cylinder-x", 4.0, "axis", "x"),
    ("cylinder", "cylinder-y", -3.7, "axis", "y"),
    ("inverse-cylinder", "cylinder-y", 2.2, "axis", "y"),
    ("droplet+gas", "sphere", 1.0, None, None),
])
def test_orientation_of_plates_and_cylinders(pattern, shape, delta, kind, axis):
    # the plate's normal and the cylinder's (or the hole's) axis, from the lattice vectors the
    # largest region wraps, in a sheared box with an offset
    L = 16.0
    f = pattern_frame(pattern, L=L, delta=delta, center=(1.3, -2.0, 0.7), fraction=0.25, seed=2,
                      shape=shape)
    r = classify(f, variants=False)
    assert r.label == pattern, r.reason
    o = phases.orientation(r, L, delta)
    assert (o["kind"], o["axis"]) == (kind, axis)
    if kind is not None:
        assert o["alignment"] > 0.9 and abs(np.linalg.norm(o["vector"]) - 1) < 1e-12


@pytest.mark.parametrize("pattern, shape, delta, leaning", [
    ("plate+gas", "plate-z", 5.3, "slab normal to z"),
    ("plate", "plate-x", -6.1, "slab normal to x"),
    ("plate", "plate-y", 0.0, "slab normal to y"),
    ("cylinder+gas", "cylinder-x", 4.0, "tube along x"),
    ("cylinder", "cylinder-y", -3.7, "tube along y"),
    ("inverse-cylinder", "cylinder-y", 2.2, "tube along y"),
    ("droplet+gas", "sphere", 1.0, "isotropic"),
    ("inverse-droplet", "sphere", -2.0, "isotropic"),
    ("uniform", None, 3.0, "none"),
])
def test_density_modes_lean_to_the_shape(pattern, shape, delta, leaning):
    # the longest density modes along the three lattice directions of the sheared box name the
    # shape without any thresholding of the density (so also for frames the classifier calls
    # unclear)
    f = pattern_frame(pattern, L=16.0, delta=delta, center=(1.3, -2.0, 0.7), fraction=0.25,
                      seed=2, shape=shape)
    m = phases.density_modes(f)
    assert m["leaning"] == leaning, m
    assert m["noise"] == pytest.approx(phases.MODE_NOISE / np.sqrt(len(f.positions)))


def test_density_mode_of_a_sheared_slab_is_lees_edwards_periodic():
    # a density wave exp(i k (y - delta z / L)) is periodic in the sheared box; the amplitude of
    # particles placed with that wave is the wave's, for any offset, and shifting every particle
    # by a lattice vector (0, delta, L) leaves all three amplitudes unchanged
    rng = np.random.default_rng(11)
    L, N, amp = 12.0, 40000, 0.4
    for delta in (0.0, 3.1, -5.5):
        x, z = rng.uniform(-L / 2, L / 2, (2, 4 * N))
        s = rng.uniform(-L / 2, L / 2, 4 * N)  # s = y - delta z / L, accepted with 1 + 2 amp cos
        keep = rng.uniform(0, 1 + 2 * amp, 4 * N) < 1 + 2 * amp * np.cos(2 * np.pi * s / L)
        pos = np.column_stack([x, s + delta * z / L, z])[keep][:N]
        f = Frame(positions=pos, velocities=np.zeros_like(pos), box_length=L, shear_offset=delta)
        m = phases.density_modes(f)["amplitudes"]
        # <exp(i k s)> = amp / (1) for the density 1 + 2 amp cos(k s): 5 sigma of N samples
        assert abs(m["y"] - amp) < 5 / np.sqrt(N) and m["x"] < 5 / np.sqrt(N) and m["z"] < 5 / np.sqrt(N)
        moved = Frame(positions=pos + np.array([0.0, delta, L]), velocities=np.zeros_like(pos),
                      box_length=L, shear_offset=delta)
        m2 = phases.density_modes(moved)["amplitudes"]
        assert all(abs(m2[a] - m[a]) < 1e-9 for a in "xyz")


def test_classifier_bench_times_the_real_code_against_its_baselines():
    # the bench calls the library's own functions (nothing is patched) and checks the compiled
    # components against the flood fill on the frame's grid
    (row,) = bench_classifier(sizes=(3000,), repeats=1, old_repeats=1)
    assert row["same"] and row["label"] == "plate+gas"
    assert row["classify_seconds"] > 0 and row["flood_fill_seconds"] > 0 and row["speedup"] > 0
    assert row["counts_seconds"] > 0 and row["add_at_seconds"] > 0
    assert phases.components is not flood_fill_components
