"""Blind takeoff (paper Section 7): thrust ramped open loop until lift-off, then a climb on the vertical filter
to a blind hover just above where the camera tracks, never higher, until the estimator tracks."""

from __future__ import annotations

from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vertical import VerticalSpeedLoop
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch


class Takeoff(Phase):
    state = State.TAKEOFF
    airborne = True

    def enter(self, ctx: MissionContext) -> None:
        self.start_height_m = ctx.vertical.height_m
        self.climb: VerticalSpeedLoop | None = None  # after lift-off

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
        climbed = ctx.vertical.height_m - self.start_height_m
        if self.climb is None:
            ratio = min(p.max_thrust_ratio, p.start_thrust_ratio + p.ramp_ratio_per_s * elapsed_s)
            thrust = ratio * ctx.vehicle.hover_thrust_n
            if climbed < p.liftoff_height_m or -ctx.vertical.v_down_m_s < 0.5 * p.climb_rate_m_s:
                return ctx.level(thrust)
            # Lifted off: the ramp is above the hover thrust by now; the loop's integral finds it.
            hover = ctx.vehicle.hover_thrust_n
            self.climb = VerticalSpeedLoop(min(thrust, hover), ctx.params.safe_thrust.descent_gain, 0.5,
                                           0.8 * hover, p.max_thrust_ratio * hover)
        return ctx.level(self._climb_thrust(ctx, climbed))

    def _climb_thrust(self, ctx: MissionContext, climbed_m: float) -> float:
        """Climb at the set rate to the blind hover height (or the geofence ceiling, if lower), then hold it."""
        p = ctx.params.takeoff
        top = min(p.blind_hover_height_m, ctx.params.takeoff_height_m, ctx.params.geofence.max_height_m)
        v_up_wanted = max(-p.climb_rate_m_s, min(p.climb_rate_m_s, 1.5 * (top - climbed_m)))
        return self.climb.thrust(ctx.now_s, v_up_wanted, -ctx.vertical.v_down_m_s)
