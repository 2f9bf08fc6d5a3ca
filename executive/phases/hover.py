"""Hover: hold the setpoint; once converged (paper: RMS of 30 errors below 6 cm) go on with the plan."""

from __future__ import annotations

from executive.failsafe import Action
from executive.context import MissionContext
from executive.phases.base import TrackedPhase
from executive.vocabulary import State, Trigger
from hal.types import AttitudeCommand


class Hover(TrackedPhase):
    state = State.HOVER

    def decide(self, ctx: MissionContext, command: AttitudeCommand, arrived: bool, elapsed_s: float) -> None:
        rms = ctx.errors.rms()
        converged = arrived and ctx.errors.full and rms < ctx.params.hover.converged_rms_m
        if converged and ctx.action is Action.NONE and not ctx.progress.paused:
            ctx.fire(Trigger.CONVERGED, f"hover RMS {rms:.3f} m over {len(ctx.errors)} errors")
