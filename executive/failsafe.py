"""The failsafe policy: maps health flags to one action, ordered by severity, with hysteresis.

Escalation is immediate; relaxing to a milder action needs the flags behind the severe one
to stay clear for `clear_s`. Time is an argument, as in PX4's failsafe framework.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from executive.health import HealthFlags


class Action(enum.IntEnum):
    """What the executive must do, mildest first: a larger value always wins."""

    NONE = 0
    HOLD = 1  # stop mission progress, hover in place (poor tracking)
    LAND = 2  # controlled descent with the pose
    SAFE_THRUST = 3  # no usable pose: level attitude at the mean hover thrust, Eq. (7)
    BLIND_LAND = 4  # no pose (or no controller) for good: a descent on the vertical filter that cannot climb
    DISARM = 5  # the vehicle is tumbling: stop the motors


FLAG_ACTIONS: dict[str, Action] = {
    "estimator_poor": Action.HOLD,
    "battery_low": Action.LAND,
    "battery_critical": Action.LAND,
    "geofence_breach": Action.LAND,
    "link_lost": Action.LAND,
    "estimator_lost": Action.SAFE_THRUST,
    "pose_stale": Action.SAFE_THRUST,
    "pose_late": Action.SAFE_THRUST,
    "estimator_exception": Action.SAFE_THRUST,
    "controller_fault": Action.BLIND_LAND,
    "executive_fault": Action.BLIND_LAND,
    "attitude_excessive": Action.DISARM,
}
assert set(FLAG_ACTIONS) == set(HealthFlags.names()), "every health flag needs an action"


def required_action(flags: HealthFlags) -> tuple[Action, tuple[str, ...]]:
    """The most severe action any raised flag asks for, and the flags asking for it."""
    raised = flags.raised()
    action = max((FLAG_ACTIONS[name] for name in raised), default=Action.NONE)
    return action, tuple(name for name in raised if FLAG_ACTIONS[name] == action)


@dataclass
class FailsafeDecision:
    action: Action
    reasons: tuple[str, ...]
    changed: bool


class FailsafePolicy:
    """Stateful policy: severe actions latch until their cause has been clear for `clear_s`; a hold that lasts
    longer than `hold_timeout_s` escalates to a landing (poor tracking must not hover until the battery ends)."""

    def __init__(self, clear_s: float = 0.5, hold_timeout_s: float = math.inf) -> None:
        if clear_s < 0:
            raise ValueError(f"clear_s: must be >= 0, got {clear_s}")
        if not hold_timeout_s > 0:
            raise ValueError(f"hold_timeout_s: must be > 0, got {hold_timeout_s}")
        self.clear_s = clear_s
        self.hold_timeout_s = hold_timeout_s
        self.action = Action.NONE
        self.reasons: tuple[str, ...] = ()
        self._calm_since: float | None = None
        self._hold_since: float | None = None

    def update(self, now_s: float, flags: HealthFlags) -> FailsafeDecision:
        wanted, reasons = required_action(flags)
        wanted, reasons = self._escalate(now_s, wanted, reasons)
        previous = self.action
        if wanted >= self.action:
            self.action, self._calm_since = wanted, None
            if wanted > previous or reasons:
                self.reasons = reasons
        else:
            if self._calm_since is None:
                self._calm_since = now_s
            if now_s - self._calm_since >= self.clear_s:
                self.action, self.reasons, self._calm_since = wanted, reasons, None
        return FailsafeDecision(self.action, self.reasons, self.action != previous)

    def _escalate(self, now_s: float, wanted: Action, reasons: tuple[str, ...]) -> tuple[Action, tuple[str, ...]]:
        if wanted is not Action.HOLD:
            self._hold_since = None
            return wanted, reasons
        if self._hold_since is None:
            self._hold_since = now_s
        if now_s - self._hold_since > self.hold_timeout_s:
            return Action.LAND, reasons + (f"held {self.hold_timeout_s:.0f} s",)
        return wanted, reasons
