"""Safe thrust, Eq. (7): no usable pose, so the mean hover thrust (never more, held on the vertical filter)
over the attitude of the last hover while the velocity at the loss is braked; land blind if it lasts."""

from __future__ import annotations

import logging

import numpy as np

from executive.context import MissionContext
from executive.phases.base import Phase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand, SensorBatch

log = logging.getLogger("executive")


class SafeThrust(Phase):
    state = State.SAFETHRUST
    airborne = True

    def enter(self, ctx: MissionContext) -> None:
        ctx.start_coasting()
        ctx.progress.leg_losses += 1
        log.warning("t=%.2f safe thrust at %.2f N, braking %.2f m/s", ctx.now_s, ctx.thrust.mean_n(),
                    float(np.linalg.norm(ctx.coast.v_xy)))

    def exit(self, ctx: MissionContext) -> None:
        if ctx.state() != State.BLINDLAND:
            ctx.coast = None  # tracking is back: the next loss brakes the velocity of that moment

    def expects_tracking(self, ctx: MissionContext) -> bool:
        return True

    def all_clear(self, ctx: MissionContext) -> None:
        if ctx.pose_good():
            ctx.fire(Trigger.RECOVERED, "tracking is back")

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand | None:
        p = ctx.params.safe_thrust
        if elapsed_s > p.timeout_s:
            ctx.fire(Trigger.TIMEOUT, f"no tracking for {p.timeout_s:.1f} s")
            return ctx.blind_descent(p.blind_descent_rate_m_s)
        return ctx.blind_attitude(ctx.hold_height_thrust())
