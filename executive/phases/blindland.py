"""Blind landing: no pose for good, so a level descent at a set rate from the IMU until touchdown."""

from __future__ import annotations

from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vocabulary import State
from hal.types import AttitudeCommand, SensorBatch


class BlindLand(Phase):
    state = State.BLINDLAND
    airborne = True

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand | None:
        return ctx.blind_descent(ctx.params.safe_thrust.blind_descent_rate_m_s)
