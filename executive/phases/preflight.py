"""Preflight: listen to the sensors on the ground (g calibration), then ask to take off."""

from __future__ import annotations

from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch


class Preflight(Phase):
    state = State.PREFLIGHT

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand | None:
        ctx.preflight_imu.extend(s.accel_H for s in batch.imu)
        if elapsed_s >= ctx.params.takeoff.preflight_s:
            ctx.fire(Trigger.START, f"preflight done after {elapsed_s:.2f} s")
        return None
