"""The scale EKF (after Nuetzi, Weiss, Scaramuzza, Siegwart 2010): IMU acceleration fused with the
visual position to estimate the metric scale of the map and keep it consistent.

State in I (z down): body position p (m), velocity v (m/s), accelerometer bias b_H (m/s^2, body
frame) and the scale lambda (metres per map unit). Prediction integrates a_I = R_IH (f_H - b_H) + g e_z;
the measurement is the visual camera position z = (p + R_IH t_H_cam - t_IM) / lambda (map units,
rotated into I). The lever arm matters: the camera swings with the tilt that makes the
accelerations, so ignoring it biases the scale by about |t_H_cam| w^2 / g (percent-level here).

Once the scale is known (its std below `free_scale_std`) its updates are bounded, per update and by a
budget that refills at a slow rate: the map's scale does not change fast, but in a hover an accelerometer
bias step looks like a scale change (both explain a vertical position drift), and an unbounded filter
would take the scale several percent off within a second; bounded, the bias state takes it up instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimators.ptam.imu import MAX_IMU_GAP_S

E_Z = np.array([0.0, 0.0, 1.0])
P, V, B, L = slice(0, 3), slice(3, 6), slice(6, 9), 9
CHI2_3DOF_999 = 16.27
_P_V = (np.arange(3), np.arange(3, 6))  # the position-from-velocity block's diagonal
_DIAG = (np.arange(10), np.arange(10))


@dataclass(frozen=True)
class ScaleEkfParams:
    """Noise densities (continuous time) and the initial uncertainty of the scale."""

    accel_noise_m_s2_sqrt_hz: float = 0.02
    accel_bias_walk_m_s3_sqrt_hz: float = 0.002
    scale_walk_per_sqrt_s: float = 0.0005
    vision_noise_m: float = 0.003  # map units (~ metres)
    initial_velocity_std_m_s: float = 0.1
    initial_bias_std_m_s2: float = 0.05
    gap_position_std_m: float = 1.0  # added after a gap in the IMU samples, so vision re-seats the motion
    gap_velocity_std_m_s: float = 1.0
    free_scale_std: float = 0.021  # above this std (a metric bootstrap's is 0.02) the scale converges freely
    max_scale_step: float = 0.0005  # relative change of a known scale in one update
    scale_rate_per_s: float = 0.005  # ... and sustained, the budget's refill rate (a growing map drifts ~0.5 %/s)
    max_scale_budget: float = 0.01  # ... and at most in one go
    bias_step_std_m_s2: float = 0.1  # the bias's std after a clipped scale update (a bias step is likelier)


class ScaleEkf:
    """Ten-state EKF; `scale` and its standard deviation are what the estimator reads."""

    def __init__(self, params: ScaleEkfParams, g_m_s2: float) -> None:
        self.params = params
        self.g = g_m_s2
        self.x = np.zeros(10)
        self.x[L] = 1.0
        self.P = np.eye(10)
        self.t_s: float | None = None
        self.initialized = False
        self.rejected_in_row = 0
        self.scale_budget = 0.0  # relative scale change available to the next updates

    def initialize(self, t_s: float, p_I: np.ndarray, v_I: np.ndarray, scale: float, scale_std: float,
                   t_IM: np.ndarray | None = None, lever_I: np.ndarray | None = None) -> None:
        """Start at a metric body position p_I (camera at p_I + lever_I ~ scale z + t_IM); its uncertainty
        carries the scale's."""
        pr = self.params
        self.x = np.concatenate((p_I, v_I, np.zeros(3), [scale]))
        self.P = np.diag([pr.vision_noise_m ** 2] * 3 + [pr.initial_velocity_std_m_s ** 2] * 3
                         + [pr.initial_bias_std_m_s2 ** 2] * 3 + [scale_std ** 2])
        self._seat_position(np.zeros(3) if t_IM is None else t_IM, np.zeros(3) if lever_I is None else lever_I)
        self.t_s = t_s
        self.initialized = True
        self.rejected_in_row = 0
        self.scale_budget = pr.max_scale_budget

    def _seat_position(self, t_IM: np.ndarray, lever_I: np.ndarray) -> None:
        """Covariance of a position just read off the map, p + lever = scale z + t_IM: vision's noise plus the scale's
        share, and every correlation the scale has. Without that share the next update took the scale as known
        from that position (campaign nominal case 56: std 0.036 to 0.007 in one update after a re-seat, and the
        scale then never moved off a value 4-10 % wrong)."""
        z = (self.x[P] + np.asarray(lever_I, float) - np.asarray(t_IM, float)) / self.x[L]
        row = self.P[L, :].copy()
        self.P[P, :] = np.outer(z, row)
        self.P[:, P] = self.P[P, :].T
        self.P[P, P] = np.eye(3) * self.params.vision_noise_m ** 2 + row[L] * np.outer(z, z)

    @property
    def scale(self) -> float:
        return float(self.x[L])

    @property
    def scale_std(self) -> float:
        return math.sqrt(max(float(self.P[L, L]), 0.0))

    @property
    def position(self) -> np.ndarray:
        return self.x[P].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[V].copy()

    def predict(self, t_s: float, accel_H: np.ndarray, R_IH: np.ndarray) -> None:
        """Propagate to t_s with the specific force measured over the step (200 Hz: no temporaries beyond F)."""
        if not self.initialized or self.t_s is None:
            return
        dt = t_s - self.t_s
        if dt <= 0:
            return
        self.t_s = t_s
        pr = self.params
        if dt > MAX_IMU_GAP_S:  # samples lost (an estimator that stalled): the motion over the gap is unknown
            self.P[_DIAG] += (pr.gap_position_std_m ** 2,) * 3 + (pr.gap_velocity_std_m_s ** 2,) * 3 + (0.0,) * 4
            return
        self.scale_budget = min(self.scale_budget + pr.scale_rate_per_s * dt, pr.max_scale_budget)
        a = R_IH @ (np.asarray(accel_H) - self.x[B]) + self.g * E_Z
        self.x[P] += self.x[V] * dt + 0.5 * a * dt * dt
        self.x[V] += a * dt
        F = np.eye(10)
        F[_P_V] = dt
        F[P, B] = -0.5 * R_IH * dt * dt
        F[V, B] = -R_IH * dt
        qa = pr.accel_noise_m_s2_sqrt_hz ** 2 * dt
        self.P = F @ self.P @ F.T
        self.P[_DIAG] += (qa * dt * dt / 3.0,) * 3 + (qa,) * 3 + (pr.accel_bias_walk_m_s3_sqrt_hz ** 2 * dt,) * 3 + (
            pr.scale_walk_per_sqrt_s ** 2 * dt,)

    def update(self, z_map: np.ndarray, t_IM: np.ndarray, lever_I: np.ndarray, noise_m: float | None = None) -> bool:
        """Fuse a visual camera position (map units in I axes) with the camera's lever arm R_IH t_H_cam;
        False when the innovation is rejected."""
        if not self.initialized:
            return False
        lam = self.x[L]
        rel = self.x[P] + np.asarray(lever_I) - t_IM
        h = rel / lam
        H = np.zeros((3, 10))
        H[:, P] = np.eye(3) / lam
        H[:, L] = -rel / (lam * lam)
        sigma = self.params.vision_noise_m if noise_m is None else noise_m
        S = H @ self.P @ H.T + np.eye(3) * sigma ** 2
        y = np.asarray(z_map) - h
        if float(y @ np.linalg.solve(S, y)) > CHI2_3DOF_999:
            self.rejected_in_row += 1
            return False
        self.rejected_in_row = 0
        K = self.P @ H.T @ np.linalg.inv(S)
        known = self.scale_std <= self.params.free_scale_std
        before = float(lam)
        self.x = self.x + K @ y
        I_KH = np.eye(10) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ (np.eye(3) * sigma ** 2) @ K.T
        self.x[L] = self._bounded_scale(before, float(self.x[L])) if known else max(self.x[L], 1e-3)
        return True

    def _open_bias(self) -> None:
        """A clipped scale update: the innovation the scale may not take is most likely a bias step, so the
        bias's uncertainty is raised to a step's (its correlations kept) and the next updates estimate it."""
        floor = self.params.bias_step_std_m_s2 ** 2
        for i in range(6, 9):
            if self.P[i, i] < floor:
                factor = math.sqrt(floor / self.P[i, i])
                self.P[i, :] *= factor
                self.P[:, i] *= factor

    def _bounded_scale(self, before: float, after: float) -> float:
        """A known scale's update, limited per update and by the budget (which it spends)."""
        limit = min(self.params.max_scale_step, self.scale_budget) * before
        change = min(max(after - before, -limit), limit)
        self.scale_budget -= abs(change) / before
        if change != after - before:
            self._open_bias()
        return before + change

    def seat_scale(self, scale: float, scale_std: float, z_map: np.ndarray, t_IM: np.ndarray,
                   lever_I: np.ndarray) -> None:
        """Take a scale measured apart (the excitation's fit): the scale and its std, no correlations, and the
        position re-read off the map with it (the visual camera position z_map, map units in I axes)."""
        self.x[L] = scale
        self.P[L, :] = 0.0
        self.P[:, L] = 0.0
        self.P[L, L] = scale_std ** 2
        self.x[P] = scale * np.asarray(z_map, float) + np.asarray(t_IM, float) - np.asarray(lever_I, float)
        self._seat_position(t_IM, lever_I)
        self.rejected_in_row = 0
        self.scale_budget = self.params.max_scale_budget

    def reset_motion(self, p_I: np.ndarray, v_I: np.ndarray, t_IM: np.ndarray, lever_I: np.ndarray) -> None:
        """Re-seat position and velocity (after a relocalisation or many rejections), keep scale and bias. The
        velocity keeps its own variance when that is larger than a fresh start's: dead-reckoned for seconds while
        lost it is off by as much (0.5 m/s after 7 s, std 0.7), and held to 0.1 m/s every visual position after a
        relocalisation was rejected against it (the map found again, then lost again, frame after frame)."""
        pr = self.params
        velocity_var = np.maximum(np.diag(self.P[V, V]), pr.initial_velocity_std_m_s ** 2)
        self.x[P] = p_I
        self.x[V] = v_I
        self.P[V, :] = 0.0
        self.P[:, V] = 0.0
        self.P[V, V] = np.diag(velocity_var)
        self._seat_position(t_IM, lever_I)
        self.rejected_in_row = 0

    def rotate_about(self, R_corr: np.ndarray, pivot_I: np.ndarray) -> None:
        """Apply a realign's rotation to the state (position about the pivot, velocity)."""
        self.x[P] = R_corr @ (self.x[P] - pivot_I) + pivot_I
        self.x[V] = R_corr @ self.x[V]
        T = np.eye(10)
        T[P, P] = R_corr
        T[V, V] = R_corr
        self.P = T @ self.P @ T.T
