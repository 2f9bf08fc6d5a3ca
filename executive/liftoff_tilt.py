"""The tilt "level" really is after lift-off: the gyro integrated from the pad against the onboard attitude.

On the pad the accelerometer says where down is. After lift-off the gyro follows the body, while the
onboard attitude holds its own idea of level (its calibration error, the thrust axis against the IMU:
the trim). Their difference is the tilt a level command flies at, and a blind takeoff (paper Section 7)
commands it away: uncorrected, 0.75 deg drifted the vehicle at 0.13 m/s^2 off the patch it had to map, so
the bootstrap never came (nominal campaign cases 5 and 76, fault case 1239: 2-4 m blind, out of the fence).
Trusted only for a while after the rest, before the gyro's own drift matters.
"""

from __future__ import annotations

import math

import numpy as np

from hal.frames import R_IH as rotation_from_euler
from hal.frames import euler_from_matrix, orthonormalize, so3_exp
from hal.types import SensorBatch

MAX_GAP_S = 0.1  # a longer silence of the IMU (a link drop) ends the estimate


class LiftoffTilt:
    """(roll, pitch) of the body minus the onboard attitude's, from the rest on the pad on."""

    def __init__(self, max_age_s: float = 30.0, max_tilt_rad: float = 0.025, time_constant_s: float = 0.5) -> None:
        self.max_age_s = max_age_s
        self.max_tilt_rad = max_tilt_rad
        self.time_constant_s = time_constant_s
        self._accel_sum = np.zeros(3)
        self._gyro_sum = np.zeros(3)
        self._rest_count = 0
        self._rest_t: float | None = None
        self._R_IH: np.ndarray | None = None
        self._last_t: float | None = None
        self._tilt: np.ndarray | None = None
        self._tilt_t = 0.0
        self.rest_offset_rad: np.ndarray | None = None  # body minus onboard (roll, pitch) on the pad
        self.rest_yaw_rad: float | None = None  # the onboard yaw on the pad
        self._onboard_sum = np.zeros(4)  # roll, pitch, cos yaw, sin yaw of the onboard attitudes at rest
        self._onboard_count = 0

    def at_rest(self, batch: SensorBatch) -> None:
        """Resting on the pad: gravity and the gyro's bias from the samples so far; the body level there."""
        for s in batch.imu:
            if all(math.isfinite(v) for v in (*s.accel_H, *s.gyro_H)):
                self._accel_sum += s.accel_H
                self._gyro_sum += s.gyro_H
                self._rest_count += 1
                self._last_t = s.t_s
        if self._rest_count:
            fx, fy, fz = self._accel_sum / self._rest_count
            roll, pitch = math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz))
            self._R_IH = rotation_from_euler(roll, pitch, 0.0)
            self._rest_t = batch.t_s
            self._tilt = None
            att = batch.attitude
            if att is not None and all(math.isfinite(v) for v in (att.roll_rad, att.pitch_rad, att.yaw_rad)):
                # the mean of the rest's onboard attitudes: one is off by its noise (9 mrad in the sim, 0.09 m/s^2)
                self._onboard_sum += (att.roll_rad, att.pitch_rad, math.cos(att.yaw_rad), math.sin(att.yaw_rad))
                self._onboard_count += 1
                mean = self._onboard_sum / self._onboard_count
                self.rest_offset_rad = np.array([roll - mean[0], pitch - mean[1]])
                self.rest_yaw_rad = math.atan2(mean[3], mean[2])

    def update(self, batch: SensorBatch) -> None:
        """In flight: the body on the gyro, compared with the onboard attitude of this batch."""
        if self._R_IH is None:
            return
        bias = self._gyro_sum / self._rest_count
        for s in batch.imu:
            if not all(math.isfinite(v) for v in s.gyro_H):
                continue
            if self._last_t is not None and s.t_s - self._last_t > MAX_GAP_S:
                self._R_IH = self._tilt = None  # the rotation over the gap is unknown: no longer trusted
                return
            if self._last_t is not None and s.t_s > self._last_t:
                self._R_IH = self._R_IH @ so3_exp((np.asarray(s.gyro_H) - bias) * (s.t_s - self._last_t))
            self._last_t = s.t_s
        self._R_IH = orthonormalize(self._R_IH)
        att = batch.attitude
        if att is None or not (math.isfinite(att.roll_rad) and math.isfinite(att.pitch_rad)) or not batch.imu:
            return
        body = np.array(euler_from_matrix(self._R_IH)[:2])
        tilt = body - np.array([att.roll_rad, att.pitch_rad])
        if self._tilt is None:
            self._tilt = tilt
        else:
            dt = batch.t_s - self._tilt_t
            self._tilt = self._tilt + min(1.0, max(0.0, dt) / self.time_constant_s) * (tilt - self._tilt)
        self._tilt_t = batch.t_s

    def pad_offset_rad(self) -> np.ndarray | None:
        """Body minus onboard (roll, pitch) on the pad, or None when there is none or it is larger than a trim
        error can be. Level on the pad's gravity, so a horizontal accelerometer bias reads as no acceleration."""
        if self.rest_offset_rad is None or float(np.linalg.norm(self.rest_offset_rad)) > self.max_tilt_rad:
            return None
        return self.rest_offset_rad.copy()

    def tilt_rad(self, now_s: float) -> tuple[float, float] | None:
        """The tilt a level command flies at; None before lift-off data, once too old to trust, or when it is
        larger than an autopilot's trim error can be (a gyro fault, not a trim: level is then the safer guess)."""
        if self._tilt is None or self._rest_t is None or now_s - self._rest_t > self.max_age_s:
            return None
        if float(np.linalg.norm(self._tilt)) > self.max_tilt_rad:
            return None
        return float(self._tilt[0]), float(self._tilt[1])
