"""The PTAM front end: per camera frame, bootstrap (until a first map exists), tracking against the map
snapshot, or relocalisation while lost, and the pose estimate each frame gives.

IMU samples between frames go to the inertial side first, so every frame is predicted from the IMU up
to its capture time. Keyframes go to the mapping runner, which hands back new map snapshots.
"""

from __future__ import annotations

import logging

import numpy as np

from estimators.base import PoseEstimate, PoseFlag, TrackingQuality
from estimators.ptam.bootstrap import Bootstrapper, BootstrapParams
from estimators.ptam.camera import CameraModel
from estimators.ptam.exposure import ExposureNormaliser
from estimators.ptam.frames import Pose
from estimators.ptam.inertial import Inertial, hold_to
from estimators.ptam.keyframes import KeyframePolicy
from estimators.ptam.mapdata import EMPTY_SNAPSHOT, MapSnapshot
from estimators.ptam.mapper import KeyframeRequest
from estimators.ptam.mapping import AddKeyframe, MappingRunner
from estimators.ptam.params import PtamParams
from estimators.ptam.quality import QualityMonitor, QualityParams
from estimators.ptam.relocaliser import Recovery, Relocaliser, RelocaliserParams
from estimators.ptam.tracker import Tracker, TrackerParams, TrackResult
from hal.types import CameraFrame, ImuSample, SensorBatch

log = logging.getLogger(__name__)


