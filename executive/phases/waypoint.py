"""Waypoint: fly the leg at the cruise speed; reached once the error RMS is below the waypoint's acceptance."""

from __future__ import annotations

from executive.failsafe import Action
from executive.context import MissionContext
from executive.phases.base import TrackedPhase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand


class Waypoint(TrackedPhase):
    state = State.WAYPOINT

    def decide(self, ctx: MissionContext, command: AttitudeCommand, arrived: bool, elapsed_s: float) -> None:
        index = ctx.progress.waypoint_index
        target = ctx.waypoints[index]
        rms = ctx.errors.rms()
        if arrived and ctx.errors.full and rms < target.acceptance_rms_m and ctx.action is Action.NONE:
            if ctx.dwell_since is None:
                ctx.dwell_since = ctx.now_s
            if ctx.now_s - ctx.dwell_since >= target.dwell_s:
                ctx.fire(Trigger.REACHED, f"waypoint {index} RMS {rms:.3f} m")
        elif elapsed_s > target.timeout_s:
            ctx.fire(Trigger.TIMEOUT, f"waypoint {index} not reached in {target.timeout_s:.0f} s")
