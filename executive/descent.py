"""Blind vertical flight from the IMU alone: vertical speed by integration, touchdown detection.

Used when no pose is available near or on the way to the ground: the blind landing after
safe thrust, and the last centimetres of a normal landing, where the camera is too close
to the floor for the map (paper Section 7).
"""

from __future__ import annotations

import math
from collections import deque

from hal.types import AttitudeEstimate, ImuSample


def specific_force_down(sample: ImuSample, attitude: AttitudeEstimate | None) -> float:
    """z_I component of the specific force (negative up), rotated with the onboard attitude estimate."""
    fx, fy, fz = sample.accel_H
    if attitude is None:
        return fz
    cr, sr = math.cos(attitude.roll_rad), math.sin(attitude.roll_rad)
    cp, sp = math.cos(attitude.pitch_rad), math.sin(attitude.pitch_rad)
    return -sp * fx + cp * sr * fy + cp * cr * fz


class TouchdownDetector:
    """Landed: the specific force stays at g although the thrust is below hover thrust, and the vertical
    speed integrated from the IMU (which feels the impact) is about zero. A steady descent at hover
    thrust also reads g, but keeps its speed."""

    def __init__(self, g_cal_m_s2: float, window_s: float, tol: float, still_m_s: float = 0.1) -> None:
        self.g_cal = g_cal_m_s2
        self.still_m_s = still_m_s
        self.window_s = window_s
        self.tol = tol
        self._samples: deque[tuple[float, float]] = deque()
        self._low_thrust_since: float | None = None

    def update(self, now_s: float, imu: tuple[ImuSample, ...], thrust_ratio: float, v_down_m_s: float) -> bool:
        """Feed new IMU samples, the commanded thrust over hover thrust and the vertical speed; True once landed."""
        for s in imu:
            self._samples.append((s.t_s, math.sqrt(s.accel_H[0] ** 2 + s.accel_H[1] ** 2 + s.accel_H[2] ** 2)))
        while self._samples and self._samples[0][0] < now_s - self.window_s:
            self._samples.popleft()
        if thrust_ratio > 1.0 - 2.0 * self.tol or abs(v_down_m_s) > self.still_m_s:
            self._low_thrust_since = None
            return False
        if self._low_thrust_since is None:
            self._low_thrust_since = now_s
        if now_s - self._low_thrust_since < self.window_s or not self._samples:
            return False
        mean_force = sum(f for _, f in self._samples) / len(self._samples)
        return mean_force >= self.g_cal * (1.0 - self.tol)


class BlindDescent:
    """Level descent at a set rate: vertical speed from integrated specific force, thrust around hover."""

    def __init__(self, g_cal_m_s2: float, hover_thrust_n: float, rate_m_s: float, gain: float,
                 v_down_m_s: float = 0.0, hold_ratio: float | None = None) -> None:
        self.g_cal = g_cal_m_s2
        self.hover_thrust_n = hover_thrust_n
        self.rate_m_s = rate_m_s
        self.gain = gain
        self.v_down_m_s = v_down_m_s
        self.hold_ratio = hold_ratio  # a fixed fraction of hover thrust: the last centimetres of a landing
        self._last_t: float | None = None

    def update(self, imu: tuple[ImuSample, ...], attitude: AttitudeEstimate | None) -> float:
        """Integrate the new IMU samples; return the thrust to command (N)."""
        for s in imu:
            if self._last_t is not None:
                self.v_down_m_s += (specific_force_down(s, attitude) + self.g_cal) * (s.t_s - self._last_t)
            self._last_t = s.t_s
        if self.hold_ratio is not None:
            return self.hover_thrust_n * self.hold_ratio
        ratio = 1.0 + self.gain * (self.v_down_m_s - self.rate_m_s)
        return self.hover_thrust_n * min(1.2, max(0.7, ratio))
