"""Thin adapters to pycolmap: rigid transforms, two-view geometry, absolute pose (seeded RANSAC).

Pixels cross into pycolmap in COLMAP's convention (see camera.to_colmap).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from estimators.ptam.camera import CameraModel, to_colmap
from estimators.ptam.frames import Pose


def to_rigid(pose: Pose) -> pycolmap.Rigid3d:
    return pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(pose.R, float)), np.asarray(pose.t, float))


def from_rigid(rigid: pycolmap.Rigid3d) -> Pose:
    return Pose(np.array(rigid.rotation.matrix()), np.array(rigid.translation, float))


@dataclass(frozen=True)
class TwoView:
    """Relative pose cam2_from_cam1 (unit translation) with the inlier matches and the model used.

    For the PLANAR model pycolmap's homography decomposition returns the translation divided by
    camera 1's distance to the plane; `baseline_over_plane_distance` keeps that ratio.
    """

    cam2_from_cam1: Pose
    inliers: np.ndarray  # (K,) indices into the input correspondences
    config: str
    baseline_over_plane_distance: float | None


def two_view(camera: CameraModel, uv1: np.ndarray, uv2: np.ndarray, seed: int, max_error_px: float = 2.0
             ) -> TwoView | None:
    """pycolmap's calibrated two-view geometry (E/F/H model selection, planar-aware decomposition)."""
    cam = camera.pycolmap_camera()
    n = len(uv1)
    options = pycolmap.TwoViewGeometryOptions()
    options.compute_relative_pose = True
    options.detect_watermark = False
    options.ransac.max_error = max_error_px
    options.ransac.random_seed = seed
    options.ransac.min_num_trials = 200
    matches = np.column_stack((np.arange(n), np.arange(n))).astype(np.uint32)
    geometry = pycolmap.estimate_calibrated_two_view_geometry(cam, to_colmap(uv1), cam, to_colmap(uv2), matches,
                                                              options)
    config = pycolmap.TwoViewGeometryConfiguration(geometry.config).name
    if config not in ("CALIBRATED", "PLANAR", "PLANAR_OR_PANORAMIC"):
        return None
    inliers = np.asarray(geometry.inlier_matches, np.int64).reshape(-1, 2)[:, 0]
    relative = from_rigid(geometry.cam2_from_cam1)
    norm = float(np.linalg.norm(relative.t))
    if norm < 1e-9:
        return None
    ratio = norm if config == "PLANAR" else None
    return TwoView(Pose(relative.R, relative.t / norm), inliers, config, ratio)


def absolute_pose_ransac(camera: pycolmap.Camera, uv: np.ndarray, xyz: np.ndarray, seed: int,
                         max_error_px: float = 3.0) -> tuple[Pose, np.ndarray] | None:
    """Robust PnP (LO-RANSAC + refinement): cam_from_world and the inlier mask, or None."""
    if len(uv) < 6:
        return None
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = max_error_px
    est.ransac.random_seed = seed
    est.ransac.confidence = 0.999
    est.ransac.min_num_trials = 30
    result = pycolmap.estimate_and_refine_absolute_pose(to_colmap(uv), np.asarray(xyz, np.float64), camera, est,
                                                        pycolmap.AbsolutePoseRefinementOptions())
    if result is None:
        return None
    return from_rigid(result["cam_from_world"]), np.asarray(result["inlier_mask"], bool).reshape(-1)


def refine_pose(camera: pycolmap.Camera, prior: Pose, uv: np.ndarray, xyz: np.ndarray,
                loss_scale_px: float = 1.5) -> Pose | None:
    """Robust (Cauchy) least-squares refinement of cam_from_world from a prior, no RANSAC."""
    if len(uv) < 4:
        return None
    options = pycolmap.AbsolutePoseRefinementOptions()
    options.loss_function_scale = loss_scale_px
    options.max_num_iterations = 10
    result = pycolmap.refine_absolute_pose(to_rigid(prior), to_colmap(uv), np.asarray(xyz, np.float64),
                                           np.ones(len(uv), bool), camera, options)
    if result is None:
        return None
    return from_rigid(result["cam_from_world"])
