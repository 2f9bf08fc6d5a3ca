"""Realign (paper Section 8): once hovering level, rotate the map back onto gravity, then go on."""

from __future__ import annotations

import math

import numpy as np

from estimators.base import RealignResult
from executive.context import MissionContext
from executive.phases.base import TrackedPhase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand


class Realign(TrackedPhase):
    state = State.REALIGN

    def decide(self, ctx: MissionContext, command: AttitudeCommand, arrived: bool, elapsed_s: float) -> None:
        if ctx.errors.full and ctx.errors.rms() < ctx.params.hover.converged_rms_m:
            self._realign(ctx)
        elif elapsed_s > ctx.params.realign.timeout_s:
            ctx.fire(Trigger.TIMEOUT, f"not level within {ctx.params.realign.timeout_s:.0f} s for the realign "
                                      f"(attempt {ctx.progress.realign_attempts + 1})")

    @staticmethod
    def _realign(ctx: MissionContext) -> None:
        """Ask the estimator; a jump of the pose moves the controller and the setpoint with it."""
        try:
            result = ctx.estimator.realign()
        except Exception as exc:  # an estimator fault: no realign this time, the pose health decides the rest
            result = RealignResult(False, 0.0, np.zeros(3), f"the estimator raised {type(exc).__name__}: {exc}")
        ctx.realign_result = result
        delta = np.asarray(result.delta_r_I, float)
        if result.applied:
            ctx.controller.shift(delta)
            ctx.setpoint.shift(delta)
            ctx.vertical.shift(float(delta[2]))
            ctx.progress.realign_count += 1
        ctx.poses.distance_since_realign_m = 0.0
        ctx.progress.realign_attempts = 0
        ctx.fire(Trigger.REALIGNED, f"map realigned to gravity: {math.degrees(result.rotation_rad):.2f} deg removed"
                 if result.applied else f"realign not applied: {result.reason}")
