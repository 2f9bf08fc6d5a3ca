"""The PTAM estimator plugin: camera frames and IMU samples in, body poses in I out.

Per frame: bootstrap (until a first map exists), tracking against the map snapshot, or
relocalisation while lost. Mapping jobs (keyframes, bundle adjustment) run off the tick through a
MappingRunner. The IMU drives a strapdown INS before the map exists (metric bootstrap), the
motion model's rotation, the scale EKF and the realign to gravity. The pose comes out of the
map frame M through the map-to-inertial similarity (scale from the EKF, R_IM from realigns).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimators.base import (Estimator, EstimatorContext, EstimatorSnapshot, MapInfo, PoseEstimate, PoseFlag,
                             RealignResult, TrackingQuality)
from estimators.ptam.attitude import AttitudeFilter, AttitudeGains
from estimators.ptam.bootstrap import Bootstrapper, BootstrapParams, CameraInI
from estimators.ptam.camera import CameraModel
from estimators.ptam.features import texture_fraction
from estimators.ptam.frames import MapAlignment, Mount, Pose
from estimators.ptam.imu import Strapdown
from estimators.ptam.mapdata import EMPTY_SNAPSHOT, MapSnapshot
from estimators.ptam.mapper import KeyframeRequest, MapperCore, MapperParams
from estimators.ptam.mapping import (AddKeyframe, DeterministicMapping, FixedFrameProcessMapping, MappingRunner,
                                     ProcessMapping)
from estimators.ptam.params import PtamParams
from estimators.ptam.quality import QualityMonitor, QualityParams
from estimators.ptam.realign import gravity_correction
from estimators.ptam.relocaliser import Relocaliser, RelocaliserParams
from estimators.ptam.scale_ekf import ScaleEkf, ScaleEkfParams
from estimators.ptam.tracker import Tracker, TrackerParams, grid_cells
from hal.frames import rotation_angle
from hal.types import CameraFrame, ImuSample, SensorBatch

COVERAGE_GRID = (8, 5)

log = logging.getLogger(__name__)


def _mapper_params(inertial_attitude: bool) -> MapperParams:
    """With the inertial attitude, bundle adjustment keeps the keyframe rotations it produced."""
    defaults = MapperParams()
    return replace(defaults, local_ba=replace(defaults.local_ba, constant_rotations=inertial_attitude),
                   global_ba=replace(defaults.global_ba, constant_rotations=inertial_attitude))


def _in_context(params: PtamParams, context: EstimatorContext) -> PtamParams:
    """The parameters as this flight allows: no IMU without IMU data, no ground check off the ground, the
    backend's start pose where it knows one."""
    start_xy = params.start_xy_m if context.start_xy_m is None else tuple(context.start_xy_m)
    start_yaw = params.start_yaw_rad if context.start_yaw_rad is None else float(context.start_yaw_rad)
    return replace(params, use_imu=params.use_imu and context.has_imu, start_xy_m=start_xy, start_yaw_rad=start_yaw,
                   ground_check=params.ground_check and context.starts_on_ground)


