"""Blind takeoff (paper Section 7): thrust ramped open loop until lift-off, then a climb on the vertical filter
to a blind hover just above where the camera tracks, never higher, until the estimator tracks.

The ramp and the climb fly level (the drift of the trim error gives the bootstrap its first baseline). A blind
hover on top that still does not track glides, on the pad's dead reckoning, between where it is and a place
`EXCURSION_M` towards the middle of the geofence: a baseline for the bootstrap that a hover has not, and a
bounded one (level for 8 s in gusts drifted case 1239 4.1 m, out of the fence)."""

from __future__ import annotations

import numpy as np

from executive.coast import BLIND_MARGIN_M
from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vertical import VerticalSpeedLoop
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch


EXCURSION_M = 0.6  # the blind hover's glide, each way
EXCURSION_REACHED_M = 0.1  # this near its end, the glide turns back
ON_PAD_THRUST_RATIO = 0.95  # the ramp below this of the hover thrust: the vehicle rests on the pad


class Takeoff(Phase):
    state = State.TAKEOFF
    airborne = True

    def enter(self, ctx: MissionContext) -> None:
        self.start_height_m = ctx.vertical.height_m
        self.climb: VerticalSpeedLoop | None = None  # after lift-off
        self.glide: list[np.ndarray] = []  # the blind hover's two ends, the next first
        self.reckoning = False  # the pad's dead reckoning started

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand | None:
        p = ctx.params.takeoff
        if ctx.progress.refusal:
            ctx.fire(Trigger.REFUSED, ctx.progress.refusal)
            return None
        if ctx.pose_good() and ctx.estimated_height_m() > 0.0:
            ctx.coast = None  # the glide's hold: the next loss brakes the velocity of the poses
            ctx.fire(Trigger.TRACKING, "the estimator tracks the takeoff patch")
            return ctx.control()
        if elapsed_s > p.timeout_s:
            ctx.fire(Trigger.TIMEOUT, f"no tracking {p.timeout_s:.1f} s into the blind takeoff")
            return ctx.blind_descent(ctx.params.safe_thrust.blind_descent_rate_m_s)
        climbed = ctx.vertical.height_m - self.start_height_m
        if self.climb is None:
            ratio = min(p.max_thrust_ratio, p.start_thrust_ratio + p.ramp_ratio_per_s * elapsed_s)
            thrust = ratio * ctx.vehicle.hover_thrust_n
            if not self.reckoning and ratio >= ON_PAD_THRUST_RATIO:
                ctx.start_pad_reckoning(batch.t_s)  # the last moment surely at rest: lift-off can come next
                self.reckoning = True
            if climbed < p.liftoff_height_m or -ctx.vertical.v_down_m_s < 0.5 * p.climb_rate_m_s:
                return ctx.level(thrust)
            # Lifted off: the ramp is above the hover thrust by now; the loop's integral finds it.
            hover = ctx.vehicle.hover_thrust_n
            self.climb = VerticalSpeedLoop(min(thrust, hover), ctx.params.safe_thrust.descent_gain, 0.5,
                                           0.8 * hover, p.max_thrust_ratio * hover)
        thrust = self._climb_thrust(ctx, climbed)
        on_top = bool(self.glide) or climbed >= self._top_m(ctx) - 0.05
        if on_top and ctx.start_pad_hold() and self._glide_to(ctx):
            return ctx.coast.command(ctx.now_s, thrust)
        return ctx.blind_attitude(thrust) if ctx.coast is not None else ctx.level(thrust)

    def _glide_to(self, ctx: MissionContext) -> bool:
        """Set the pad hold's place to the glide's next end (turning at each); False when dead reckoning ended."""
        r_xy = ctx.ins.r_xy
        if r_xy is None:
            return False
        if not self.glide:
            here = np.array(ctx.safe_place_xy(float(r_xy[0]), float(r_xy[1]), BLIND_MARGIN_M))
            fence = ctx.params.geofence
            towards = np.array([0.5 * sum(fence.x_m), 0.5 * sum(fence.y_m)]) - here
            norm = float(np.linalg.norm(towards))
            towards = towards / norm if norm > 0.05 else np.array([1.0, 0.0])
            there = here + EXCURSION_M * towards
            self.glide = [np.array(ctx.safe_place_xy(float(there[0]), float(there[1]), BLIND_MARGIN_M)), here]
        if float(np.linalg.norm(r_xy - self.glide[0])) < EXCURSION_REACHED_M:
            self.glide.reverse()
        ctx.coast.hold_r_I = self.glide[0]
        return True

    @staticmethod
    def _top_m(ctx: MissionContext) -> float:
        p = ctx.params.takeoff
        return min(p.blind_hover_height_m, ctx.params.takeoff_height_m, ctx.params.geofence.max_height_m)

    def _climb_thrust(self, ctx: MissionContext, climbed_m: float) -> float:
        """Climb at the set rate to the blind hover height (or the geofence ceiling, if lower), then hold it."""
        p = ctx.params.takeoff
        top = self._top_m(ctx)
        v_up_wanted = max(-p.climb_rate_m_s, min(p.climb_rate_m_s, 1.5 * (top - climbed_m)))
        return self.climb.thrust(ctx.now_s, v_up_wanted, -ctx.vertical.v_down_m_s)
