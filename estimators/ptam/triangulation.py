"""Two-view triangulation with the checks a new map point must pass: depth, parallax, reprojection."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from estimators.ptam.camera import CameraModel
from estimators.ptam.frames import Pose


@dataclass(frozen=True)
class TriangulationChecks:
    """Thresholds for accepting a triangulated point."""

    min_parallax_deg: float = 1.5
    max_reprojection_px: float = 2.0
    min_depth_ratio: float = 0.2  # of the reference depth, when one is given
    max_depth_ratio: float = 5.0


def reprojection_errors(camera: CameraModel, pose: Pose, xyz: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Pixel distance between observations and projections (inf behind the camera)."""
    proj, front = camera.project(pose.apply(xyz))
    err = np.linalg.norm(proj - uv, axis=1)
    return np.where(front, err, np.inf)


def parallax_deg(pose1: Pose, pose2: Pose, xyz: np.ndarray) -> np.ndarray:
    """Angle between the two viewing rays of each point, degrees."""
    r1 = xyz - pose1.center
    r2 = xyz - pose2.center
    cos = np.sum(r1 * r2, axis=1) / (np.linalg.norm(r1, axis=1) * np.linalg.norm(r2, axis=1) + 1e-12)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def triangulate(camera: CameraModel, pose1: Pose, pose2: Pose, uv1: np.ndarray, uv2: np.ndarray,
                checks: TriangulationChecks, reference_depth: float | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) in the world frame of the poses and the mask of those passing the checks."""
    if len(uv1) == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    xy1 = camera.normalized(uv1).T
    xy2 = camera.normalized(uv2).T
    X_h = cv2.triangulatePoints(pose1.matrix3x4(), pose2.matrix3x4(), xy1, xy2)
    w = X_h[3]
    valid = np.abs(w) > 1e-12
    xyz = (X_h[:3] / np.where(valid, w, 1.0)).T
    depth1 = pose1.apply(xyz)[:, 2]
    depth2 = pose2.apply(xyz)[:, 2]
    ok = valid & (depth1 > 0) & (depth2 > 0)
    ok &= parallax_deg(pose1, pose2, xyz) >= checks.min_parallax_deg
    ok &= reprojection_errors(camera, pose1, xyz, uv1) <= checks.max_reprojection_px
    ok &= reprojection_errors(camera, pose2, xyz, uv2) <= checks.max_reprojection_px
    if reference_depth is not None:
        ratio = depth1 / reference_depth
        ok &= (ratio >= checks.min_depth_ratio) & (ratio <= checks.max_depth_ratio)
    return xyz, ok
