"""The phase lifecycle: one class per mission state, like PX4's navigator modes and py_trees' behaviours.

The executive calls `enter` when the machine enters the phase's state (after the transition's own
effects), `step` once per tick while it is active, and `exit` when the machine leaves it. A phase
never blocks and never prints: it asks for transitions with `ctx.fire` and returns the command to
send (None sends nothing). `rows` are transitions the phase brings with it beyond the shipped table,
so a new state is one new module.
"""

from __future__ import annotations

from typing import ClassVar, Iterable

from executive.context import MissionContext
from executive.machine import Group, Row
from hal.types import AttitudeCommand, SensorBatch


class Phase:
    """A mission state's behaviour. Subclasses set `state` and override what they need."""

    state: ClassVar[str]
    rows: ClassVar[tuple[Row, ...]] = ()
    airborne: ClassVar[bool] = False  # the vehicle may be off the ground: the disarm failsafe applies
    tracked: ClassVar[bool] = False  # flying on the pose: the pose failsafes and the operator's abort apply

    def enter(self, ctx: MissionContext) -> None:
        """The machine entered this state."""

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand | None:
        """One tick, `elapsed_s` after entering; the command to send (None: nothing)."""
        return None

    def exit(self, ctx: MissionContext) -> None:
        """The machine leaves this state."""

    def expects_tracking(self, ctx: MissionContext) -> bool:
        """Whether a missing or lost pose is a fault here (health checks raise flags only then)."""
        return False

    def all_clear(self, ctx: MissionContext) -> None:
        """The failsafe policy asks for nothing this tick."""


def groups_of(phases: Iterable[type[Phase]]) -> dict[Group, tuple[str, ...]]:
    """The states each row group stands for, in the phases' order."""
    phases = list(phases)
    return {Group.TRACKED: tuple(p.state for p in phases if p.tracked),
            Group.AIRBORNE: tuple(p.state for p in phases if p.airborne)}


class TrackedPhase(Phase):
    """Closed-loop flight on the pose: the setpoint moves towards its target, the controller follows."""

    airborne = tracked = True

    def expects_tracking(self, ctx: MissionContext) -> bool:
        return True

    def step(self, ctx: MissionContext, batch: SensorBatch, elapsed_s: float) -> AttitudeCommand:
        arrived = ctx.setpoint.advance()
        command = ctx.control()
        if arrived and ctx.poses.fresh:
            ctx.thrust.add_holding(command)  # holding the setpoint: a trim sample
            if ctx.errors.full and ctx.errors.rms() < ctx.params.hover.converged_rms_m:
                ctx.thrust.add_hover(command)  # hovering converged: an Eq. (7) sample
        self.decide(ctx, command, arrived, elapsed_s)
        return command

    def decide(self, ctx: MissionContext, command: AttitudeCommand, arrived: bool, elapsed_s: float) -> None:
        """After the control step: whether the phase is done."""
