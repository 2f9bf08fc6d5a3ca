"""The executive's vocabulary as enums: mission states, machine triggers and operator commands.

Values are the strings the flight log, the summary and the ground station have always carried,
so a `State` compares and hashes equal to its name (`State.HOVER == "flight_hover"`).
"""

from __future__ import annotations

from enum import StrEnum


class State(StrEnum):
    """Mission states; `flight_*` are the children of the `flight` superstate (pytransitions joins with `_`)."""

    PREFLIGHT = "preflight"
    TAKEOFF = "takeoff"
    ACQUIRE = "acquire"
    FLIGHT = "flight"
    HOVER = "flight_hover"
    WAYPOINT = "flight_waypoint"
    REALIGN = "flight_realign"
    SAFETHRUST = "safethrust"
    LAND = "land"
    BLINDLAND = "blindland"
    LANDED = "landed"
    ABORT = "abort"
    EMERGENCY = "emergency"


class Trigger(StrEnum):
    """Events of the mission machine: phase outcomes, failsafe actions (`fs_*`), operator commands (`op_*`)."""

    START = "start"
    REFUSED = "refused"
    TRACKING = "tracking"
    TIMEOUT = "timeout"
    MAP_READY = "map_ready"
    CONVERGED = "converged"
    REACHED = "reached"
    REALIGNED = "realigned"
    RECOVERED = "recovered"
    LOST = "lost"
    TOUCHDOWN = "touchdown"
    FS_HOLD = "fs_hold"
    FS_SAFETHRUST = "fs_safethrust"
    FS_LAND = "fs_land"
    FS_BLINDLAND = "fs_blindland"
    FS_DISARM = "fs_disarm"
    OP_ABORT = "op_abort"
    OP_PAUSE = "op_pause"



FAILSAFE_TRIGGERS = frozenset({Trigger.FS_HOLD, Trigger.FS_SAFETHRUST, Trigger.FS_LAND, Trigger.FS_BLINDLAND,
                               Trigger.FS_DISARM})
OPERATOR_TRIGGERS = frozenset({Trigger.OP_ABORT, Trigger.OP_PAUSE})


class OperatorCommand(StrEnum):
    """What a ground station may ask of the executive."""

    ABORT = "abort"  # land now
    PAUSE = "pause"  # hold position until resume
    RESUME = "resume"  # continue the mission


FINAL_STATES = (State.LANDED, State.ABORT, State.EMERGENCY)
GROUND_STATES = (State.PREFLIGHT, State.LANDED, State.ABORT)
FAILSAFE_STATES = (State.SAFETHRUST, State.BLINDLAND)
