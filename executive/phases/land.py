"""Land: descend on the pose at a set rate; near the ground, where the camera loses the map, blind."""

from __future__ import annotations

import numpy as np

from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch


class Land(Phase):
    state = State.LAND
    airborne = True

    def enter(self, ctx: MissionContext) -> None:
        """Descend from where the vehicle is; the landing moves the setpoint down itself."""
        ctx.hold_here()
        ctx.setpoint.target_r_I = None
        ctx.descent = None
        ctx.touchdown = None

    def expects_tracking(self, ctx: MissionContext) -> bool:
        return ctx.estimated_height_m() > ctx.params.land.blind_below_m

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand | None:
        p = ctx.params.land
        if not batch.armed and batch.link.connected:
            ctx.fire(Trigger.TOUCHDOWN, "the autopilot disarmed: it landed by itself")
            return None
        if ctx.descent is None and ctx.estimated_height_m() > p.blind_below_m:
            if ctx.flags.pose_stale:
                ctx.fire(Trigger.LOST, f"no pose at {ctx.estimated_height_m():.2f} m during the landing")
                return ctx.blind_descent(ctx.params.safe_thrust.blind_descent_rate_m_s)
            ctx.setpoint.r_I = ctx.setpoint.r_I + np.array([0.0, 0.0, p.descent_rate_m_s * ctx.dt_s])
            return ctx.control()
        if ctx.descent is None:
            ctx.start_coasting()  # below the map: hold the attitude of the hover, brake what is left
        return ctx.blind_descent(p.descent_rate_m_s)

    def exit(self, ctx: MissionContext) -> None:
        ctx.coast = None
