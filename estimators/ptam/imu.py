"""Inertial dead reckoning before the map exists: rest detection, levelling from gravity, strapdown.

The strapdown's tilt leans on the autopilot's gravity-aided attitude estimate (`level_with`): the gyro alone
tilts by its angle random walk (0.1 deg in 8 s of blind flight, a 0.17 m anchor error for a late bootstrap).

Specific force is in the body frame H (it reads (0, 0, -g) at rest); the inertial frame I has
z pointing down, so the body acceleration is a_I = R_IH f_H + g e_z.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from hal.frames import R_IH, R_z, orthonormalize, rotation_between, so3_exp
from hal.types import AttitudeEstimate, ImuSample

E_Z = np.array([0.0, 0.0, 1.0])
MAX_IMU_GAP_S = 0.1  # samples further apart than this: the motion between them is unknown, not integrated


def attitude_from_gravity(mean_accel_H: np.ndarray, yaw_rad: float) -> np.ndarray:
    """R_IH levelled by the specific force at rest (it must map onto -g e_z), with the given yaw."""
    R_level = rotation_between(np.asarray(mean_accel_H, float), -E_Z)
    current_yaw = math.atan2(R_level[1, 0], R_level[0, 0])
    return R_z(yaw_rad - current_yaw) @ R_level


class RestDetector:
    """Latching detector of the vehicle at rest before its first motion (the INS's zero-velocity phase).

    Running sums keep the cost per sample flat however long the vehicle idles on the pad.
    """

    def __init__(self, window_s: float = 0.2, accel_tol_m_s2: float = 0.15, gyro_tol_rad_s: float = 0.01,
                 reference_samples: int = 400) -> None:
        self.window_s = window_s
        self.accel_tol = accel_tol_m_s2
        self.gyro_tol = gyro_tol_rad_s
        self.min_samples = 40
        self._recent: deque[ImuSample] = deque()
        self._recent_sum = np.zeros(3)
        self._reference: deque[np.ndarray] = deque(maxlen=reference_samples)
        self._reference_sum = np.zeros(3)
        self._rest_sum = np.zeros(3)
        self._rest_count = 0
        self.moved = False

    def add(self, sample: ImuSample) -> bool:
        """Feed one sample; True while the vehicle has not moved since the start."""
        if self.moved:
            return False
        accel = np.array(sample.accel_H, float)
        self._recent.append(sample)
        self._recent_sum += accel
        while self._recent and self._recent[0].t_s < sample.t_s - self.window_s:
            self._recent_sum -= self._recent.popleft().accel_H
        gyro = np.array(sample.gyro_H)
        if self._rest_count >= self.min_samples:
            reference = self._reference_sum / len(self._reference)
            mean_recent = self._recent_sum / len(self._recent)
            if (np.linalg.norm(mean_recent - reference) > self.accel_tol / 3
                    or np.linalg.norm(accel - reference) > self.accel_tol * 3
                    or np.linalg.norm(gyro) > self.gyro_tol * 5):
                self.moved = True
                return False
        if len(self._reference) == self._reference.maxlen:
            self._reference_sum -= self._reference[0]
        self._reference.append(accel)
        self._reference_sum += accel
        self._rest_sum += accel
        self._rest_count += 1
        return True

    @property
    def window(self) -> list[ImuSample]:
        """The samples of the last detection window."""
        return list(self._recent)

    @property
    def mean_accel_H(self) -> np.ndarray | None:
        """Mean specific force over the whole rest so far (gravity in H), None before the first sample."""
        return self._rest_sum / self._rest_count if self._rest_count else None


class Strapdown:
    """Inertial dead reckoning from a known start at rest: gyro attitude, integrated specific force."""

    def __init__(self, start_r_I: np.ndarray, start_yaw_rad: float, g_m_s2: float) -> None:
        self.start_r_I = np.asarray(start_r_I, float)
        self.start_yaw_rad = start_yaw_rad
        self.g = g_m_s2
        self.R_IH = R_z(start_yaw_rad)
        self.v_I = np.zeros(3)
        self.r_I = self.start_r_I.copy()
        self.t_s: float | None = None
        self.rest = RestDetector()
        self.gyro_bias_H = np.zeros(3)  # what the attitude filter learnt before a restart handed back to the INS
        self.tilt_known_t_s: float | None = None  # the last sample levelled from gravity at rest
        self._onboard_rest_sum = np.zeros(3)  # the autopilot's gravity direction in H, summed over the rest
        self._onboard_rest_count = 0
        self._onboard_offset_H: np.ndarray | None = None  # levelled from gravity minus the autopilot's, at rest
        self._onboard_t_s: float | None = None

    def add(self, sample: ImuSample) -> None:
        """Propagate with one sample; while at rest, hold the start pose and level from gravity.

        When the first motion is detected, the samples of the detector's window are replayed from
        the rest state, so the start of the motion is not lost to the detection delay.
        """
        was_moving = self.rest.moved
        at_rest = self.rest.add(sample)
        if at_rest:
            mean = self.rest.mean_accel_H
            self.g = float(np.linalg.norm(mean))
            self.R_IH = attitude_from_gravity(mean, self.start_yaw_rad)
            self.v_I = np.zeros(3)
            self.r_I = self.start_r_I.copy()
            self.t_s = self.tilt_known_t_s = sample.t_s
            return
        if not was_moving:
            window = [s for s in self.rest.window if s.t_s < sample.t_s]
            if window:
                self.t_s = window[0].t_s
                for s in window[1:]:
                    self._propagate(s)
        self._propagate(sample)

    def level_with(self, onboard: AttitudeEstimate, tau_s: float) -> None:
        """Steer the tilt towards the autopilot's (time constant `tau_s`), offset by what the two disagreed at rest.

        The autopilot believes its trim is level and the rest levelling absorbs the accelerometer's bias, so
        the two differ by a body-fixed offset: learnt on the pad, then added to every onboard reading. Yaw is
        the gyro's alone (the onboard yaw drifts)."""
        if tau_s <= 0.0 or (self._onboard_t_s is not None and onboard.t_s <= self._onboard_t_s):
            return
        dt = 0.0 if self._onboard_t_s is None else min(onboard.t_s - self._onboard_t_s, MAX_IMU_GAP_S)
        self._onboard_t_s = onboard.t_s
        down_H = R_IH(onboard.roll_rad, onboard.pitch_rad, 0.0).T @ E_Z
        if not self.rest.moved:
            self._onboard_rest_sum += down_H
            self._onboard_rest_count += 1
            return
        if self._onboard_offset_H is None:
            if self._onboard_rest_count == 0 or self.rest.mean_accel_H is None:
                return
            rest_down_H = -self.rest.mean_accel_H / np.linalg.norm(self.rest.mean_accel_H)
            self._onboard_offset_H = rest_down_H - self._onboard_rest_sum / self._onboard_rest_count
        target_H = down_H + self._onboard_offset_H
        target_H /= np.linalg.norm(target_H)
        error_H = np.cross(target_H, self.R_IH.T @ E_Z)  # the rotation that takes the tilt onto the target
        self.R_IH = orthonormalize(self.R_IH @ so3_exp(error_H * dt / tau_s))

    def _propagate(self, sample: ImuSample) -> None:
        if self.t_s is None:
            self.t_s = sample.t_s
            return
        dt = sample.t_s - self.t_s
        self.t_s = sample.t_s
        if dt <= 0 or dt > MAX_IMU_GAP_S:
            return
        w = np.asarray(sample.gyro_H) - self.gyro_bias_H
        R_mid = self.R_IH @ so3_exp(w * dt / 2.0)
        a_I = R_mid @ np.asarray(sample.accel_H) + self.g * E_Z
        self.R_IH = orthonormalize(self.R_IH @ so3_exp(w * dt))
        self.r_I = self.r_I + self.v_I * dt + 0.5 * a_I * dt * dt
        self.v_I = self.v_I + a_I * dt
