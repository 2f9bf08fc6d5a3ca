"""Motion-capture ("Vicon") estimator with the visual SLAM's timing characteristics.

It reads the evaluation channel and hands the executive what PTAM would: poses at a
jittering 10-40 Hz, 80.6 ms late, noisy, with dropouts, nothing below ~15 cm (the camera
is too close to the floor, paper Section 7), and optionally a rotational map drift that
grows with distance travelled and that `realign` removes (paper Section 8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimators.base import Estimator, EstimatorContext, PoseEstimate, PoseFlag, RealignResult, TrackingQuality
from hal.frames import R_IH, rotation_about
from hal.ranges import above, check_range, check_ranges, closed
from hal.types import SensorBatch


@dataclass(frozen=True)
class MocapParams:
    """Timing and error model; defaults follow the paper's description of PTAM on the Atom."""

    min_rate_hz: float = 10.0
    max_rate_hz: float = 40.0
    delay_s: float = 0.0806
    position_noise_m: float = 0.002
    attitude_noise_rad: float = 0.002
    dropout_rate_hz: float = 0.0  # mean rate at which dropouts start
    dropout_duration_s: float = 0.3
    blind_height_m: float = 0.15  # no pose below this camera height above the ground
    map_drift_deg_per_m: float = 0.0  # rotational map drift per metre travelled
    outages_s: tuple[tuple[float, float], ...] = ()  # scheduled tracking losses: (start_s, duration_s)

    def validate(self) -> None:
        check_ranges(self, MOCAP_RANGES)
        if not self.min_rate_hz <= self.max_rate_hz:
            raise ValueError(f"min_rate_hz/max_rate_hz: need 0 < min <= max, got {self.min_rate_hz}, {self.max_rate_hz}")
        if len(self.outages_s) > 64:
            raise ValueError(f"outages_s: at most 64 outages, got {len(self.outages_s)}")
        for i, (start, duration) in enumerate(self.outages_s):
            check_range(f"outages_s[{i}][0]", start, closed(0.0, 86400.0))
            check_range(f"outages_s[{i}][1]", duration, above(0.0, 86400.0))


MOCAP_RANGES = {
    "min_rate_hz": above(0.0, 1000.0), "max_rate_hz": above(0.0, 1000.0), "delay_s": closed(0.0, 1.0),
    "position_noise_m": closed(0.0, 1.0), "attitude_noise_rad": closed(0.0, 0.5), "dropout_rate_hz": closed(0.0, 100.0),
    "dropout_duration_s": closed(0.0, 60.0), "blind_height_m": closed(0.0, 10.0), "map_drift_deg_per_m": closed(0.0, 90.0),
}


class MocapEstimator(Estimator):
    """Ground truth dressed up as the SLAM pose: the executive's reference estimator."""

    description = "Motion capture from the evaluation channel with SLAM timing (delay, jitter, dropouts, drift)"
    Params = MocapParams
    needs_evaluation_channel = True

    def __init__(self, params: MocapParams | None, context: EstimatorContext) -> None:
        self.params = params = params or MocapParams()
        params.validate()
        if context.evaluation is None:
            raise ValueError("the mocap estimator needs a backend with an evaluation channel (ground truth)")
        self._truth = context.evaluation
        calibration = context.calibration
        self._camera_below_body_m = calibration.t_H_cam_m[2] if calibration is not None else 0.0
        self._rng = np.random.default_rng([context.seed, 0x3C0])
        self._next_capture_s = self._interval()
        self._dropout_until_s = -1.0
        self._last_drop_check_s = 0.0
        self.R_MI = np.eye(3)  # map frame drift relative to I
        self.t_MI = np.zeros(3)
        self._last_r_I: np.ndarray | None = None

    def _interval(self) -> float:
        p = self.params
        return float(self._rng.uniform(1.0 / p.max_rate_hz, 1.0 / p.min_rate_hz))

    def update(self, batch: SensorBatch) -> list[PoseEstimate]:
        out: list[PoseEstimate] = []
        p = self.params
        while self._next_capture_s + p.delay_s <= batch.t_s + 1e-9:
            t_c = self._next_capture_s
            self._next_capture_s += self._interval()
            out.append(self._measure(t_c, t_c + p.delay_s))
        return out

    def _measure(self, t_c: float, t_available: float) -> PoseEstimate:
        p = self.params
        truth = self._truth.at(t_c)
        r_true = truth.r_I
        self._accumulate_drift(r_true)
        if self._in_dropout(t_c) or any(start <= t_c < start + d for start, d in p.outages_s):
            return PoseEstimate(t_c, t_available, TrackingQuality.LOST, flags=frozenset({PoseFlag.DROPOUT}))
        camera_height = truth.height_m - self._camera_below_body_m
        if camera_height < p.blind_height_m:
            return PoseEstimate(t_c, t_available, TrackingQuality.LOST, flags=frozenset({PoseFlag.TOO_CLOSE}))
        noise = self._rng.standard_normal(6)
        r_est = self.R_MI @ r_true + self.t_MI + p.position_noise_m * noise[:3]
        roll, pitch, yaw = (truth.euler_rad + p.attitude_noise_rad * noise[3:]).tolist()
        R_est = self.R_MI @ R_IH(roll, pitch, yaw)
        return PoseEstimate(t_c, t_available, TrackingQuality.GOOD, r_I=r_est, R_IH=R_est)

    def _in_dropout(self, t_c: float) -> bool:
        p = self.params
        if p.dropout_rate_hz > 0.0:
            dt = t_c - self._last_drop_check_s
            if t_c >= self._dropout_until_s and self._rng.random() < 1.0 - math.exp(-p.dropout_rate_hz * dt):
                self._dropout_until_s = t_c + p.dropout_duration_s
        self._last_drop_check_s = t_c
        return t_c < self._dropout_until_s

    def _accumulate_drift(self, r_I: np.ndarray) -> None:
        """Rotate the map about the horizontal axis normal to travel, keeping the estimate continuous."""
        if self._last_r_I is not None and self.params.map_drift_deg_per_m > 0.0:
            d = r_I - self._last_r_I
            dist = float(np.linalg.norm(d))
            horizontal = math.hypot(d[0], d[1])
            if dist > 0.0 and horizontal > 1e-9:
                axis = np.array([-d[1], d[0], 0.0]) / horizontal
                R_new = rotation_about(axis, math.radians(self.params.map_drift_deg_per_m) * dist) @ self.R_MI
                self.t_MI = self.t_MI + (self.R_MI - R_new) @ r_I
                self.R_MI = R_new
        self._last_r_I = r_I.copy()

    def realign(self) -> RealignResult:
        """Remove the accumulated map rotation about the current position (no position jump)."""
        angle = math.acos(max(-1.0, min(1.0, (np.trace(self.R_MI) - 1.0) / 2.0)))
        if self._last_r_I is not None:
            self.t_MI = self.t_MI + (self.R_MI - np.eye(3)) @ self._last_r_I
        self.R_MI = np.eye(3)
        return RealignResult(applied=True, rotation_rad=angle, delta_r_I=np.zeros(3))
