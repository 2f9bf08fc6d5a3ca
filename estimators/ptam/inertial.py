"""The inertial side of the PTAM estimator: the strapdown INS before a map exists, the attitude filter,
the scale EKF, the map's similarity into I and the motion model that predicts each frame's pose.

The map-to-inertial similarity takes its scale from the EKF and its rotation from realigns to gravity;
without an IMU the motion model is constant velocity in the map frame M.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import replace

import numpy as np

from estimators.base import RealignResult
from estimators.ptam.attitude import AttitudeFilter, AttitudeGains
from estimators.ptam.bootstrap import CameraInI
from estimators.ptam.frames import MapAlignment, Mount, Pose
from estimators.ptam.imu import Strapdown
from estimators.ptam.params import PtamParams
from estimators.ptam.plausibility import Disagreement, RecoveryBounds, implausible
from estimators.ptam.realign import ground_disagrees, ground_normal, gravity_correction
from estimators.ptam.scale_ekf import ScaleEkf, ScaleEkfParams
from estimators.ptam.scale_fit import ExcitationRecorder, ScaleFitParams
from hal.frames import rotation_angle
from hal.types import AttitudeEstimate, ImuSample


log = logging.getLogger(__name__)

MAX_REALIGN_DRIFT_DEG = 15.0  # over this a realign is a wrong gravity (motion in the window), whatever the bias


class Inertial:
    """IMU propagation, the map's place in I and the motion model of the tracked camera."""

    def __init__(self, params: PtamParams, mount: Mount, g_m_s2: float) -> None:
        self.params = params
        self.mount = mount
        start_r_I = np.array([params.start_xy_m[0], params.start_xy_m[1], -params.start_height_m])
        self.strapdown = Strapdown(start_r_I, params.start_yaw_rad, g_m_s2) if params.use_imu else None
        self.ekf = ScaleEkf(ScaleEkfParams(), g_m_s2)
        self.alignment = MapAlignment.identity()
        self.attitude: AttitudeFilter | None = None  # inertial attitude once a map exists (IMU mode)
        self.last_pose_M: Pose | None = None
        self.last_t_s: float | None = None
        self.velocity_M = np.zeros(3)  # camera centre velocity in M (motion model without an IMU)
        self.frames_since_visual_rotation = 0
        self._realign_samples: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._velocities: deque[tuple[float, np.ndarray]] = deque(maxlen=200)
        self.excitation = ExcitationRecorder(ScaleFitParams())
        self.scale_measured = False  # the map's scale came from an accepted excitation fit

    @property
    def wants_excitation(self) -> bool:
        """The map's scale is the bootstrap's (or the EKF's in a hover): a vertical bob would measure it."""
        return self.params.scale_excitation and self.ekf.initialized and not self.scale_measured

    @property
    def holds_rotation(self) -> bool:
        """The inertial attitude gives each frame's rotation (tracking refines the translation only), unless
        it is learning a gyro bias: vision's own rotation then (see `AttitudeFilter.unsettled`)."""
        return (self.attitude is not None and not self.attitude.stale
                and not self.attitude.unsettled(self.attitude.t_s))

    # -- per sample ------------------------------------------------------------------------------------
    def imu_step(self, sample: ImuSample) -> None:
        if not self.params.use_imu:
            return
        if self.strapdown is not None and not self.ekf.initialized:
            self.strapdown.add(sample)
        if self.attitude is None:
            return
        self.attitude.propagate(sample.t_s, np.asarray(sample.gyro_H))
        if self.ekf.initialized:
            self.ekf.predict(sample.t_s, np.asarray(sample.accel_H), self.attitude.R_IH)
            if self.wants_excitation:  # the vertical acceleration in I, gravity removed
                self.excitation.add_imu(sample.t_s, float(self.attitude.R_IH[2] @ sample.accel_H) + self.ekf.g)
            self._realign_samples.append((sample.t_s, np.asarray(sample.accel_H, float), self.attitude.R_IH.copy()))
            horizon = sample.t_s - 3.0 * self.params.realign_window_s
            while self._realign_samples and self._realign_samples[0][0] < horizon:
                self._realign_samples.popleft()

    def level_with(self, onboard: AttitudeEstimate) -> None:
        """The autopilot's attitude estimate: it levels the strapdown before a map exists (vision after)."""
        if self.strapdown is not None and not self.ekf.initialized:
            self.strapdown.level_with(onboard, self.params.onboard_tilt_tau_s)

    # -- where the IMU says the camera is ----------------------------------------------------------------
    def ins_camera(self) -> CameraInI | None:
        """The strapdown's camera in I (before the EKF runs), None without an IMU."""
        if self.strapdown is None:
            return None
        R_IC, p_C = self.mount.camera_from_body(self.strapdown.r_I, self.strapdown.R_IH)
        return CameraInI(R_IC, p_C)

    def ekf_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """(R_IC, p_C_I) of the camera from the inertial attitude and the EKF's body position."""
        return self.mount.camera_from_body(self.ekf.position, self.attitude.R_IH)

    def too_close(self) -> bool:
        """Camera nearer the ground than tracking is trusted (IMU-anchored height, ground at z_I = 0). The EKF's
        height says so only while its std is under `height_known_std_m`: lost for seconds, it dead-reckons on
        the accelerometer and drifts (a 3 s blackout: 1 m up at a std of 1.4 m), and a drifted "too close"
        kept the tracker from relocalising at 1 m over the map it had lost."""
        if not (self.params.ground_check and self.params.use_imu):
            return False
        if self.ekf.initialized and self.attitude is not None:
            if self.ekf.P[2, 2] > self.params.height_known_std_m ** 2:
                return False
            _, p_C = self.ekf_camera()
        else:
            ins = self.ins_camera()
            if ins is None:
                return False
            p_C = ins.p_C
        return -float(p_C[2]) < self.params.min_tracking_height_m

    def dead_reckoned(self) -> Pose | None:
        """Where the IMU says the camera is now in M (EKF or, before any map, the strapdown)."""
        if not self.params.use_imu:
            return self.last_pose_M
        if self.ekf.initialized and self.attitude is not None:
            return self.alignment.camera_in_M(*self.ekf_camera())
        ins = self.ins_camera()
        if ins is None:
            return None
        return self.alignment.camera_in_M(ins.R_IC, ins.p_C)

    def implausible(self, pose_M: Pose, t_s: float, inliers: int) -> str | None:
        """Why a relocalised camera pose disagrees with where the IMU says the body is now (None: it agrees,
        or there is no inertial state to ask)."""
        if self.attitude is None or not self.ekf.initialized or self.last_t_s is None:
            return None
        r_I, R_IH = self.body_in_I(pose_M)
        disagreement = Disagreement.between(r_I, R_IH, self.ekf.position, self.attitude.R_IH)
        return implausible(disagreement, t_s - self.last_t_s, inliers, RecoveryBounds())

    def body_in_I(self, pose_M: Pose) -> tuple[np.ndarray, np.ndarray]:
        """(r_I, R_IH) of the body for a camera pose in M."""
        R_IC, p_C = self.alignment.camera_in_I(pose_M)
        return self.mount.body_from_camera(R_IC, p_C)

    # -- the motion model ------------------------------------------------------------------------------------
    def start_motion(self, pose_M: Pose, t_s: float, ins: CameraInI | None, metric: bool) -> None:
        """Seed the attitude filter (the INS tilt when there is one, vision's yaw) and the scale EKF."""
        R_IC, p_C = self.alignment.camera_in_I(pose_M)
        if self.params.use_imu:
            R_IH = R_IC @ self.mount.R_HC.T
            if ins is not None:
                self.attitude = AttitudeFilter(ins.R_IC @ self.mount.R_HC.T, t_s, AttitudeGains())
                self.attitude.snap_yaw(R_IH)
            else:
                self.attitude = AttitudeFilter(R_IH, t_s, AttitudeGains())
            if self.strapdown is not None:  # the INS's bias and the time its tilt was last levelled carry over
                self.attitude.bias_H = self.strapdown.gyro_bias_H.copy()
                if self.strapdown.tilt_known_t_s is not None:
                    self.attitude.tilt_known_t_s = min(t_s, self.strapdown.tilt_known_t_s)
        self.last_pose_M, self.last_t_s = pose_M, t_s
        self.velocity_M = np.zeros(3)
        self.frames_since_visual_rotation = 0
        self.excitation.clear()
        if self.params.use_imu and self.params.scale_ekf:
            v = np.zeros(3)
            if ins is not None and self.strapdown is not None:
                v = self.strapdown.v_I.copy()
            std = self.params.initial_scale_std if metric else 0.5
            r_I, _ = self.mount.body_from_camera(R_IC, p_C)
            self.ekf.initialize(t_s, r_I, v, self.alignment.scale, std, self.alignment.t_IM, p_C - r_I)

    def predict(self, t_s: float) -> Pose | None:
        """The motion model: IMU rotation and the EKF's position, else constant velocity in M."""
        if self.last_pose_M is None:
            return None
        if self.attitude is not None and self.ekf.initialized:
            return self.alignment.camera_in_M(*self.ekf_camera())
        center = self.last_pose_M.center + self.velocity_M * (t_s - self.last_t_s)
        if self.attitude is not None:
            R_IC = self.attitude.R_IH @ self.mount.R_HC
            return Pose.from_center(R_IC.T @ self.alignment.R_IM, center)
        return Pose.from_center(self.last_pose_M.R, center)

    def jumped(self, pose: Pose, predicted: Pose) -> bool:
        """A visual pose far from the one-frame inertial prediction is a wrong data association."""
        if not (self.params.use_imu and self.ekf.initialized):
            return False
        moved = float(np.linalg.norm(pose.center - predicted.center)) * self.alignment.scale
        turned = math.degrees(rotation_angle(pose.R @ predicted.R.T))
        return moved > self.params.max_prediction_error_m or turned > self.params.max_prediction_error_deg

    def accept(self, pose: Pose, t_s: float, visual_R_CM: np.ndarray | None) -> bool:
        """A tracked pose: update the motion model, the attitude filter (vision's rotation) and the scale EKF;
        False when the EKF's innovation gate rejected the position (it disagrees with the inertial state)."""
        if self.last_pose_M is not None and self.last_t_s is not None and t_s > self.last_t_s:
            self.velocity_M = (pose.center - self.last_pose_M.center) / (t_s - self.last_t_s)
        self.last_pose_M, self.last_t_s = pose, t_s
        self.frames_since_visual_rotation += 1
        if self.attitude is not None and visual_R_CM is not None:
            self.attitude.correct(self.alignment.R_IM @ visual_R_CM.T @ self.mount.R_HC.T,
                                  self.frames_since_visual_rotation, t_s)
            self.frames_since_visual_rotation = 0
        if self.ekf.initialized:
            z = self.alignment.R_IM @ pose.center
            R_IH = self.alignment.R_IM @ pose.R.T @ self.mount.R_HC.T
            lever_I = R_IH @ self.mount.t_H_cam
            consistent = self.ekf.update(z, self.alignment.t_IM, lever_I)
            if self.ekf.rejected_in_row >= 5:
                self.ekf.reset_motion(self.alignment.scale * z + self.alignment.t_IM - lever_I, self.ekf.velocity,
                                      self.alignment.t_IM, lever_I)
                self.excitation.clear()
            if consistent and self.wants_excitation:
                self.scale_measured = seat_on_excitation(self.ekf, self.excitation, t_s, z, self.alignment.t_IM, lever_I)
            self.alignment = replace(self.alignment, scale=self.ekf.scale)
            self._velocities.append((t_s, self.ekf.velocity))
            return consistent
        return True

    def reseat(self, pose_M: Pose, t_s: float, metric: bool) -> None:
        """A relocalised pose: start the motion model there (keeping the EKF's velocity, scale and bias)."""
        if not self.ekf.initialized:
            self.start_motion(pose_M, t_s, self.ins_camera(), metric)
            return
        R_IC, p_C = self.alignment.camera_in_I(pose_M)
        r_I = self.mount.body_from_camera(R_IC, p_C)[0]
        self.ekf.reset_motion(r_I, self.ekf.velocity, self.alignment.t_IM, p_C - r_I)
        self.excitation.clear()
        if self.attitude is not None:
            self.attitude.snap_yaw(R_IC @ self.mount.R_HC.T)
        self.last_pose_M, self.last_t_s = pose_M, t_s
        self.accept(pose_M, t_s, None)

    def restart(self) -> None:
        """Forget the map's frame (a new bootstrap follows); the strapdown goes on from the EKF's state."""
        if self.strapdown is not None and self.ekf.initialized and self.attitude is not None:
            self.strapdown.r_I, self.strapdown.v_I = self.ekf.position, self.ekf.velocity
            self.strapdown.R_IH = self.attitude.R_IH
            self.strapdown.gyro_bias_H = self.attitude.bias_H.copy()
            self.strapdown.tilt_known_t_s = self.attitude.tilt_known_t_s
        self.attitude = None
        self.ekf.initialized = False
        self.alignment = MapAlignment.identity()
        self.excitation, self.scale_measured = ExcitationRecorder(ScaleFitParams()), False

    # -- realign to gravity -------------------------------------------------------------------------------
    def realign(self, t_capture_s: float, r_I: np.ndarray, ground_I: np.ndarray | None = None) -> RealignResult:
        """Rotate the map's image in I about the body position r_I (of the newest pose, captured at
        t_capture_s) so the accelerometer's gravity points along +z_I; not when that would tilt the ground
        seen below (its points in I, `ground_I`) while it lies level and the gyro agrees with vision: the
        accelerometer is off."""
        window = [s for s in self._realign_samples if s[0] >= t_capture_s - self.params.realign_window_s]
        if len(window) < 20 or window[-1][0] - window[0][0] < 0.5 * self.params.realign_window_s:
            return RealignResult(False, 0.0, np.zeros(3), "not enough inertial data in the window")
        t0, t1 = window[0][0], window[-1][0]
        accel = np.array([s[1] for s in window])
        attitudes = np.array([s[2] for s in window])
        correction = gravity_correction(accel, attitudes, velocity_at(self._velocities, t0),
                                        velocity_at(self._velocities, t1), t1 - t0)
        limit_deg = self.params.max_realign_deg
        if self.attitude is not None:  # a gyro bias tilts the held attitude at up to its bound since the last realign
            limit_deg = min(limit_deg + math.degrees(self.attitude.max_tilt_drift_rad(t1)), MAX_REALIGN_DRIFT_DEG)
        if math.degrees(correction.angle_rad) > limit_deg:
            return RealignResult(False, correction.angle_rad, np.zeros(3),
                                 f"implausible tilt {math.degrees(correction.angle_rad):.1f} deg")
        # Three references: the accelerometer, the ground and the gyro's attitude. Once a realign has tied the
        # map to gravity and with the gyro agreeing with vision (settled), a gravity that would tilt a level
        # ground is the accelerometer's error; the first realign, or a gyro still learning its bias, may be the
        # map or the gyro off (case 1195: its first realign refused after a gyro bias step, tracking was lost).
        settled = self.attitude is None or (self.attitude.map_levelled and not self.attitude.unsettled(t1))
        if settled and ground_I is not None and ground_disagrees(correction.R_corr, ground_normal(ground_I)):
            return RealignResult(False, correction.angle_rad, np.zeros(3),
                                 f"gravity {math.degrees(correction.angle_rad):.1f} deg off a level ground: "
                                 "an accelerometer bias")
        pivot = r_I.copy()
        self.alignment = self.alignment.rotated_about(correction.R_corr, pivot)
        if self.ekf.initialized:
            self.ekf.rotate_about(correction.R_corr, pivot)
        if self.attitude is not None:
            self.attitude.rotate(correction.R_corr, t1)
        self._realign_samples.clear()
        self._velocities.clear()
        self.excitation.clear()
        r_after, _ = self.body_in_I(self.last_pose_M)
        return RealignResult(True, correction.angle_rad, r_after - r_I)