class FrontEnd:
    """Frames in, poses out: the tracking thread of PTAM over the map snapshots of a mapping runner."""

    def __init__(self, params: PtamParams, camera: CameraModel, inertial: Inertial, runner: MappingRunner,
                 seed: int, time_offset_s: float = 0.0) -> None:
        self.params = params
        self.time_offset_s = time_offset_s  # the calibration's camera-IMU offset
        self.camera = camera
        self.inertial = inertial
        self.runner = runner
        self.tracker = Tracker(camera, TrackerParams(max_points=params.max_tracked_points), seed)
        self.relocaliser = Relocaliser(camera, self.tracker, RelocaliserParams(), seed)
        self.quality = QualityMonitor(QualityParams())
        self.bootstrapper = Bootstrapper(camera, BootstrapParams(max_attempts=params.bootstrap_attempts), seed,
                                         ground_check=params.ground_check and params.use_imu,
                                         known_height_m=params.known_height_m)
        self.keyframes = KeyframePolicy(params, camera)
        self.exposure = ExposureNormaliser()
        self.map_snapshot: MapSnapshot = EMPTY_SNAPSHOT
        self.metric = False  # the map's scale is metric (an INS baseline or a stored map)
        self.stored_map = False
        self.frame_index = 0
        self.last_frame_seq = -1
        self.last_estimate: PoseEstimate | None = None
        self._last_imu: ImuSample | None = None  # the newest sample stepped: held to a frame's instant

    def feed(self, batch: SensorBatch) -> list[PoseEstimate]:
        """One sensor batch: IMU samples up to each frame's capture, then the frame (every n-th is processed)."""
        samples = sorted(batch.imu, key=lambda s: s.t_s)
        onboard = batch.attitude  # taken in after the samples up to its time
        out: list[PoseEstimate] = []
        i = 0

        def step(sample: ImuSample) -> None:
            nonlocal onboard
            if onboard is not None and sample.t_s > onboard.t_s:
                self.inertial.level_with(onboard)
                onboard = None
            self.inertial.imu_step(sample)
            self._last_imu = sample

        for frame in sorted((self._at_image_instant(f) for f in batch.frames), key=lambda f: f.t_capture_s):
            while i < len(samples) and samples[i].t_s <= frame.t_capture_s + 1e-9:
                step(samples[i])
                i += 1
            if self._last_imu is not None:
                hold_to(self.inertial, frame.t_capture_s, self._last_imu)
            self.frame_index += 1
            if (self.frame_index - 1) % self.params.process_every_n_frames:
                continue
            out.append(self._process(frame, batch.t_s))
        for sample in samples[i:]:
            step(sample)
        if onboard is not None:
            self.inertial.level_with(onboard)
        return out

    def _at_image_instant(self, frame: CameraFrame) -> CameraFrame:
        """The frame stamped at the instant its image shows: the stamp less the calibration's camera-IMU offset
        and half the exposure (the image averages the motion over it). The pixels stay lazy."""
        shift = self.time_offset_s + 0.5 * frame.exposure_s
        if shift == 0.0:
            return frame
        return CameraFrame(frame.t_capture_s - shift, frame.seq, frame.width, frame.height,
                           render=lambda: frame.image, exposure_s=frame.exposure_s)

    def install(self, snapshot: MapSnapshot, metric: bool, stored: bool) -> None:
        """A new map (bootstrap result or stored map) to track against."""
        self.map_snapshot = snapshot
        self.metric = metric
        self.stored_map = stored

    def restart(self) -> None:
        """Discard the map and acquire a new one."""
        self.install(self.runner.reset(), False, False)
        self.tracker.clear()
        self.quality.lose()
        self.bootstrapper.reset()

    def _process(self, frame: CameraFrame, t_available: float) -> PoseEstimate:
        self.last_frame_seq = frame.seq
        polled = self.runner.poll(self.frame_index)
        if polled is not None:
            self.map_snapshot = polled
        t = frame.t_capture_s
        if self.map_snapshot.num_keyframes == 0:
            return self._bootstrap(frame, t_available)
        if self.inertial.too_close():
            self._lose()
            return self._estimate(t, t_available, TrackingQuality.LOST, None, {"too_close"})
        if self.tracker.num_tracked == 0:
            return self._relocalise(frame, t_available)
        return self._track(frame, t_available)

    def _bootstrap(self, frame: CameraFrame, t_available: float) -> PoseEstimate:
        t = frame.t_capture_s
        ins = self.inertial.ins_camera()
        flags = {PoseFlag.BOOTSTRAP, PoseFlag.NO_METRIC_SCALE}
        if self.inertial.too_close():
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags | {PoseFlag.TOO_CLOSE})
        if self.bootstrapper.exhausted:
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags | {PoseFlag.BOOTSTRAP_FAILED})
        frame = self._at_reference_exposure(frame)
        result = self.bootstrapper.feed(frame.image, t, ins)
        if result is None:
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags)
        self.install(self.runner.install(result.the_map), result.metric, False)
        self.inertial.alignment = result.alignment
        self.tracker.reset(frame.image, result.point_ids, result.uv_last)
        self.quality.trust()
        pose = result.the_map.keyframes[max(result.the_map.keyframes)].pose
        self.inertial.start_motion(pose, t, ins, self.metric)
        self.keyframes.frames_since_keyframe = 0
        quality = self.quality.update(True, len(result.point_ids), 1.0)
        return self._estimate(t, t_available, quality, pose, {PoseFlag.BOOTSTRAP_DONE})

    def _track(self, frame: CameraFrame, t_available: float) -> PoseEstimate:
        t = frame.t_capture_s
        frame = self._at_reference_exposure(frame)
        predicted = self.inertial.predict(t)
        result = self.tracker.track(frame.image, predicted, self.map_snapshot,
                                    hold_rotation=self.inertial.holds_rotation)
        pose = result.pose
        flags: set[PoseFlag] = set()
        if pose is not None and self.inertial.jumped(pose, predicted):
            pose = None
            flags.add(PoseFlag.INCONSISTENT_MOTION)
        quality = self.quality.update(pose is not None, result.inliers, result.ratio)
        if quality is TrackingQuality.LOST or pose is None:
            self._lose()
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags)
        consistent = self.inertial.accept(pose, t, result.visual_R)
        if not consistent:  # tracking degrading: the inertial state disagrees
            flags.add(PoseFlag.INCONSISTENT_MOTION)
            if quality is TrackingQuality.GOOD:
                quality = TrackingQuality.POOR
        if consistent and self._may_map(quality, result) and self.keyframes.want(frame.image, pose, self.map_snapshot,
                                                                                 self.tracker, self.runner):
            self._submit_keyframe(frame, pose)
            flags.add(PoseFlag.KEYFRAME)
        self.keyframes.frames_since_keyframe += 1
        return self._estimate(t, t_available, quality, pose, flags)

    def _may_map(self, quality: TrackingQuality, result: TrackResult) -> bool:
        """Keyframes only from good tracking (paper 4.3), or from clean tracking that is poor only for
        lack of points (a young map must grow); never while proving a relocalisation."""
        if quality is TrackingQuality.GOOD:
            return True
        return (quality is TrackingQuality.POOR and not self.quality.on_probation and result.ratio >= 0.85
                and result.inliers >= self.quality.params.usable_min_inliers)

    def _submit_keyframe(self, frame: CameraFrame, pose: Pose) -> None:
        request = KeyframeRequest(frame.t_capture_s, frame.image, pose, self.tracker.ids.copy(),
                                  self.tracker.uv.copy())
        self.runner.submit(AddKeyframe(request), self.frame_index)
        self.keyframes.frames_since_keyframe = 0

    def _at_reference_exposure(self, frame: CameraFrame) -> CameraFrame:
        """The frame with a global exposure change divided out (see `exposure.py`)."""
        image = self.exposure.normalise(frame.image)
        if image is frame.image:
            return frame
        return CameraFrame(frame.t_capture_s, frame.seq, frame.width, frame.height, image=image,
                           exposure_s=frame.exposure_s)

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
        frame = self._at_reference_exposure(frame)
        recovery = self.relocaliser.relocalise(frame.image, self.map_snapshot, self.inertial.dead_reckoned(),
                                               lambda found: self._plausible(found, t))
        if recovery is None:
            return self._estimate(t, t_available, TrackingQuality.LOST, None, flags)
        self.tracker.reset(frame.image, recovery.point_ids, recovery.uv)
        self.inertial.reseat(recovery.pose, t, self.metric)
        quality = self.quality.update(True, len(recovery.point_ids), 1.0)
        return self._estimate(t, t_available, quality, recovery.pose, {PoseFlag.RELOCALISED, recovery.source})

    def _plausible(self, recovery: Recovery, t: float) -> bool:
        """A verified recovery agrees with the inertial state (see `plausibility.py`)."""
        reason = self.inertial.implausible(recovery.pose, t, len(recovery.point_ids))
        if reason is not None:
            log.debug("ptam: a relocalisation at %.2f s rejected: %s", t, reason)
        return reason is None

    def _estimate(self, t_capture: float, t_available: float, quality: TrackingQuality, pose_M: Pose | None,
                  flags: set[PoseFlag]) -> PoseEstimate:
        flags = set(flags)
        ekf = self.inertial.ekf
        if not self.metric or (ekf.initialized and ekf.scale_std > self.params.metric_scale_std):
            flags.add(PoseFlag.NO_METRIC_SCALE)
        if self.stored_map:
            flags.add(PoseFlag.STORED_MAP)
        if self.runner.stopped:
            flags.add(PoseFlag.MAPPING_STOPPED)
        r_I = R_IH = None
        if pose_M is not None and quality is not TrackingQuality.LOST:
            r_I, R_IH = self.inertial.body_in_I(pose_M)
        snap = self.map_snapshot
        estimate = PoseEstimate(t_capture_s=t_capture, t_available_s=t_available, quality=quality, r_I=r_I,
                                R_IH=R_IH, keyframes=snap.num_keyframes, points=snap.num_points,
                                scale=self.inertial.alignment.scale, flags=frozenset(flags))
        if estimate.has_pose:
            self.last_estimate = estimate
        return estimate

    def tracked_uv(self) -> np.ndarray:
        """The pixels of the points tracked in the newest frame."""
        return self.tracker.uv.copy()