class PtamEstimator(Estimator):
    """Keyframe-based monocular SLAM after Klein and Murray (2007) as adapted by Weiss et al. (2011)."""

    description = ("PTAM-style monocular SLAM: KLT tracking, pycolmap two-view bootstrap and bundle adjustment, "
                   "IMU scale EKF, realign, relocalisation, stored maps")
    Params = PtamParams
    needs_evaluation_channel = False
    supported_faults = ("mapper_death",)

    builds_maps = True

    def __init__(self, params: PtamParams | None, context: EstimatorContext) -> None:
        params = params or PtamParams()
        params.validate()
        self.params = params = _in_context(params, context)
        if context.calibration is None:
            raise ValueError("the ptam estimator needs a camera calibration from the backend")
        cal = context.calibration
        self.camera = CameraModel.from_calibration(cal)
        self.mount = Mount(np.array(cal.R_HC, float), np.array(cal.t_H_cam_m, float))
        self.seed = int(context.seed)
        self.g = float(context.vehicle.g_m_s2)
        start_r_I = np.array([params.start_xy_m[0], params.start_xy_m[1], -params.start_height_m])
        self.strapdown = Strapdown(start_r_I, params.start_yaw_rad, self.g) if params.use_imu else None
        self.ekf = ScaleEkf(ScaleEkfParams(), self.g)
        self.alignment = MapAlignment.identity()
        self.tracker = Tracker(self.camera, TrackerParams(max_points=params.max_tracked_points), self.seed)
        self.runner = self._make_runner(_mapper_params(params.use_imu), bool(context.live))
        self.relocaliser = Relocaliser(self.camera, self.tracker, RelocaliserParams(), self.seed)
        self.quality = QualityMonitor(QualityParams())
        self.bootstrapper = Bootstrapper(self.camera, BootstrapParams(max_attempts=params.bootstrap_attempts),
                                         self.seed, ground_check=params.ground_check and params.use_imu,
                                         known_height_m=params.known_height_m)
        self.map_snapshot: MapSnapshot = EMPTY_SNAPSHOT
        self.metric = False
        self.stored_map = False
        self.frame_index = 0
        self.frames_since_keyframe = 0
        self.frames_since_visual_rotation = 0
        self.attitude: AttitudeFilter | None = None  # inertial attitude once a map exists (IMU mode)
        self.last_pose_M: Pose | None = None
        self.last_t_s: float | None = None
        self.velocity_M = np.zeros(3)  # camera centre velocity in M (motion model without an IMU)
        self.last_estimate: PoseEstimate | None = None
        self._realign_samples: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._velocities: deque[tuple[float, np.ndarray]] = deque(maxlen=200)
        self._closed = False
        self.last_frame_seq = -1
        self._viz_key: tuple | None = None
        self._viz_snap: MapSnapshot | None = None
        self._viz_map: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 3)), np.zeros((0, 3)))
        if params.map_path:
            self._load_stored_map(params.map_path)

    # -- plugin interface ----------------------------------------------------------------------------
    def update(self, batch: SensorBatch) -> list[PoseEstimate]:
        samples = sorted(batch.imu, key=lambda s: s.t_s)
        out: list[PoseEstimate] = []
        i = 0
        for frame in sorted(batch.frames, key=lambda f: f.t_capture_s):
            while i < len(samples) and samples[i].t_s <= frame.t_capture_s + 1e-9:
                self._imu_step(samples[i])
                i += 1
            self.frame_index += 1
            if (self.frame_index - 1) % self.params.process_every_n_frames:
                continue
            out.append(self._process(frame, batch.t_s))
        for sample in samples[i:]:
            self._imu_step(sample)
        return out

    def realign(self) -> RealignResult:
        """Rotate the map's image in I so the accelerometer's gravity points along +z_I (about the body)."""
        last = self.last_estimate
        if last is None or not last.has_pose or self.map_snapshot.num_keyframes == 0:
            return RealignResult(False, 0.0, np.zeros(3), "no tracked pose")
        window = [s for s in self._realign_samples if s[0] >= last.t_capture_s - self.params.realign_window_s]
        if len(window) < 20 or window[-1][0] - window[0][0] < 0.5 * self.params.realign_window_s:
            return RealignResult(False, 0.0, np.zeros(3), "not enough inertial data in the window")
        t0, t1 = window[0][0], window[-1][0]
        v0, v1 = self._velocity_at(t0), self._velocity_at(t1)
        accel = np.array([s[1] for s in window])
        attitudes = np.array([s[2] for s in window])
        correction = gravity_correction(accel, attitudes, v0, v1, t1 - t0)
        if math.degrees(correction.angle_rad) > self.params.max_realign_deg:
            return RealignResult(False, correction.angle_rad, np.zeros(3),
                                 f"implausible tilt {math.degrees(correction.angle_rad):.1f} deg")
        pivot = last.r_I.copy()
        before = last.r_I.copy()
        self.alignment = self.alignment.rotated_about(correction.R_corr, pivot)
        if self.ekf.initialized:
            self.ekf.rotate_about(correction.R_corr, pivot)
        if self.attitude is not None:
            self.attitude.rotate(correction.R_corr)
        self._realign_samples.clear()
        self._velocities.clear()
        r_after, R_after = self._body_in_I(self.last_pose_M)
        self.last_estimate = replace(last, r_I=r_after, R_IH=R_after)
        return RealignResult(True, correction.angle_rad, r_after - before)

    def restart_bootstrap(self) -> bool:
        """Discard the map and acquire a new one (the executive's acquire retry)."""
        self.map_snapshot = self.runner.reset()
        self.tracker.clear()
        self.quality.lose()
        self.bootstrapper.reset()
        if self.strapdown is not None and self.ekf.initialized and self.attitude is not None:
            self.strapdown.r_I, self.strapdown.v_I = self.ekf.position, self.ekf.velocity
            self.strapdown.R_IH = self.attitude.R_IH
        self.attitude = None
        self.ekf.initialized = False
        self.alignment = MapAlignment.identity()
        self.metric = False
        self.stored_map = False
        return True

    def map_info(self) -> MapInfo:
        return MapInfo(self.map_snapshot.num_keyframes, self.map_snapshot.num_points)

    def load_map(self, path: Path) -> None:
        """Take off from a stored map (its directory or `map.json`); before the first update."""
        self._load_stored_map(str(path))

    def snapshot(self) -> EstimatorSnapshot | None:
        """The tracked features of the newest frame and the map in I (for the viewer)."""
        snap = self.map_snapshot
        if snap.num_keyframes == 0:
            return None
        key = (self.alignment.scale, self.alignment.R_IM.tobytes(), self.alignment.t_IM.tobytes())
        if self._viz_key != key or self._viz_snap is not snap:
            self._viz_snap = snap
            self._viz_key = key
            self._viz_map = (self.alignment.point_to_I(snap.points_xyz), self.alignment.point_to_I(snap.centers),
                             np.array([self.alignment.R_IM @ kf.pose.R.T for kf in snap.keyframes]).reshape(-1, 3, 3))
        uv = self.tracker.uv.copy()
        return EstimatorSnapshot(uv, np.ones(len(uv), bool), self._viz_map[0], self._viz_map[1], self.last_frame_seq,
                                 keyframes_R_IC=self._viz_map[2])

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            try:
                self._flush_mapping()
            except RuntimeError as exc:  # a failed job leaves the map as it was before it
                log.error("ptam: a mapping job failed: %s", exc)
            if self.params.save_map_path and self.map_snapshot.num_keyframes:
                try:
                    self.save_map(self.params.save_map_path)
                except RuntimeError as exc:  # the mapper is gone: no map to save
                    log.error("ptam: map not saved to %s: %s", self.params.save_map_path, exc)
        finally:
            self.runner.close()

    def inject_fault(self, name: str) -> None:
        """`mapper_death`: the mapper stops for good, handled as a dead mapper process (mapping_stopped)."""
        if name != "mapper_death":
            super().inject_fault(name)
        self.runner.kill()

    # -- maps ------------------------------------------------------------------------------------------
    def save_map(self, path: str | Path) -> Path:
        """Write the current map (COLMAP model + sidecar), atomically."""
        from estimators.ptam.store import save_map

        self._flush_mapping()
        return save_map(Path(path), self.runner.the_map(), self.camera, self.alignment, self.metric)

    def _flush_mapping(self) -> None:
        """Finish the queued mapping jobs and track on their newest snapshot."""
        snapshot = self.runner.flush()
        if snapshot is not None:
            self.map_snapshot = snapshot

    def _load_stored_map(self, path: str) -> None:
        from estimators.ptam.store import load_map

        stored = load_map(Path(path))
        mine, theirs = self.camera, stored.camera
        if (mine.width, mine.height) != (theirs.width, theirs.height) or not np.allclose(
                [mine.fx, mine.fy, mine.cx, mine.cy, *mine.distortion],
                [theirs.fx, theirs.fy, theirs.cx, theirs.cy, *theirs.distortion], rtol=1e-3, atol=1e-3):
            raise ValueError(f"map_path: {path}: the stored map was made with another camera calibration")
        self.map_snapshot = self.runner.install(stored.the_map)
        self.alignment = stored.alignment
        self.metric = stored.metric
        self.stored_map = True
        self.quality.lose()

    # -- per sample ------------------------------------------------------------------------------------
    def _imu_step(self, sample: ImuSample) -> None:
        if not self.params.use_imu:
            return
        if self.strapdown is not None and not self.ekf.initialized:
            self.strapdown.add(sample)
        if self.attitude is None:
            return
        self.attitude.propagate(sample.t_s, np.asarray(sample.gyro_H))
        if self.ekf.initialized:
            self.ekf.predict(sample.t_s, np.asarray(sample.accel_H), self.attitude.R_IH)
            self._realign_samples.append((sample.t_s, np.asarray(sample.accel_H, float), self.attitude.R_IH.copy()))
            horizon = sample.t_s - 3.0 * self.params.realign_window_s
            while self._realign_samples and self._realign_samples[0][0] < horizon:
                self._realign_samples.popleft()

    def _velocity_at(self, t_s: float) -> np.ndarray:
        if not self._velocities:
            return np.zeros(3)
        times = np.array([t for t, _ in self._velocities])
        return self._velocities[int(np.argmin(np.abs(times - t_s)))][1]

    # -- per frame -------------------------------------------------------------------------------------
    def _process(self, frame: CameraFrame, t_available: float) -> PoseEstimate:
        self.last_frame_seq = frame.seq
        polled = self.runner.poll(self.frame_index)
        if polled is not None:
            self.map_snapshot = polled
        t = frame.t_capture_s
        if self.map_snapshot.num_keyframes == 0:
            return self._bootstrap(frame, t_available)
        if self._too_close():
            self._lose()
            return self._estimate(t, t_available, TrackingQuality.LOST, None, {"too_close"})
        if self.tracker.num_tracked == 0:
            return self._relocalise(frame, t_available)
        return self._track(frame, t_available)

    def _ins_camera(self) -> CameraInI | None:
        if self.strapdown is None:
            return None
        R_IC, p_C = self.mount.camera_from_body(self.strapdown.r_I, self.strapdown.R_IH)
        return CameraInI(R_IC, p_C)

    def _too_close(self) -> bool:
        """Camera nearer the ground than tracking is trusted (IMU-anchored height, ground at z_I = 0)."""
        if not (self.params.ground_check and self.params.use_imu):
            return False
        if self.ekf.initialized and self.attitude is not None:
            _, p_C = self._ekf_camera()
        else:
            ins = self._ins_camera()
            if ins is None:
                return False
            p_C = ins.p_C
        return -float(p_C[2]) < self.params.min_tracking_height_m

    def _bootstrap(self, frame: CameraFrame, t_available: float) -> PoseEstimate:
        t = frame.t_capture_s
        ins = self._ins_camera()
        flags = {PoseFlag.BOOTSTRAP, PoseFlag.NO_METRIC_SCALE}
        if self._too_close():
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags | {PoseFlag.TOO_CLOSE})
        if self.bootstrapper.exhausted:
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags | {PoseFlag.BOOTSTRAP_FAILED})
        result = self.bootstrapper.feed(frame.image, t, ins)
        if result is None:
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags)
        self.map_snapshot = self.runner.install(result.the_map)
        self.metric = result.metric
        self.alignment = MapAlignment.identity()
        self.tracker.reset(frame.image, result.point_ids, result.uv_last)
        self.quality.trust()
        pose = result.the_map.keyframes[max(result.the_map.keyframes)].pose
        self._start_motion(pose, t, ins)
        self.frames_since_keyframe = 0
        quality = self.quality.update(True, len(result.point_ids), 1.0)
        return self._estimate(t, t_available, quality, pose, {PoseFlag.BOOTSTRAP_DONE})

    def _start_motion(self, pose_M: Pose, t_s: float, ins: CameraInI | None) -> None:
        """Seed the attitude filter (the INS tilt when there is one, vision's yaw) and the scale EKF."""
        R_IC, p_C = self.alignment.camera_in_I(pose_M)
        if self.params.use_imu:
            R_IH = R_IC @ self.mount.R_HC.T
            if ins is not None:
                self.attitude = AttitudeFilter(ins.R_IC @ self.mount.R_HC.T, t_s, AttitudeGains())
                self.attitude.snap_yaw(R_IH)
            else:
                self.attitude = AttitudeFilter(R_IH, t_s, AttitudeGains())
        self.last_pose_M, self.last_t_s = pose_M, t_s
        self.velocity_M = np.zeros(3)
        self.frames_since_visual_rotation = 0
        if self.params.use_imu and self.params.scale_ekf:
            v = np.zeros(3)
            if ins is not None and self.strapdown is not None:
                v = self.strapdown.v_I.copy()
            std = self.params.initial_scale_std if self.metric else 0.5
            r_I, _ = self.mount.body_from_camera(R_IC, p_C)
            self.ekf.initialize(t_s, r_I, v, self.alignment.scale, std, self.alignment.t_IM)

    def _ekf_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """(R_IC, p_C_I) of the camera from the inertial attitude and the EKF's body position."""
        return self.mount.camera_from_body(self.ekf.position, self.attitude.R_IH)

    def _predict(self, t_s: float) -> Pose | None:
        """The motion model: IMU rotation and the EKF's position, else constant velocity in M."""
        if self.last_pose_M is None:
            return None
        if self.attitude is not None and self.ekf.initialized:
            return self.alignment.camera_in_M(*self._ekf_camera())
        center = self.last_pose_M.center + self.velocity_M * (t_s - self.last_t_s)
        if self.attitude is not None:
            R_IC = self.attitude.R_IH @ self.mount.R_HC
            return Pose.from_center(R_IC.T @ self.alignment.R_IM, center)
        return Pose.from_center(self.last_pose_M.R, center)

    def _track(self, frame: CameraFrame, t_available: float) -> PoseEstimate:
        t = frame.t_capture_s
        predicted = self._predict(t)
        result = self.tracker.track(frame.image, predicted, self.map_snapshot, hold_rotation=self.attitude is not None)
        pose = result.pose
        flags: set[PoseFlag] = set()
        if pose is not None and self._jumped(pose, predicted):
            pose = None
            flags.add(PoseFlag.INCONSISTENT_MOTION)
        quality = self.quality.update(pose is not None, result.inliers, result.ratio)
        if quality is TrackingQuality.LOST or pose is None:
            self._lose()
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags)
        self._accept(pose, t, result.visual_R)
        if self._may_map(quality, result) and self._want_keyframe(frame.image, pose):
            self._submit_keyframe(frame, pose)
            flags.add(PoseFlag.KEYFRAME)
        self.frames_since_keyframe += 1
        return self._estimate(t, t_available, quality, pose, flags)

    def _may_map(self, quality: TrackingQuality, result) -> bool:
        """Keyframes only from good tracking (paper 4.3), or from clean tracking that is poor only for
        lack of points (a young map must grow); never while proving a relocalisation."""
        if quality is TrackingQuality.GOOD:
            return True
        return (quality is TrackingQuality.POOR and not self.quality.on_probation and result.ratio >= 0.85
                and result.inliers >= self.quality.params.usable_min_inliers)

    def _jumped(self, pose: Pose, predicted: Pose) -> bool:
        """A visual pose far from the one-frame inertial prediction is a wrong data association."""
        if not (self.params.use_imu and self.ekf.initialized):
            return False
        scale = self.alignment.scale
        moved = float(np.linalg.norm(pose.center - predicted.center)) * scale
        turned = math.degrees(rotation_angle(pose.R @ predicted.R.T))
        return moved > self.params.max_prediction_error_m or turned > self.params.max_prediction_error_deg

    def _accept(self, pose: Pose, t_s: float, visual_R_CM: np.ndarray | None) -> None:
        """A tracked pose: update the motion model, the attitude filter (vision's rotation) and the scale EKF."""
        if self.last_pose_M is not None and self.last_t_s is not None and t_s > self.last_t_s:
            self.velocity_M = (pose.center - self.last_pose_M.center) / (t_s - self.last_t_s)
        self.last_pose_M, self.last_t_s = pose, t_s
        self.frames_since_visual_rotation += 1
        if self.attitude is not None and visual_R_CM is not None:
            self.attitude.correct(self.alignment.R_IM @ visual_R_CM.T @ self.mount.R_HC.T,
                                  self.frames_since_visual_rotation)
            self.frames_since_visual_rotation = 0
        if self.ekf.initialized:
            z = self.alignment.R_IM @ pose.center
            R_IH = self.alignment.R_IM @ pose.R.T @ self.mount.R_HC.T
            lever_I = R_IH @ self.mount.t_H_cam
            self.ekf.update(z, self.alignment.t_IM, lever_I)
            if self.ekf.rejected_in_row >= 5:
                self.ekf.reset_motion(self.alignment.scale * z + self.alignment.t_IM - lever_I, self.ekf.velocity)
            self.alignment = replace(self.alignment, scale=self.ekf.scale)
            self._velocities.append((t_s, self.ekf.velocity))

    def _lose(self) -> None:
        self.tracker.clear()
        self.quality.lose()

    def _relocalise(self, frame: CameraFrame, t_available: float) -> PoseEstimate:
        t = frame.t_capture_s
        flags = {PoseFlag.RELOCALISING}
        if not self.metric:
            flags.add(PoseFlag.NO_METRIC_SCALE)
        if self.frame_index % self.params.relocalise_every_n_frames:
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags)
        hypothesis = self._dead_reckoned()
        recovery = self.relocaliser.relocalise(frame.image, self.map_snapshot, hypothesis)
        if recovery is None:
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags)
        self.tracker.reset(frame.image, recovery.point_ids, recovery.uv)
        if not self.ekf.initialized:
            self._start_motion(recovery.pose, t, self._ins_camera())
        else:
            R_IC, p_C = self.alignment.camera_in_I(recovery.pose)
            self.ekf.reset_motion(self.mount.body_from_camera(R_IC, p_C)[0], self.ekf.velocity)
            if self.attitude is not None:
                self.attitude.snap_yaw(R_IC @ self.mount.R_HC.T)
            self.last_pose_M, self.last_t_s = recovery.pose, t
            self._accept(recovery.pose, t, None)
        quality = self.quality.update(True, len(recovery.point_ids), 1.0)
        flags = {PoseFlag.RELOCALISED, recovery.source}
        return self._estimate(t, t_available, quality, recovery.pose, flags)

    def _dead_reckoned(self) -> Pose | None:
        """Where the IMU says the camera is now (EKF or, before any map, the strapdown)."""
        if not self.params.use_imu:
            return self.last_pose_M
        if self.ekf.initialized and self.attitude is not None:
            return self.alignment.camera_in_M(*self._ekf_camera())
        ins = self._ins_camera()
        if ins is None:
            return None
        return self.alignment.camera_in_M(ins.R_IC, ins.p_C)

    # -- keyframes -------------------------------------------------------------------------------------
    def _want_keyframe(self, image: np.ndarray, pose: Pose) -> bool:
        """Conservative selection (paper 4.3): far enough from every keyframe, the view not yet mapped
        (or too few map points tracked in it), no occlusion, the mapper keeping up."""
        p = self.params
        snap = self.map_snapshot
        if (self.frames_since_keyframe < p.keyframe_min_gap_frames or self.runner.pending > 1
                or self.runner.stopped or snap.num_keyframes >= p.max_keyframes):
            return False
        rows = snap.rows(self.tracker.ids)
        X = pose.apply(snap.points_xyz[rows[rows >= 0]])
        if len(X) < 10:
            return False
        depth = float(np.median(X[:, 2]))
        local = snap.nearest_keyframes(pose.center, 5)
        nearest = local[0]
        distance_ratio = float(np.linalg.norm(nearest.center - pose.center)) / max(depth, 1e-6)
        nearest_depth = nearest.median_depth
        depth_change = max(depth / nearest_depth, nearest_depth / depth) if nearest_depth else 1.0
        if distance_ratio < p.keyframe_min_distance_ratio and depth_change < p.keyframe_depth_ratio:
            return False
        thin = self.tracker.num_tracked < 0.5 * p.max_tracked_points  # e.g. zooming in while descending
        if (not thin and depth_change < p.keyframe_depth_ratio
                and self._coverage(pose, local) >= p.keyframe_min_coverage):
            return False
        return texture_fraction(image) >= p.keyframe_min_texture

    def _coverage(self, pose: Pose, local: list) -> float:
        """Share of the view's grid cells containing a projected map point of the local keyframes (how
        mapped the view already is)."""
        ids = np.unique(np.concatenate([kf.point_ids[kf.point_ids >= 0] for kf in local]))
        rows = self.map_snapshot.rows(ids)
        uv, front = self.camera.project(pose.apply(self.map_snapshot.points_xyz[rows[rows >= 0]]))
        inside = front & self.camera.inside(uv)
        cells = np.unique(grid_cells(uv[inside], self.camera, COVERAGE_GRID))
        return len(cells) / (COVERAGE_GRID[0] * COVERAGE_GRID[1])

    def _submit_keyframe(self, frame: CameraFrame, pose: Pose) -> None:
        request = KeyframeRequest(frame.t_capture_s, frame.image, pose, self.tracker.ids.copy(),
                                  self.tracker.uv.copy())
        self.runner.submit(AddKeyframe(request), self.frame_index)
        self.frames_since_keyframe = 0

    def _make_runner(self, mapper_params: MapperParams, live: bool) -> MappingRunner:
        mode = self.params.mapping_mode
        if mode == "process" or (mode == "auto" and live):
            return ProcessMapping(self.camera, mapper_params)
        if mode == "deterministic_process":
            return FixedFrameProcessMapping(self.camera, mapper_params, self.params.mapping_latency_frames)
        return DeterministicMapping(MapperCore(self.camera, mapper_params), self.params.mapping_latency_frames)

    # -- output ----------------------------------------------------------------------------------------
    def _body_in_I(self, pose_M: Pose) -> tuple[np.ndarray, np.ndarray]:
        R_IC, p_C = self.alignment.camera_in_I(pose_M)
        return self.mount.body_from_camera(R_IC, p_C)

    def _estimate(self, t_capture: float, t_available: float, quality: TrackingQuality, pose_M: Pose | None,
                  flags: set[PoseFlag]) -> PoseEstimate:
        flags = set(flags)
        if not self.metric or (self.ekf.initialized and self.ekf.scale_std > self.params.metric_scale_std):
            flags.add(PoseFlag.NO_METRIC_SCALE)
        if self.stored_map:
            flags.add(PoseFlag.STORED_MAP)
        if self.runner.stopped:
            flags.add(PoseFlag.MAPPING_STOPPED)
        r_I = R_IH = None
        if pose_M is not None and quality is not TrackingQuality.LOST:
            r_I, R_IH = self._body_in_I(pose_M)
        snap = self.map_snapshot
        estimate = PoseEstimate(t_capture_s=t_capture, t_available_s=t_available, quality=quality, r_I=r_I,
                                R_IH=R_IH, keyframes=snap.num_keyframes, points=snap.num_points,
                                scale=self.alignment.scale, flags=frozenset(flags))
        if estimate.has_pose:
            self.last_estimate = estimate
        return estimate
