# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # The steady patterns of Table I (a)-(i) (paper Sec. III A, Fig. steady)
#
# Nine state points (n*, gamma-dot*, zeta*) of the paper's Table I, each with the pattern the
# paper found: uniform, droplet/cylinder/plate coexisting with gas, isolated
# droplet/cylinder/plate, inverse cylinder, inverse droplet.
#
# 1. The classifier (`md.analysis.phases.classify`) is checked on synthetic configurations of
#    each pattern with a known answer (`md.analysis.synthetic.pattern_frame`).
# 2. Each preset `table1-a` .. `table1-i` is run with the MD engine (`md.jobs.patterns.
#    run_pattern`: random placement, WCA equilibration, LJ + dashpot under Lees-Edwards shear)
#    and its frames are classified; snapshots are rendered (`md.analysis.render.snapshot`).
#
# Small (default): N = 300 and a run of 1 t0: this only exercises the chain (the patterns need
# hundreds of t0 to form, so the small labels are mostly "uniform" and are not compared with
# the paper). Full (`POWDERSHEAR_FULL=1`): N = 10^4 (the paper's), WCA 100 t0, 200 t0 of shear,
# about a day on 2 cores; the same as
# `python -m md patterns --N 10000 --equilibration 100 --time 200 --dir notebooks/out/patterns`.

# %%
import _nbutil as nb
import matplotlib.pyplot as plt
import numpy as np

from md.analysis.phases import PHASES, classify
from md.analysis.synthetic import PATTERN_SHAPES, pattern_frame
from md.jobs.patterns import expected_label, run_pattern
from md.scene import TABLE1, MDScene

SMALL = nb.SMALL
PRESETS = [f"table1-{k}" for k in TABLE1]
if SMALL:
    MD = dict(N=300, time_units=1.0, equilibration_time=0.5, frames=2)
    SEEDS_SYNTH = (0, 1)
else:
    MD = dict(N=10_000, time_units=200.0, equilibration_time=100.0, frames=20)
    SEEDS_SYNTH = (0, 1, 2, 3, 4)
print(f"size: {'small' if SMALL else 'full'}; MD settings {MD}")

# %% [markdown]
# ## The classifier on synthetic patterns
#
# Poisson points at n = 0.8 inside the dense region and 0.04 in the gas (0 outside for the
# isolated and inverse patterns), box L = 16, with volume fractions typical of each shape
# (spheres 0.15, cylinders 0.25, plates 0.35; a sphere of fraction 0.35 nearly touches its
# periodic images and is no longer an isolated droplet or bubble).

# %%
FRACTION = {"sphere": 0.15, "cylinder-x": 0.25, "cylinder-y": 0.25, "plate-z": 0.35, "uniform": 0.5}
synth = {}
frames_synth = {}
for pattern, (shape, _, _) in PATTERN_SHAPES.items():
    labels = []
    for s in SEEDS_SYNTH:
        f = pattern_frame(pattern, fraction=FRACTION[shape], seed=s)
        labels.append(classify(f, variants=False).label)
        frames_synth.setdefault(pattern, f)
    synth[pattern] = labels
    print(f"{pattern:17s} -> {labels}")
for pattern, labels in synth.items():
    nb.check(all(lab == pattern for lab in labels), "classifier recovers the synthetic pattern",
             pattern=pattern, labels=labels)

fig, axs = plt.subplots(3, 3, figsize=(9, 9))
for ax, (pattern, f) in zip(axs.ravel(), frames_synth.items(), strict=True):
    r = f.positions
    sel = np.abs(r[:, 0]) < 2.0  # a slab |x| < 2: the y-z plane, flow y horizontal
    ax.scatter(r[sel, 1], r[sel, 2], s=2, c="k", linewidths=0)
    ax.set_title(f"{pattern}\n-> {synth[pattern][0]}", fontsize=9)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
fig.suptitle("synthetic patterns (slab |x| < 2; y horizontal, z vertical) and their labels")
nb.savefig(fig, "02_classifier_synthetic.png")

# %% [markdown]
# ## MD runs of Table I (a)-(i)

# %%
results = {}
outdir = nb.OUT / "patterns"
for preset in PRESETS:
    res = run_pattern(preset, seed=0, out=outdir, progress=nb.PROGRESS, **MD)
    results[preset] = res
    print(f"{preset}: n* = {res['scene'].density:.4g}, L = {res['box_length']:.2f}, "
          f"{res['steps']} steps in {res['wall_seconds']:.1f} s -> {res['phase']} "
          f"(confidence {res['confidence']:.1f}; paper: {res['expected']})")

for preset, res in results.items():
    scene = MDScene.preset(preset)
    nb.check(res["phase"] in PHASES, "a valid label for every run", preset=preset, phase=res["phase"])
    nb.check(abs(res["box_length"] - (MD["N"] / scene.density) ** (1 / 3)) < 1e-9,
             "box of the preset's density", preset=preset, L=res["box_length"])
    nb.check(res["expected"] == TABLE1[preset[-1]][3] == expected_label(preset),
             "expected pattern is Table I's", preset=preset, expected=res["expected"])
    nb.check((outdir / f"{preset}.png").is_file(), "snapshot written", preset=preset)
matches = sum(r["match"] for r in results.values())
print(f"{matches} of {len(results)} runs show the paper's pattern at this size")
if not SMALL:  # at the paper's size the patterns must be reproduced
    nb.check(matches >= 7, "Table I reproduced at full size (at least 7 of 9 patterns)", matches=matches)

fig, axs = plt.subplots(9, 1, figsize=(10, 26))
for ax, (preset, res) in zip(axs, results.items(), strict=True):
    img = plt.imread(outdir / f"{preset}.png")
    ax.imshow(img)
    ax.set_axis_off()
    ax.set_title(f"{preset}: {res['phase']} (paper: {res['expected']})", fontsize=10,
                 color="k" if res["match"] else "tab:red")
fig.suptitle(f"Table I at N = {MD['N']}, {MD['time_units']:g} t0 of shear")
nb.savefig(fig, "02_patterns_md.png", dpi=100)

nb.record(synthetic=synth, md={p: {k: r[k] for k in ("phase", "expected", "confidence", "labels",
                                                     "N", "steps", "wall_seconds", "match")}
                               for p, r in results.items()}, matches=matches, settings=MD)
nb.write_summary("02_patterns")
