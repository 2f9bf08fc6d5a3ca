"""Map acquire: hold on the pose until the map has metric scale; retry the bootstrap, then give up."""

from __future__ import annotations

from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch


class Acquire(Phase):
    state = State.ACQUIRE
    airborne = tracked = True

    def expects_tracking(self, ctx: MissionContext) -> bool:
        return True

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand | None:
        if ctx.map_metric():
            ctx.fire(Trigger.MAP_READY, "the map has metric scale")
            return ctx.control()
        timeout_s = ctx.params.takeoff.acquire_timeout_s
        if elapsed_s > timeout_s:
            ctx.fire(Trigger.TIMEOUT, f"no metric map after {timeout_s:.1f} s "
                                      f"(attempt {ctx.progress.acquire_attempts + 1})")
            if ctx.state() == State.BLINDLAND:
                return ctx.blind_descent(ctx.params.safe_thrust.blind_descent_rate_m_s)
        if ctx.pose_good():
            return ctx.control()
        return ctx.level(ctx.thrust.mean_n())
