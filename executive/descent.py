"""Blind vertical flight: a level descent that cannot climb, and a touchdown that the ground must prove.

Used when no pose is available near or on the way to the ground: the blind landing after safe
thrust, and the last centimetres of a normal landing, where the camera is too close to the floor
for the map (paper Section 7). The vertical speed comes from the baro-inertial filter
(executive.vertical), never from an open-loop integral of the accelerometer.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from hal.types import AttitudeEstimate, ImuSample


def specific_force_down(sample: ImuSample, attitude: AttitudeEstimate | None) -> float:
    """z_I component of the specific force (negative up), rotated with the onboard attitude estimate."""
    fx, fy, fz = sample.accel_H
    if attitude is None or not (math.isfinite(attitude.roll_rad) and math.isfinite(attitude.pitch_rad)):
        return fz  # no usable attitude this step (a backend let a non-finite one through): near level
    cr, sr = math.cos(attitude.roll_rad), math.sin(attitude.roll_rad)
    cp, sp = math.cos(attitude.pitch_rad), math.sin(attitude.pitch_rad)
    return -sp * fx + cp * sr * fy + cp * cr * fz


@dataclass(frozen=True)
class DescentLimits:
    """Thrust bounds of a blind descent, as fractions of the hover-thrust estimate."""

    ceiling_ratio: float = 0.99  # never at or above the hover estimate: the descent cannot climb on it
    ceiling_drop_per_s: float = 0.05  # the ceiling falls while the vehicle does not descend, never rises
    floor_ratio: float = 0.7


class BlindDescent:
    """Level descent at a set rate on the filter's vertical speed, thrust between a falling ceiling and a floor.

    The ceiling starts just below the hover estimate and drops while the vehicle is not descending, so a
    hover estimate that is too high, or a vertical speed that reads wrong, cannot hold it in the air.
    """

    def __init__(self, hover_thrust_n: float, rate_m_s: float, gain: float, limits: DescentLimits,
                 height_m: float = 0.0) -> None:
        self.hover_thrust_n = hover_thrust_n
        self.rate_m_s = rate_m_s
        self.gain = gain
        self.limits = limits
        self.ceiling_ratio = limits.ceiling_ratio
        # Past this, the ground must have been reached: the ceiling falls whatever the vertical speed reads.
        self.expected_s = 2.0 + 2.5 * max(0.0, height_m) / rate_m_s
        self._start_t: float | None = None
        self._last_t: float | None = None

    def update(self, now_s: float, v_down_m_s: float, fresh: bool = True) -> float:
        """The thrust to command (N) for the vertical speed now; without `fresh` sensor data (a link drop)
        the speed is stale and says nothing: the ceiling and the descent's clock wait for data (a ceiling
        that fell through a drop could not brake the descent the autopilot began meanwhile)."""
        lim = self.limits
        if self._start_t is None:
            self._start_t = now_s
        dt = 0.0 if self._last_t is None else max(0.0, now_s - self._last_t)
        self._last_t = now_s
        if not fresh:
            self._start_t += dt
            dt = 0.0
        overdue = now_s - self._start_t > self.expected_s
        if v_down_m_s < 0.5 * self.rate_m_s or overdue:
            drop = lim.ceiling_drop_per_s * (2.0 if overdue else 1.0)
            self.ceiling_ratio = max(lim.floor_ratio, self.ceiling_ratio - drop * dt)
        ratio = 1.0 + self.gain * (v_down_m_s - self.rate_m_s)
        return self.hover_thrust_n * min(self.ceiling_ratio, max(lim.floor_ratio, ratio))


class TouchdownDetector:
    """Landed: with thrust commanded well below hover the vehicle does not accelerate down and does not move,
    over a window of fresh IMU data. In the air that thrust would accelerate it down by a tenth of g and more;
    on the ground the ground holds it. A gap in the data (a link drop) restarts the window. At the floor
    thrust for `floor_hold_s` without acceleration it is on the ground whatever the vertical speed reads
    (in the air it would long have fallen onto it): the last word when the speed estimate has drifted."""

    def __init__(self, window_s: float, accel_tol_g: float, max_thrust_ratio: float, g_m_s2: float,
                 still_m_s: float = 0.1, max_gap_s: float = 0.03, floor_ratio: float = 0.7,
                 floor_hold_s: float = 2.0) -> None:
        self.window_s = window_s
        self.accel_tol_m_s2 = accel_tol_g * g_m_s2
        self.max_thrust_ratio = max_thrust_ratio
        self.still_m_s = still_m_s
        self.max_gap_s = max_gap_s
        self.floor_ratio = floor_ratio
        self.floor_hold_s = floor_hold_s
        self._accels: deque[tuple[float, float]] = deque()
        self._since: float | None = None
        self._floor_since: float | None = None
        self._last_sample_t: float | None = None

    def update(self, now_s: float, accels: list[tuple[float, float]], thrust_ratio: float,
               v_down_m_s: float) -> bool:
        """Feed (t, bias-free downward acceleration) of the new IMU samples, the commanded thrust over hover
        thrust and the vertical speed; True once landed."""
        for t, a in accels:
            if self._last_sample_t is not None and t - self._last_sample_t > self.max_gap_s:
                self._restart()
            self._last_sample_t = t
            self._accels.append((t, a))
        if self._last_sample_t is None or now_s - self._last_sample_t > self.max_gap_s + 0.05:
            self._restart()  # no fresh data this step: nothing may be concluded across the gap
            return False
        at_floor = thrust_ratio <= self.floor_ratio + 0.02
        self._floor_since = (self._floor_since or now_s) if at_floor else None
        settled = at_floor and now_s - self._floor_since >= self.floor_hold_s
        if thrust_ratio > self.max_thrust_ratio or (abs(v_down_m_s) > self.still_m_s and not settled):
            self._since = None
            return False
        if self._since is None:
            self._since = now_s
        while self._accels and self._accels[0][0] < self._since:
            self._accels.popleft()
        if now_s - self._since < self.window_s or not self._accels:
            return False
        if self._accels[-1][0] - self._accels[0][0] < self.window_s - 2.0 * self.max_gap_s:
            return False
        mean = sum(a for _, a in self._accels) / len(self._accels)
        return abs(mean) <= self.accel_tol_m_s2

    def _restart(self) -> None:
        self._accels.clear()
        self._since = None
        self._floor_since = None
