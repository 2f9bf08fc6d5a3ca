"""The vertical channel: height and vertical speed from the IMU, held to the barometer and to good poses.

A four-state Kalman filter in I (z down): height z, vertical speed v, the accelerometer's bias along
z_I and the barometer's offset. The IMU drives it (specific force rotated with the onboard attitude,
plus the calibrated g); barometer samples and the estimator's good poses correct it, so the blind
phases (takeoff before tracking, safe thrust, the blind landing) never trust an open-loop integral
of the accelerometer: a bias step is learnt from the barometer instead of being flown. A gap in the
IMU data is bridged without integrating a stale sample over it, with the uncertainty grown instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from executive.descent import specific_force_down
from hal.types import AttitudeEstimate, BaroSample, ImuSample

Z, V, B, O = 0, 1, 2, 3
GATE_SIGMA = 5.0  # a pose height further than this from the filter is not fused
REANCHOR_AFTER = 3  # ...and after this many in a row, the filter's height moves to the poses
BARO_REANCHOR_AFTER = 10  # a barometer this far off for this many readings in a row has a new zero


@dataclass(frozen=True)
class VerticalParams:
    """Noise of the vertical filter (continuous-time densities; measurement standard deviations)."""

    accel_noise_m_s2_sqrt_hz: float = 0.15  # vibration and attitude error in the vertical specific force
    accel_bias_walk_m_s3_sqrt_hz: float = 0.02  # lets a bias step be learnt within seconds
    baro_noise_m: float = 0.12
    baro_offset_walk_m_sqrt_s: float = 0.01  # weather and ground effect
    pose_noise_m: float = 0.03  # includes the pose's delay at a slow climb
    max_imu_gap_s: float = 0.03  # a longer silence between samples is a data gap
    gap_accel_m_s2: float = 2.0  # what the vehicle may have done during a gap (1 sigma)

    def validate(self) -> None:
        for name in ("accel_noise_m_s2_sqrt_hz", "accel_bias_walk_m_s3_sqrt_hz", "baro_noise_m",
                     "baro_offset_walk_m_sqrt_s", "pose_noise_m", "max_imu_gap_s", "gap_accel_m_s2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")


class VerticalEstimator:
    """Baro-inertial height and vertical speed; `ready` once it has IMU data and a height reference."""

    def __init__(self, g_m_s2: float, params: VerticalParams = VerticalParams()) -> None:
        self.params = params
        self.g = g_m_s2
        self.x = np.zeros(4)
        self.P = np.diag([0.1 ** 2, 0.05 ** 2, 0.2 ** 2, 0.0])
        self._last_imu_t: float | None = None
        self._has_baro = False
        self.last_gap_s = 0.0  # length of the newest data gap (0: none since the last report)
        self.last_sample_t: float | None = None
        self._rejected_in_row = 0
        self._baro_rejected_in_row = 0

    # -- outputs -------------------------------------------------------------------------------------
    @property
    def height_m(self) -> float:
        return -float(self.x[Z])

    @property
    def v_down_m_s(self) -> float:
        return float(self.x[V])

    @property
    def v_std_m_s(self) -> float:
        return math.sqrt(max(0.0, float(self.P[V, V])))

    @property
    def accel_bias_m_s2(self) -> float:
        return float(self.x[B])

    @property
    def has_baro(self) -> bool:
        return self._has_baro

    def vertical_accel(self, sample: ImuSample, attitude: AttitudeEstimate | None) -> float:
        """Downward acceleration of one IMU sample, bias removed (0 when the vehicle is at rest or in steady flight)."""
        return specific_force_down(sample, attitude) + self.g - float(self.x[B])

    # -- inputs --------------------------------------------------------------------------------------
    def predict(self, samples: tuple[ImuSample, ...], attitude: AttitudeEstimate | None) -> None:
        """Integrate the IMU samples of one step; a gap between samples adds uncertainty instead of motion."""
        p = self.params
        z, v, b = float(self.x[Z]), float(self.x[V]), float(self.x[B])
        dt_total = gap_total = 0.0
        for s in samples:
            if self._last_imu_t is None:
                self._last_imu_t = s.t_s
                continue
            dt = s.t_s - self._last_imu_t
            self._last_imu_t = s.t_s
            if dt <= 0.0:
                continue
            a = 0.0
            if not all(math.isfinite(v) for v in s.accel_H):
                continue  # a sample a backend let through unchecked: skipped, never integrated
            if dt > p.max_imu_gap_s:
                self.last_gap_s = max(self.last_gap_s, dt)
                gap_total += dt
            else:
                a = specific_force_down(s, attitude) + self.g - b
            z += v * dt + 0.5 * a * dt * dt
            v += a * dt
            dt_total += dt
        if samples:
            self.last_sample_t = samples[-1].t_s
        if dt_total > 0.0:
            self.x[Z], self.x[V] = z, v
            self._propagate_covariance(dt_total, gap_total)

    def _propagate_covariance(self, dt: float, gap_s: float) -> None:
        p = self.params
        coupled = dt - gap_s  # the bias acted only while samples were integrated
        F = np.array([[1.0, dt, -0.5 * coupled * coupled, 0.0], [0.0, 1.0, -coupled, 0.0], [0.0, 0.0, 1.0, 0.0],
                      [0.0, 0.0, 0.0, 1.0]])
        qa = p.accel_noise_m_s2_sqrt_hz ** 2 + p.gap_accel_m_s2 ** 2 * gap_s
        Q = np.zeros((4, 4))
        Q[0, 0], Q[0, 1], Q[1, 0], Q[1, 1] = qa * dt ** 3 / 3.0, qa * dt ** 2 / 2.0, qa * dt ** 2 / 2.0, qa * dt
        Q[B, B] = p.accel_bias_walk_m_s3_sqrt_hz ** 2 * dt
        Q[O, O] = p.baro_offset_walk_m_sqrt_s ** 2 * dt
        self.P = F @ self.P @ F.T + Q

    def update_baro(self, samples: tuple[BaroSample, ...]) -> None:
        """Barometric altitude (above an arbitrary reference): altitude = -z + offset."""
        for s in samples:
            if not math.isfinite(s.altitude_m):
                continue
            h = np.array([-1.0, 0.0, 0.0, 1.0])
            r = self.params.baro_noise_m ** 2
            if self._has_baro and (s.altitude_m - float(h @ self.x)) ** 2 > GATE_SIGMA ** 2 * (h @ self.P @ h + r):
                self._baro_rejected_in_row += 1  # a step of its reference (a sensor swap, a door): not a climb
                if self._baro_rejected_in_row < BARO_REANCHOR_AFTER:
                    continue
            if not self._has_baro or self._baro_rejected_in_row >= BARO_REANCHOR_AFTER:
                self.x[O] = s.altitude_m + self.x[Z]  # this reading defines the offset
                self.P[O, :] = self.P[:, O] = 0.0
                self.P[O, O] = self.P[Z, Z] + r
                self.P[O, Z] = self.P[Z, O] = self.P[Z, Z]
                self._has_baro = True
            self._baro_rejected_in_row = 0
            self._update(h, s.altitude_m, r)

    def update_height(self, z_I: float, std_m: float | None = None) -> None:
        """A measured height (a good pose's z), metres down. A pose far off the filter (a relocalisation, a
        realign's jump) is not fused; if the poses stay there, the height is re-anchored on them alone."""
        if not math.isfinite(z_I):
            return
        r = (std_m or self.params.pose_noise_m) ** 2
        if (z_I - self.x[Z]) ** 2 > GATE_SIGMA ** 2 * (self.P[Z, Z] + r):
            self._rejected_in_row += 1
            if self._rejected_in_row >= REANCHOR_AFTER:
                self.x[O] += z_I - self.x[Z]  # the barometer keeps its reading: its offset moves with the anchor
                self.x[Z] = z_I
                self.P[Z, :] = self.P[:, Z] = 0.0
                self.P[Z, Z] = r
                self._rejected_in_row = 0
            return
        self._rejected_in_row = 0
        self._update(np.array([1.0, 0.0, 0.0, 0.0]), z_I, r)

    def update_at_rest(self) -> None:
        """Resting on the ground (preflight): vertical speed zero."""
        self._update(np.array([0.0, 1.0, 0.0, 0.0]), 0.0, 0.01 ** 2)

    def shift(self, delta_z_m: float) -> None:
        """The pose frame jumped by delta (realign): keep the height consistent with it."""
        self.x[Z] += delta_z_m
        self.x[O] += delta_z_m

    def _update(self, h: np.ndarray, y: float, r: float) -> None:
        innovation = y - float(h @ self.x)
        s = float(h @ self.P @ h) + r
        k = self.P @ h / s
        self.x = self.x + k * innovation
        self.P = self.P - np.outer(k, h @ self.P)
        self.P = 0.5 * (self.P + self.P.T)


class VerticalSpeedLoop:
    """Thrust for a wanted vertical speed on the filter: the hover thrust as feed-forward, proportional action on
    the speed error and an integral that learns the true hover thrust (the battery, the model's error)."""

    def __init__(self, hover_n: float, gain_per_m_s: float, integral_per_m: float, min_n: float,
                 max_n: float) -> None:
        self.hover_n = hover_n
        self.gain = gain_per_m_s
        self.integral_gain = integral_per_m
        self.min_n, self.max_n = min_n, max_n
        self._last_t: float | None = None

    def thrust(self, now_s: float, v_up_wanted: float, v_up: float) -> float:
        dt = 0.0 if self._last_t is None else max(0.0, now_s - self._last_t)
        self._last_t = now_s
        error = v_up_wanted - v_up
        thrust = self.hover_n * (1.0 + self.gain * error)
        if self.min_n < thrust < self.max_n:  # no windup against the bounds
            self.hover_n += self.hover_n * self.integral_gain * error * dt
        return min(self.max_n, max(self.min_n, thrust))
