"""Keyframe selection (paper Section 4.3): which tracked frames become keyframes of the map."""

from __future__ import annotations

import numpy as np

from estimators.ptam.camera import CameraModel
from estimators.ptam.features import texture_fraction
from estimators.ptam.frames import Pose
from estimators.ptam.mapdata import MapSnapshot
from estimators.ptam.mapping import MappingRunner
from estimators.ptam.params import PtamParams
from estimators.ptam.tracker import Tracker, grid_cells

COVERAGE_GRID = (8, 5)


class KeyframePolicy:
    """Conservative selection: far enough from every keyframe, the view not yet mapped (or too few map
    points tracked in it), no occlusion, the mapper keeping up."""

    def __init__(self, params: PtamParams, camera: CameraModel) -> None:
        self.params = params
        self.camera = camera
        self.frames_since_keyframe = 0

    def want(self, image: np.ndarray, pose: Pose, snap: MapSnapshot, tracker: Tracker, runner: MappingRunner) -> bool:
        """Whether the frame just tracked at `pose` should become a keyframe."""
        p = self.params
        if (self.frames_since_keyframe < p.keyframe_min_gap_frames or runner.pending > 1
                or runner.stopped or snap.num_keyframes >= p.max_keyframes):
            return False
        rows = snap.rows(tracker.ids)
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
        thin = tracker.num_tracked < 0.5 * p.max_tracked_points  # e.g. zooming in while descending
        if (not thin and depth_change < p.keyframe_depth_ratio
                and self.coverage(pose, local, snap) >= p.keyframe_min_coverage):
            return False
        return texture_fraction(image) >= p.keyframe_min_texture

    def coverage(self, pose: Pose, local: list, snap: MapSnapshot) -> float:
        """Share of the view's grid cells containing a projected map point of the local keyframes (how
        mapped the view already is)."""
        ids = np.unique(np.concatenate([kf.point_ids[kf.point_ids >= 0] for kf in local]))
        rows = snap.rows(ids)
        uv, front = self.camera.project(pose.apply(snap.points_xyz[rows[rows >= 0]]))
        inside = front & self.camera.inside(uv)
        cells = np.unique(grid_cells(uv[inside], self.camera, COVERAGE_GRID))
        return len(cells) / (COVERAGE_GRID[0] * COVERAGE_GRID[1])
