"""Blind landing: no pose (or no controller) for good, so a descent on the vertical filter that cannot climb,
braking the velocity at the loss, until the ground proves touchdown; back on the pose if a metric one returns."""

from __future__ import annotations

from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch


class BlindLand(Phase):
    state = State.BLINDLAND
    airborne = True

    def enter(self, ctx: MissionContext) -> None:
        ctx.start_coasting()

    def exit(self, ctx: MissionContext) -> None:
        ctx.coast = None

    def all_clear(self, ctx: MissionContext) -> None:
        if ctx.map_metric() and ctx.estimated_height_m() > ctx.params.land.blind_below_m:
            ctx.fire(Trigger.RECOVERED, "a metric pose is back: landing on it")

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand | None:
        if not batch.armed and batch.link.connected:
            ctx.fire(Trigger.TOUCHDOWN, "the autopilot disarmed: it landed by itself")
            return None
        return ctx.blind_descent(ctx.params.safe_thrust.blind_descent_rate_m_s)
