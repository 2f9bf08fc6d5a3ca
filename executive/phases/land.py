"""Land: descend on the pose at a set rate; near the ground, where the camera loses the map, blind."""

from __future__ import annotations

import logging

import numpy as np

from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch

log = logging.getLogger("executive")


class Land(Phase):
    state = State.LAND
    airborne = True

    def enter(self, ctx: MissionContext) -> None:
        """Descend from where the vehicle is, first out to where a vertical descent clears every wall (a wall is
        solid below its window: a failsafe landing beside one hit it); the landing moves the setpoint down."""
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
            if ctx.setpoint.target_r_I is None:
                self._keep_clear(ctx)
            if ctx.setpoint.advance():
                ctx.setpoint.target_r_I = None
                ctx.setpoint.r_I = ctx.setpoint.r_I + np.array([0.0, 0.0, p.descent_rate_m_s * ctx.dt_s])
            return ctx.control()
        if ctx.descent is None:
            ctx.start_coasting()  # below the map: hold the attitude of the hover, brake what is left
        return ctx.blind_descent(p.descent_rate_m_s)

    @staticmethod
    def _keep_clear(ctx: MissionContext) -> None:
        """A setpoint from which the descent would touch a wall (where the landing began, or where a link drop
        left the vehicle) first moves out at its height to the nearest place clear of the walls."""
        r = ctx.setpoint.r_I
        x, y = ctx.safe_place_xy(float(r[0]), float(r[1]))
        if np.hypot(x - r[0], y - r[1]) > 0.01:
            ctx.setpoint.target_r_I = np.array([x, y, float(r[2])])
            log.info("t=%.2f landing: first %.2f m off the wall, to (%.2f, %.2f)", ctx.now_s,
                     float(np.hypot(x - r[0], y - r[1])), x, y)

    def exit(self, ctx: MissionContext) -> None:
        ctx.coast = None
