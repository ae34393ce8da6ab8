"""The small run plan the driver tests (test_md_driver, test_resume_records) resume, cut and extend."""

from md.engine.driver import RunPlan
from md.scene import MDScene

SCENE = MDScene(N=200, density=0.305, equilibration_time=0.2, steps=300)


def _seg(frame):
    return {"mean_vy": float(frame.velocities[:, 1].mean())}


def plan(out, **kw):
    base = dict(scene=SCENE, seed=4, out=out, resume=True, thermo_every=10, trajectory_every=50,
                checkpoint_every=100, segment_every=50, on_segment=_seg)
    base.update(kw)
    return RunPlan(**base)
