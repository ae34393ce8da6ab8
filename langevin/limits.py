"""The ranges of a tracer ensemble's sizes, shared by the homogeneous and the spatial
integrators."""

from __future__ import annotations

from powdershear import ParameterError

__all__ = ["TRACERS_MAX", "STEPS_MAX", "TRACER_STEPS_MAX", "DT_MAX", "check_work"]

#: Ranges of the ensemble's sizes: beyond them the memory (tracers) or the time (steps) needed
#: is out of reach, and the arithmetic of step counts leaves int64.
TRACERS_MAX = 10**7
STEPS_MAX = 10**9
TRACER_STEPS_MAX = 10**13  # the most tracer-steps one run may take: beyond it a run is out of reach
DT_MAX = 100.0


def check_work(tracers: int, steps: int) -> None:
    """Refuse more than TRACER_STEPS_MAX tracer-steps (``tracers`` x ``steps``)."""
    if tracers * steps > TRACER_STEPS_MAX:
        raise ParameterError("steps", steps, f"tracers x (burn_in + steps) <= {TRACER_STEPS_MAX:.0e}",
                             f"{tracers} x {steps} = {tracers * steps:.3g} tracer-steps")
