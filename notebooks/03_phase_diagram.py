# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A coarse phase diagram (paper Sec. III A, Fig. phasediagram)
#
# The paper classifies the steady pattern of one MD run per state point (n*, gamma-dot*, zeta*)
# and initial-velocity seed, and draws one panel per density with log10 gamma-dot* across and
# log10 zeta* up. `md.jobs.sweep.run_sweep` runs such a grid as independent, resumable tasks (a Dask
# LocalCluster by default; every run's result is an atomic JSON file, so a second call only runs
# what is missing), and `md.jobs.phase_diagram.plot_phase_diagram` draws the figure with the
# paper's markers and a cross where the seeds of a point disagree.
#
# Small (default): one density, 2 x 2 points, one seed, N = 300 for 1 t0, in this process
# (`scheduler="synchronous"`): it exercises the chain and the resumption, not the physics.
# Full (`POWDERSHEAR_FULL=1`): the four densities of Table I, gamma-dot* in 10^-2..10^0 and
# zeta* in 10^-2..10^0.5 (5 x 6 points), two seeds, N = 2000 for 100 t0 on a LocalCluster of
# two workers -- a few days on 2 cores; the same as
# `python -m md sweep --density 0.0904,0.156,0.305,0.723 --shear-rate=-2:0:5 --dissipation=-2:0.5:6 --seeds 2 --N 2000 --steps 20000 --set equilibration_time=10 --out notebooks/out/sweep`
# (see `python -m md sweep --help` and docs/sweeps.md; a scheduler address spreads it over a
# cluster).

# %%
import json

import _nbutil as nb

from md.analysis.phases import PHASES
from md.jobs.phase_diagram import plot_phase_diagram, points_from_dir
from md.jobs.sweep import run_sweep
from md.jobs.sweep_grid import SweepGrid, parse_axis
from md.scene import MDScene

SMALL = nb.SMALL
if SMALL:
    grid = SweepGrid(densities=(0.305,), shear_rates=(10**-1, 10**-0.2),
                     dissipations=(10**-1, 10**0.2), seeds=(0,),
                     base=MDScene(N=300, steps=200, equilibration_time=0.5))
    SCHEDULER, WORKERS = "synchronous", 1
else:
    grid = SweepGrid(densities=(0.0904, 0.156, 0.305, 0.723),
                     shear_rates=parse_axis("shear_rate", "-2:0:5"),
                     dissipations=parse_axis("dissipation", "-2:0.5:6"), seeds=(0, 1),
                     base=MDScene(N=2000, steps=20000, equilibration_time=10.0))
    SCHEDULER, WORKERS = "local", 2
out = nb.OUT / "sweep"
print(f"size: {'small' if SMALL else 'full'}; {len(grid.points())} points x {len(grid.seeds)} seeds, "
      f"N = {grid.base.N}, {grid.base.steps} steps each; scheduler {SCHEDULER}")

# %% [markdown]
# ## Run (or resume) the sweep

# %%
res = run_sweep(grid, out, scheduler=SCHEDULER, workers=WORKERS, show_progress=nb.PROGRESS)
print("counts:", res["counts"], "timings:", res["timings"])
for p in res["points"]:
    print(f"  n* = {p['density']:.4g}, gamma-dot* = {p['shear_rate']:.3g}, zeta* = {p['dissipation']:.3g}"
          f" -> {p['phase']}")

n_runs = len(grid.runs())
nb.check(res["counts"]["total"] == n_runs and res["counts"]["failed"] == 0,
         "every run of the grid finished", counts=res["counts"])
nb.check(all(e["phase"] in PHASES for e in res["runs"]), "every run has a valid label",
         phases=sorted({e["phase"] for e in res["runs"]}))
for e in res["runs"]:
    rec = json.loads(open(e["path"]).read())
    nb.check(rec["status"] == "done" and rec["seed"] == e["seed"] and rec["phase"] == e["phase"],
             "result file is a complete record of its run", path=e["path"].split("/runs/")[-1])

# %% [markdown]
# ## Resumption: a second call runs nothing and gives the same verdicts

# %%
again = run_sweep(grid, out, scheduler=SCHEDULER, workers=WORKERS, show_progress=False)
nb.check(again["counts"]["skipped"] == n_runs and again["counts"]["done"] == 0,
         "a second call skips every finished run", counts=again["counts"])
nb.check([p["phase"] for p in again["points"]] == [p["phase"] for p in res["points"]],
         "the same verdicts after resumption")
from_dir = points_from_dir(out)
nb.check(sorted(p["phase"] or "" for p in from_dir) == sorted(p["phase"] or "" for p in res["points"]),
         "the figure's points read back from the result files")

# %% [markdown]
# ## The figure

# %%
path = nb.OUT / "03_phase_diagram.png"
png = plot_phase_diagram(from_dir, path, title=f"N = {grid.base.N}, {grid.base.steps * grid.base.dt:g} t0 "
                                               f"of shear, seeds {list(grid.seeds)}")
print(f"[figure] {path}")
nb.show_png(path)
nb.check(path.is_file() and png[:8] == b"\x89PNG\r\n\x1a\n", "phase diagram written")
nb.record(grid=grid.to_dict(), counts=res["counts"], points=res["points"], timings=res["timings"])
nb.write_summary("03_phase_diagram")