def velocity_at(velocities: deque[tuple[float, np.ndarray]], t_s: float) -> np.ndarray:
    """The EKF velocity recorded nearest t_s (zero with none)."""
    if not velocities:
        return np.zeros(3)
    times = np.array([t for t, _ in velocities])
    return velocities[int(np.argmin(np.abs(times - t_s)))][1]


def seat_on_excitation(ekf: ScaleEkf, recorder: ExcitationRecorder, t_s: float, z_map: np.ndarray, t_IM: np.ndarray,
                       lever_I: np.ndarray) -> bool:
    """Record the body's visual height (map units) and, once two windows of excitation agree, seat the EKF's scale
    on their fit; True when it did."""
    recorder.add_visual(t_s, float(z_map[2]) - float(lever_I[2]) / ekf.scale)
    fit = recorder.fit(t_s)
    if fit is None or not fit.accepted:
        return False
    log.info("t=%.2f scale measured from the excitation: %.4f (the EKF had %.4f +- %.4f; residual %.4f m of %.3f m)",
             t_s, fit.scale, ekf.scale, ekf.scale_std, fit.residual_m, fit.excitation_m)
    ekf.seat_scale(fit.scale, recorder.params.measured_scale_std, z_map, t_IM, lever_I)
    recorder.clear()
    return True


def hold_to(inertial: Inertial, t_s: float, last: ImuSample) -> None:
    """The attitude and the EKF carried from the last IMU sample to t_s on its values (zero-order hold), so a frame
    between two samples is fused at its own instant, not at the sample before it. AscTec's 100 Hz samples put up
    to 10 ms, jittering frame to frame, between the two: the rotation held for the image was that much early and
    the realistic hover wandered 7 cm at 0.13 Hz, never converging (campaign cases 1001 1014 1019 1033)."""
    if inertial.attitude is None or not inertial.params.use_imu or t_s <= last.t_s:
        return
    inertial.attitude.propagate(t_s, np.asarray(last.gyro_H))
    if inertial.ekf.initialized:
        inertial.ekf.predict(t_s, np.asarray(last.accel_H), inertial.attitude.R_IH)
