"""Blind takeoff (paper Section 7): level attitude, thrust ramped open loop until the estimator tracks."""

from __future__ import annotations

from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch


class Takeoff(Phase):
    state = State.TAKEOFF
    airborne = True

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand | None:
        p = ctx.params.takeoff
        if ctx.progress.refusal:
            ctx.fire(Trigger.REFUSED, ctx.progress.refusal)
            return None
        if ctx.pose_good() and ctx.estimated_height_m() > 0.0:
            ctx.fire(Trigger.TRACKING, "the estimator tracks the takeoff patch")
            return ctx.control()
        if elapsed_s > p.timeout_s:
            ctx.fire(Trigger.TIMEOUT, f"no tracking {p.timeout_s:.1f} s into the blind takeoff")
            return ctx.blind_descent(ctx.params.safe_thrust.blind_descent_rate_m_s)
        ratio = min(p.max_thrust_ratio, p.start_thrust_ratio + p.ramp_ratio_per_s * elapsed_s)
        return ctx.level(ratio * ctx.vehicle.hover_thrust_n)
