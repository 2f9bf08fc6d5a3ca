"""Horizontal dead reckoning for the blind phases: the accelerometer in I, its errors learnt against the poses.

A brake on the commanded accelerations (a model) knows nothing of the air: in gusts of 0.3 m/s a 6 s blind
period carried the vehicle 1.1 m, out of the geofence or back into the wall it had just passed (campaign cases
1002, 1012, 797). The drag that carries it is a force, so the accelerometer feels it. Rotated into I with the
body's attitude (the onboard attitude plus the tilt offset learnt against the estimator's attitudes: the
onboard trim error alone would read as 0.1 m/s^2) and with its horizontal bias learnt while poses come (the
mean acceleration over a window against the velocity change of the poses), it dead-reckons the seconds
until tracking is back or the vehicle is down. Never across a data gap, and only for a bounded time.
A batch carries one attitude (its newest) for all its IMU samples: each sample takes the attitude
interpolated to its own time between the batch's and the previous batch's: with the newest attitude for all
of a 50 ms batch it read 0.1-0.25 m/s^2 too little of the pitch-down after a hard brake (campaign case 1012).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from hal.frames import R_IH as rotation_from_euler
from hal.frames import euler_from_matrix, wrap_angle
from hal.types import SensorBatch

MAX_SAMPLE_GAP_S = 0.05  # a longer silence ends dead reckoning: the motion over it is unknown
MAX_ATTITUDE_GAP_S = 0.25  # attitudes further apart are not interpolated between (the newest is held)
OFFSET_HISTORY_S = 5.0
BIAS_GATE_M_S2 = 0.05  # a window's bias this far off the estimate is an outlier...
BIAS_STEP_PERSIST_S = 3.0  # ...until it has persisted this long (a bias step)
MAX_POSE_GAP_S = 0.3
MAX_OFFSET_CHANGE_RAD = 0.004  # the learnt offset moved more than this over OFFSET_HISTORY_S: not trusted


class HorizontalIns:
    """Learns while tracked (`learn`), dead-reckons from a start (`start`, then `propagate` every step)."""

    def __init__(self, g_m_s2: float, window_s: float = 3.0, time_constant_s: float = 5.0,
                 max_offset_rad: float = 0.025, max_bias_m_s2: float = 0.5, max_blind_s: float = 10.0) -> None:
        self.g = g_m_s2
        self.window_s = window_s
        self.time_constant_s = time_constant_s
        self.max_offset_rad = max_offset_rad
        self.max_bias_m_s2 = max_bias_m_s2
        self.max_blind_s = max_blind_s
        self.offset_rad = np.zeros(2)  # body (roll, pitch) minus the onboard attitude's
        self.yaw_offset_rad = 0.0  # the estimator's yaw (frame I) minus the onboard yaw (its own reference)
        self.offsets_seen = 0
        self._offsets: deque[tuple[float, np.ndarray]] = deque()  # (t, offset) of the last OFFSET_HISTORY_S
        self.bias_I = np.zeros(2)  # horizontal accelerometer error in I
        self.biases_seen = 0
        self._outlier_since: float | None = None
        self._accels: deque[tuple[float, float, float]] = deque()  # (t, ax, ay) in I, uncorrected for bias
        self._velocities: deque[tuple[float, float, float]] = deque()  # (t, vx, vy) of the poses
        self._last_sample_t: float | None = None
        self._last_attitude: tuple[float, np.ndarray] | None = None  # (t, roll pitch yaw) of the previous batch
        self._last_learn_t: float | None = None
        self.r_xy: np.ndarray | None = None  # dead-reckoned state, None when not dead-reckoning
        self.v_xy = np.zeros(2)
        self._start_t = 0.0
        self._limit_s = max_blind_s  # this start's bound on dead reckoning

    @property
    def ready(self) -> bool:
        """Enough learnt to be trusted: a bias from a full window and an attitude offset that a trim can be
        and that has held still (the offset is the autopilot's calibration: constant; one that moves is learnt
        from wrong attitudes. Case 1097: GOOD poses 0.23 m off over a texture-less pad taught 0.034 rad in 1.5 s,
        and the hold flew 4 deg of tilt blind, 3.9 m into a wall)."""
        if self.offsets_seen < 20 or self.biases_seen < 5 or len(self._offsets) < 2:
            return False
        history = np.array([o for _, o in self._offsets])
        steady = float(np.max(np.abs(history - self.offset_rad))) <= MAX_OFFSET_CHANGE_RAD
        return steady and float(np.max(np.abs(self.offset_rad))) <= self.max_offset_rad

    @property
    def dead_reckoning(self) -> bool:
        return self.r_xy is not None

    def accel_I(self, accel_H: tuple[float, float, float], roll: float, pitch: float, yaw: float) -> np.ndarray:
        """Horizontal kinematic acceleration of one sample, the learnt tilt offset applied (bias not removed)."""
        R = rotation_from_euler(roll + self.offset_rad[0], pitch + self.offset_rad[1], yaw + self.yaw_offset_rad)
        a = R @ np.asarray(accel_H, float)
        return a[:2]  # + g e_z has no horizontal part

    def samples(self, batch: SensorBatch) -> list[tuple[float, np.ndarray]]:
        """(t, horizontal acceleration in I) of the batch's IMU samples; a gap ends dead reckoning."""
        att = batch.attitude
        out = []
        if att is None or not all(math.isfinite(v) for v in (att.roll_rad, att.pitch_rad, att.yaw_rad)):
            return out
        newest = np.array([att.roll_rad, att.pitch_rad, att.yaw_rad])
        previous = self._last_attitude
        self._last_attitude = (att.t_s, newest)
        for s in batch.imu:
            if not all(math.isfinite(v) for v in s.accel_H):
                continue
            if self._last_sample_t is not None and s.t_s - self._last_sample_t > MAX_SAMPLE_GAP_S:
                self.stop()
                self._accels.clear()
                self._velocities.clear()
            if self._last_sample_t is None or s.t_s > self._last_sample_t:
                out.append((s.t_s, self.accel_I(s.accel_H, *self._attitude_at(s.t_s, previous, att.t_s, newest))))
                self._last_sample_t = s.t_s
        return out

    @staticmethod
    def _attitude_at(t_s: float, previous: tuple[float, np.ndarray] | None, t_newest: float,
                     newest: np.ndarray) -> np.ndarray:
        """(roll, pitch, yaw) at t_s, linear between the previous batch's attitude and the newest (held outside)."""
        if previous is None or not (previous[0] < t_s < t_newest) or t_newest - previous[0] > MAX_ATTITUDE_GAP_S:
            return newest
        w = (t_s - previous[0]) / (t_newest - previous[0])
        change = newest - previous[1]
        change[2] = wrap_angle(change[2])
        return previous[1] + w * change

    def learn(self, batch: SensorBatch, samples: list[tuple[float, np.ndarray]],
              pose_attitude: tuple[float, float, float] | None, pose_velocity: tuple[float, np.ndarray] | None) -> None:
        """While tracked: the attitude offsets from a good pose's (roll, pitch, yaw), the bias from the poses'
        velocity (time, v_I) against the accelerations over the window."""
        dt = 0.0 if self._last_learn_t is None else max(0.0, batch.t_s - self._last_learn_t)
        self._last_learn_t = batch.t_s
        k = min(1.0, dt / self.time_constant_s) if self.offsets_seen else 1.0
        att = batch.attitude
        if pose_attitude is not None and att is not None and math.isfinite(att.roll_rad + att.pitch_rad):
            measured = np.array(pose_attitude[:2]) - np.array([att.roll_rad, att.pitch_rad])
            self.offset_rad = np.clip(self.offset_rad + k * (measured - self.offset_rad), -0.2, 0.2)
            self._offsets.append((batch.t_s, self.offset_rad.copy()))
            while self._offsets and self._offsets[0][0] < batch.t_s - OFFSET_HISTORY_S:
                self._offsets.popleft()
            yaw_error = wrap_angle(pose_attitude[2] - att.yaw_rad - self.yaw_offset_rad)
            self.yaw_offset_rad = wrap_angle(self.yaw_offset_rad + k * yaw_error)
            self.offsets_seen += 1
        for t, a in samples:
            self._accels.append((t, float(a[0]), float(a[1])))
        if pose_velocity is not None:
            t_v, v = pose_velocity
            if self._velocities and t_v - self._velocities[-1][0] > MAX_POSE_GAP_S:
                self._velocities.clear()  # tracking was lost in between: the window starts again
            self._velocities.append((t_v, float(v[0]), float(v[1])))
        horizon = batch.t_s - 2.0 * self.window_s
        while self._accels and self._accels[0][0] < horizon:
            self._accels.popleft()
        while self._velocities and self._velocities[0][0] < horizon:
            self._velocities.popleft()
        measured_bias = self._window_bias()
        if measured_bias is not None and self.biases_seen:
            # A pose that jumped (a relocalisation, a realign) fakes a velocity change: a measurement far off the
            # bias is taken only once it has persisted (a real bias step does; case 1138 learnt 0.12 m/s^2 from one)
            if float(np.linalg.norm(measured_bias - self.bias_I)) > BIAS_GATE_M_S2:
                self._outlier_since = batch.t_s if self._outlier_since is None else self._outlier_since
                if batch.t_s - self._outlier_since < BIAS_STEP_PERSIST_S:
                    measured_bias = None
            else:
                self._outlier_since = None
        if measured_bias is not None:
            kb = min(1.0, dt / self.time_constant_s) if self.biases_seen else 1.0
            bias = self.bias_I + kb * (measured_bias - self.bias_I)
            norm = float(np.linalg.norm(bias))
            self.bias_I = bias * (self.max_bias_m_s2 / norm) if norm > self.max_bias_m_s2 else bias
            self.biases_seen += 1

    def _window_bias(self) -> np.ndarray | None:
        """Mean acceleration over [t0, t1] minus the poses' velocity change over it, or None without a window."""
        if len(self._velocities) < 2:
            return None
        t1, vx1, vy1 = self._velocities[-1]
        older = [v for v in self._velocities if v[0] <= t1 - self.window_s]
        if not older:
            return None
        t0, vx0, vy0 = older[-1]
        inside = [(ax, ay) for t, ax, ay in self._accels if t0 < t <= t1]
        if len(inside) < 0.5 * (t1 - t0) * 100:  # fewer than half the samples of a 100 Hz IMU: a hole
            return None
        mean = np.mean(np.array(inside), axis=0)
        return mean - np.array([vx1 - vx0, vy1 - vy0]) / (t1 - t0)

    def step(self, batch: SensorBatch, pose_R_IH: np.ndarray | None, pose_velocity: tuple[float, np.ndarray] | None,
             now_s: float) -> None:
        """One executive step: dead-reckon while started and no good pose came, else learn (from the newest good
        pose's attitude and the poses' velocity, when there is a good pose this step)."""
        samples = self.samples(batch)
        if self.dead_reckoning and pose_R_IH is None:
            self.propagate(samples, now_s)
            return
        self.stop()
        attitude = velocity = None
        if pose_R_IH is not None:
            attitude = euler_from_matrix(pose_R_IH)
            velocity = pose_velocity
        self.learn(batch, samples, attitude, velocity)

    def start(self, r_xy: np.ndarray, v_xy: np.ndarray, t_s: float, v_t_s: float | None = None,
              now_s: float | None = None) -> None:
        """Dead-reckon from a known horizontal place at t_s (the last good pose's capture) and velocity (the poses'
        at v_t_s; t_s if None), replaying the accelerations recorded since: the brake flown between the last good
        pose and the loss is in them (case 1012: the coast took the cruise speed of 0.44 m/s from before a hard
        brake as its start, and flew back into the window's wall holding a place it believed it drifted from)."""
        self.v_xy = np.array(v_xy[:2], float)
        self.r_xy = np.array(r_xy[:2], float)
        if v_t_s is not None and v_t_s < t_s:
            self._replay(v_t_s, t_s, move=False)
        self._dr_t = t_s
        self._replay(t_s, math.inf, move=True)
        self._start_t = t_s if now_s is None else now_s
        self._limit_s = self.max_blind_s

    def start_at_rest(self, r_xy: np.ndarray, offset_rad: np.ndarray, yaw_offset_rad: float, t_s: float,
                      limit_s: float) -> None:
        """Dead-reckon from the pad, at rest until t_s: the tilt offset is the pad's (body level on the pad's
        gravity, so the horizontal accelerometer bias is in it), the yaw offset that of the pad's known yaw; for
        `limit_s` at most. For the blind takeoff, before any pose has taught the offsets (campaign case 1239:
        11 s of level flight blind in gusts drifted 4.1 m, out of the fence)."""
        self.offset_rad = np.array(offset_rad[:2], float)
        self.yaw_offset_rad = float(yaw_offset_rad)
        self.r_xy = np.array(r_xy[:2], float)
        self.v_xy = np.zeros(2)
        self._dr_t = t_s
        self._start_t = t_s
        self._limit_s = limit_s

    def _replay(self, t_from: float, t_to: float, move: bool) -> None:
        """Integrate the recorded accelerations in (t_from, t_to] (bias removed) into the velocity, and the
        position too when `move`; the dead reckoning's clock ends at the last one taken."""
        last = t_from
        for t, ax, ay in self._accels:
            if not (t_from < t <= t_to):
                continue
            # the first sample after t_from, or one after a hole, counts for a sample gap at most
            self._advance(np.array([ax, ay]), min(t - last, MAX_SAMPLE_GAP_S), move)
            if move:
                self._dr_t = t
            last = t

    def _advance(self, accel_xy: np.ndarray, step: float, move: bool) -> None:
        """One sample's acceleration (bias removed here) over `step` into the velocity, and the position when `move`."""
        acc = accel_xy - self.bias_I
        if move:
            self.r_xy = self.r_xy + self.v_xy * step + 0.5 * acc * step * step
        self.v_xy = self.v_xy + acc * step

    def propagate(self, samples: list[tuple[float, np.ndarray]], now_s: float) -> None:
        """Integrate the samples since the last step; ends after the start's limit (`max_blind_s` after a loss)."""
        if self.r_xy is None:
            return
        if now_s - self._start_t > self._limit_s:
            self.stop()
            return
        for t, a in samples:
            if t <= self._dr_t:
                continue
            self._advance(a, t - self._dr_t, move=True)
            self._dr_t = t

    def stop(self) -> None:
        self.r_xy = None
