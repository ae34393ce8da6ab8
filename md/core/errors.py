"""Errors of the MD engine that the observers raise too (a module of its own, so that the
engine and the observers both import it and not each other)."""

from __future__ import annotations

from powdershear import ParameterError

__all__ = ["BlowUpError"]


class BlowUpError(ParameterError):
    """The run became unstable (NaN, a particle moving more than half the skin in a step, or an
    energy runaway). Reported as bad input (dt too large for the state), exit status 2."""

    def __init__(self, dt, step, reason, checkpoint=None):
        self.step, self.reason, self.checkpoint = step, reason, checkpoint
        where = f"last good checkpoint: {checkpoint}" if checkpoint else "no checkpoint written"
        super().__init__("dt", dt, "a smaller time step (or a gentler state)",
                         f"blow-up at sheared step {step}: {reason}; {where}")
