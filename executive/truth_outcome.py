"""How a simulated flight really ended, judged from the simulator's ground truth, never the executive's report.

`classify_truth` is a pure function of a truth trace (positions, ground contact, crash flag and motor
thrust sampled once per executive step, plus one sample after the run). Outcomes, first match wins:

  error            an exception escaped the run (there is no complete trace to judge)
  flyaway          truth left the geofence box (x, y) or rose above its ceiling at any sample
  crashed          the simulator declared a crash (wall or ground impact) at any sample
  airborne_at_end  the run ended with the vehicle off the ground (motors stopped or still running),
                   or on the ground with the motors still producing thrust
  timeout          at rest on the ground at the end, but still airborne when the mission time limit
                   (`max_time_s`) passed: the executive's time-limit landing brought it down
  landed           at rest on the ground at the end: on the ground, motors off, not crashed (this
                   includes a vehicle that never took off)

The executive's own `outcome` claims something about the vehicle; it is **misreported** when the
claim and the truth disagree: landed / safe_landed / aborted claim "at rest on the ground" (truth
landed or timeout); crashed claims "vehicle lost" (truth crashed, flyaway or airborne_at_end);
left_geofence claims the fence was left (truth flyaway).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from executive.health import Geofence

TRUTH_OUTCOMES = ("landed", "crashed", "airborne_at_end", "flyaway", "timeout", "error")
MOTORS_OFF_N = 0.1  # thrust below this is motors off (the sim applies exactly 0 when disarmed)
_ON_THE_GROUND = ("landed", "timeout")
_LOST = ("crashed", "flyaway", "airborne_at_end")
_CLAIMS = {"landed": _ON_THE_GROUND, "safe_landed": _ON_THE_GROUND, "aborted": _ON_THE_GROUND, "crashed": _LOST,
           "left_geofence": ("flyaway",)}


@dataclass
class TruthTrace:
    """Ground truth of one flight, one sample per executive step (sim time, inertial frame, z down)."""

    t_s: list[float] = field(default_factory=list)
    r_I: list[tuple[float, float, float]] = field(default_factory=list)
    on_ground: list[bool] = field(default_factory=list)
    crashed: list[bool] = field(default_factory=list)
    thrust_n: list[float] = field(default_factory=list)

    def append(self, t_s: float, r_I, on_ground: bool, crashed: bool, thrust_n: float) -> None:
        self.t_s.append(float(t_s))
        self.r_I.append(tuple(float(v) for v in r_I))
        self.on_ground.append(bool(on_ground))
        self.crashed.append(bool(crashed))
        self.thrust_n.append(float(thrust_n))

    def __len__(self) -> int:
        return len(self.t_s)


def first_breach(trace: TruthTrace, fence: Geofence) -> int | None:
    """Index of the first sample outside the geofence box or above its ceiling, or None."""
    if not len(trace):
        return None
    r = np.asarray(trace.r_I, float)
    inside = ((r[:, 0] >= fence.x_m[0]) & (r[:, 0] <= fence.x_m[1]) & (r[:, 1] >= fence.y_m[0])
              & (r[:, 1] <= fence.y_m[1]) & (-r[:, 2] <= fence.max_height_m))
    outside = np.flatnonzero(~inside)
    return int(outside[0]) if len(outside) else None


def first_crash(trace: TruthTrace) -> int | None:
    """Index of the first crashed sample, or None."""
    return next((i for i, c in enumerate(trace.crashed) if c), None)


def classify_truth(trace: TruthTrace, fence: Geofence, time_limit_s: float | None = None,
                   motors_off_n: float = MOTORS_OFF_N) -> str:
    """The truth outcome of a flight (module docstring); `time_limit_s` is the absolute sim time of the limit.
    An empty trace (nothing ran) is an error; a run an exception escaped is labelled by its caller."""
    if not len(trace):
        return "error"
    if first_breach(trace, fence) is not None:
        return "flyaway"
    if first_crash(trace) is not None:
        return "crashed"
    if not trace.on_ground[-1] or trace.thrust_n[-1] >= motors_off_n:
        return "airborne_at_end"
    if time_limit_s is not None:
        at_limit = next((i for i, t in enumerate(trace.t_s) if t >= time_limit_s), None)
        if at_limit is not None and not trace.on_ground[at_limit]:
            return "timeout"
    return "landed"


def misreported(executive_outcome: str | None, truth_outcome: str) -> bool:
    """True when the executive's outcome claims something the truth contradicts (module docstring)."""
    if executive_outcome is None or truth_outcome == "error":
        return False
    return truth_outcome not in _CLAIMS.get(executive_outcome, ())
