"""The PTAM estimator plugin: camera frames and IMU samples in, body poses in I out.

The front end (`frontend.py`) bootstraps, tracks and relocalises per frame; the inertial side
(`inertial.py`) runs the strapdown INS before the map exists (metric bootstrap), the motion model's
rotation, the scale EKF and the realign to gravity; mapping jobs (keyframes, bundle adjustment) run off
the tick through a MappingRunner. The pose comes out of the map frame M through the map-to-inertial
similarity (scale from the EKF, R_IM from realigns). This class is the plugin's face: the interface of
`estimators/base.py`, the stored maps and the mapping runner's life.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimators.base import (Estimator, EstimatorContext, EstimatorSnapshot, MapInfo, PoseEstimate,
                             RealignResult, ScaleExcitation)
from estimators.ptam.camera import CameraModel
from estimators.ptam.frames import Mount
from estimators.ptam.frontend import FrontEnd
from estimators.ptam.inertial import Inertial
from estimators.ptam.mapdata import MapSnapshot
from estimators.ptam.mapper import MapperCore, MapperParams
from estimators.ptam.mapping import DeterministicMapping, FixedFrameProcessMapping, MappingRunner, ProcessMapping
from estimators.ptam.params import PtamParams
from hal.types import SensorBatch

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


def _make_runner(params: PtamParams, camera: CameraModel, live: bool) -> MappingRunner:
    mapper_params = _mapper_params(params.use_imu)
    mode = params.mapping_mode
    if mode == "process" or (mode == "auto" and live):
        return ProcessMapping(camera, mapper_params)
    if mode == "deterministic_process":
        return FixedFrameProcessMapping(camera, mapper_params, params.mapping_latency_frames)
    return DeterministicMapping(MapperCore(camera, mapper_params), params.mapping_latency_frames)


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
        mount = Mount(np.array(cal.R_HC, float), np.array(cal.t_H_cam_m, float))
        self.inertial = Inertial(params, mount, float(context.vehicle.g_m_s2))
        self.runner = _make_runner(params, self.camera, bool(context.live))
        self.front = FrontEnd(params, self.camera, self.inertial, self.runner, int(context.seed), cal.time_offset_s)
        self._closed = False
        self._viz_key: tuple | None = None
        self._viz_snap: MapSnapshot | None = None
        self._viz_map: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 3)), np.zeros((0, 3)))
        if params.map_path:
            self._load_stored_map(params.map_path)

    # -- plugin interface ----------------------------------------------------------------------------
    def update(self, batch: SensorBatch) -> list[PoseEstimate]:
        return self.front.feed(batch)

    def realign(self) -> RealignResult:
        """Rotate the map's image in I so the accelerometer's gravity points along +z_I (about the body)."""
        last = self.front.last_estimate
        if last is None or not last.has_pose or self.front.map_snapshot.num_keyframes == 0:
            return RealignResult(False, 0.0, np.zeros(3), "no tracked pose")
        result = self.inertial.realign(last.t_capture_s, last.r_I, self._ground_in_view_I())
        if result.applied:
            r_after, R_after = self.inertial.body_in_I(self.inertial.last_pose_M)
            self.front.last_estimate = replace(last, r_I=r_after, R_IH=R_after)
        return result

    def _ground_in_view_I(self) -> np.ndarray:
        """The map points tracked in the newest frame, in I (the ground under the camera)."""
        snap = self.front.map_snapshot
        rows = snap.rows(self.front.tracker.ids)
        return self.inertial.alignment.point_to_I(snap.points_xyz[rows[rows >= 0]])

    def restart_bootstrap(self) -> bool:
        """Discard the map and acquire a new one (the executive's acquire retry)."""
        self.front.restart()
        self.inertial.restart()
        return True

    def scale_excitation(self) -> ScaleExcitation | None:
        """A vertical bob until the map's scale has been measured from one (`scale_fit.py`)."""
        if not self.inertial.wants_excitation:
            return None
        fit = self.inertial.excitation.params
        return ScaleExcitation(fit.amplitude_m, fit.frequency_hz)

    def map_info(self) -> MapInfo:
        return MapInfo(self.front.map_snapshot.num_keyframes, self.front.map_snapshot.num_points)

    def load_map(self, path: Path) -> None:
        """Take off from a stored map (its directory or `map.json`); before the first update."""
        self._load_stored_map(str(path))

    def snapshot(self) -> EstimatorSnapshot | None:
        """The tracked features of the newest frame and the map in I (for the viewer)."""
        snap = self.front.map_snapshot
        if snap.num_keyframes == 0:
            return None
        alignment = self.inertial.alignment
        key = (alignment.scale, alignment.R_IM.tobytes(), alignment.t_IM.tobytes())
        if self._viz_key != key or self._viz_snap is not snap:
            self._viz_snap = snap
            self._viz_key = key
            self._viz_map = (alignment.point_to_I(snap.points_xyz), alignment.point_to_I(snap.centers),
                             np.array([alignment.R_IM @ kf.pose.R.T for kf in snap.keyframes]).reshape(-1, 3, 3))
        uv = self.front.tracked_uv()
        return EstimatorSnapshot(uv, np.ones(len(uv), bool), self._viz_map[0], self._viz_map[1],
                                 self.front.last_frame_seq, keyframes_R_IC=self._viz_map[2])

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            try:
                self._flush_mapping()
            except RuntimeError as exc:  # a failed job leaves the map as it was before it
                log.error("ptam: a mapping job failed: %s", exc)
            if self.params.save_map_path and self.front.map_snapshot.num_keyframes:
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
        return save_map(Path(path), self.runner.the_map(), self.camera, self.inertial.alignment, self.front.metric)

    def _flush_mapping(self) -> None:
        """Finish the queued mapping jobs and track on their newest snapshot."""
        snapshot = self.runner.flush()
        if snapshot is not None:
            self.front.map_snapshot = snapshot

    def _load_stored_map(self, path: str) -> None:
        from estimators.ptam.store import load_map

        stored = load_map(Path(path))
        mine, theirs = self.camera, stored.camera
        if (mine.width, mine.height, mine.distortion_model) != (theirs.width, theirs.height,
                                                                 theirs.distortion_model) or not np.allclose(
                [mine.fx, mine.fy, mine.cx, mine.cy, *mine.distortion],
                [theirs.fx, theirs.fy, theirs.cx, theirs.cy, *theirs.distortion], rtol=1e-3, atol=1e-3):
            raise ValueError(f"map_path: {path}: the stored map was made with another camera calibration")
        self.front.install(self.runner.install(stored.the_map), stored.metric, True)
        self.inertial.alignment = stored.alignment
        self.front.quality.lose()
