"""Hover: hold the setpoint; once converged (paper: RMS of 30 errors below 6 cm) go on with the plan.

An estimator that asks for a scale excitation (`Estimator.scale_excitation`: in a still hover the map's scale
is unobservable) gets it before the plan goes on: the converged hover bobs its reference vertically while the
estimator asks and the flight's budget lasts, ends the bob where the sinusoid crosses zero, and converges
again. A realign that is due comes first (and returns to this hover while the estimator asks): the bob put 10 s
between the bootstrap and the first realign, and an accelerometer bias step in them was taken for the map's
tilt (campaign case 1275: 2.2 deg). A failsafe action, a pause or a stale pose ends the bob at once.
"""

from __future__ import annotations

import logging

import numpy as np

from executive.context import MissionContext
from executive.excitation import Bob, requested_excitation
from executive.failsafe import Action
from executive.phases.base import TrackedPhase
from executive.rules import realign_due
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch

log = logging.getLogger(__name__)


class Hover(TrackedPhase):
    state = State.HOVER
    bob: Bob | None = None

    def enter(self, ctx: MissionContext) -> None:
        self.bob: Bob | None = None

    def exit(self, ctx: MissionContext) -> None:
        if self.bob is not None:
            self._end_bob(ctx, "the hover ended")

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand:
        if self.bob is not None:
            command = self._bob_step(ctx)
            if command is not None:
                return command
        return super().step(ctx, batch, elapsed_s)

    def decide(self, ctx: MissionContext, command: AttitudeCommand, arrived: bool, elapsed_s: float) -> None:
        rms = ctx.errors.rms()
        converged = arrived and ctx.errors.full and rms < ctx.params.hover.converged_rms_m
        if not (converged and ctx.action is Action.NONE and not ctx.progress.paused):
            return
        request = None if realign_due(ctx) else requested_excitation(ctx)
        if request is not None:
            self.bob = Bob(request, ctx.now_s)
            log.info("t=%.2f hover converged; the estimator asks for a scale excitation: bob +-%.2f m at %.2f Hz",
                     ctx.now_s, request.amplitude_m, request.frequency_hz)
            return
        ctx.fire(Trigger.CONVERGED, f"hover RMS {rms:.3f} m over {len(ctx.errors)} errors")

    def _bob_step(self, ctx: MissionContext) -> AttitudeCommand | None:
        """One tick of the bob (no hover thrust samples: the thrust swings with it); None once it has ended."""
        if ctx.action is not Action.NONE or ctx.progress.paused or not ctx.poses.fresh:
            self._end_bob(ctx, "interrupted (failsafe, pause or stale pose)")
            return None
        flown = ctx.now_s - self.bob.start_s
        done = ctx.progress.excitation_s + flown >= ctx.params.hover.excitation_max_s
        if (done or requested_excitation(ctx) is None) and self.bob.crosses_zero(ctx.now_s, ctx.dt_s):
            self._end_bob(ctx, "budget spent, the estimator did not take it" if done else "the estimator has its scale")
            return None
        ctx.setpoint.offset_I = self.bob.offset_I(ctx.now_s)
        ctx.setpoint.advance()
        return ctx.control()

    def _end_bob(self, ctx: MissionContext, why: str) -> None:
        """Back to the plain hover, which converges anew before the plan goes on."""
        flown = ctx.now_s - self.bob.start_s
        ctx.progress.excitation_s += flown
        ctx.setpoint.offset_I = np.zeros(3)
        ctx.errors.clear()
        self.bob = None
        log.info("t=%.2f scale excitation ended after %.1f s: %s", ctx.now_s, flown, why)
