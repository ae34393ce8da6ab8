"""Errors of the MD engine that the observers raise too (a module of its own, so that the
engine and the observers both import it and not each other)."""

from __future__ import annotations

import math

from powdershear import ParameterError

__all__ = ["BlowUpError", "SkinTooSmallError", "displacement_error", "SKIN_BLAME_MOVE"]


class BlowUpError(ParameterError):
    """The run became unstable (NaN, a particle moving more than half the skin in a step, or an
    energy runaway). Reported as bad input (dt too large for the state), exit status 2."""

    def __init__(self, dt, step, reason, checkpoint=None):
        self.step, self.reason, self.checkpoint = step, reason, checkpoint
        where = f"last good checkpoint: {checkpoint}" if checkpoint else "no checkpoint written"
        super().__init__("dt", dt, "a smaller time step (or a gentler state)",
                         f"blow-up at sheared step {step}: {reason}; {where}")


#: A one-step move up to this (half of a 0.3 sigma skin) is an ordinary step: when it
#: exceeds half the skin, the skin is what is too small, not dt.
SKIN_BLAME_MOVE = 0.15


class SkinTooSmallError(BlowUpError):
    """A particle moved more than half the skin in an ordinary step: the Verlet skin is too small
    for the time step. Names ``skin`` (exit status 2)."""

    def __init__(self, skin, dt, step, move, checkpoint=None):
        self.step, self.checkpoint = step, checkpoint
        self.reason = f"a particle moved {move:.3g} sigma in one step"
        need = float(f"{2.0 * move * 1.5:.2g}")
        ParameterError.__init__(
            self, "skin", skin, f">= {need:g} sigma here (twice the largest one-step move with a "
            f"margin; default 0.3), or a smaller dt", f"at sheared step {step} a particle moved "
            f"{move:.3g} sigma in one step of dt = {dt:g}, more than half the skin"
            + (f"; last good checkpoint: {checkpoint}" if checkpoint else ""))


def displacement_error(skin, dt, step, move, stage: str = "", checkpoint=None) -> BlowUpError:
    """The error of a step whose largest move ``move`` exceeds half the skin: the skin's fault
    for an ordinary move (<= :data:`SKIN_BLAME_MOVE`), else a blow-up blaming dt."""
    if math.isfinite(move) and move <= SKIN_BLAME_MOVE:
        return SkinTooSmallError(skin, dt, step, move, checkpoint)
    if not math.isfinite(move):
        return BlowUpError(dt, step, "NaN in positions or velocities", checkpoint)
    return BlowUpError(dt, step, f"a particle moved {move:.3g} sigma in one step{stage}, more "
                       f"than half the skin ({0.5 * skin:g})", checkpoint)
