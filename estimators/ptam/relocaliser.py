"""Keyframe-based recovery when tracking is lost (PTAM's relocaliser, with two kinds of hypothesis).

A hypothesis is a camera pose and the keyframe to look from: the inertially dead-reckoned pose
with its nearest keyframe, then the keyframes most similar to the image (PTAM's small blurred
thumbnails) with a pose from ORB matches to their map points and seeded RANSAC. A hypothesis
counts only once the keyframe's map points, searched from it, give a pose with many inliers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from estimators.base import PoseFlag
from estimators.ptam import klt
from estimators.ptam.camera import CameraModel
from estimators.ptam.colmap import absolute_pose_ransac, refine_pose
from estimators.ptam.features import detect_corners, orb_descriptors, thumbnail
from estimators.ptam.frames import Pose
from estimators.ptam.mapdata import Keyframe, MapSnapshot
from estimators.ptam.tracker import Tracker, search_in_keyframe
from estimators.ptam.triangulation import reprojection_errors


@dataclass(frozen=True)
class RelocaliserParams:
    """How many keyframes to try and what a verified recovery needs."""

    candidates: int = 3
    min_inliers: int = 40
    min_ratio: float = 0.6
    max_descriptor_distance: int = 60
    ratio_test: float = 0.8
    search_klt: klt.KltOptions = klt.KltOptions(window_px=21, levels=3, iterations=30, max_error=25.0,
                                                backward_tol_px=1.0)
    inlier_px: float = 2.5


@dataclass(frozen=True)
class Recovery:
    """A verified pose (cam_from_world in M) with the map points found at it."""

    pose: Pose
    point_ids: np.ndarray
    uv: np.ndarray
    keyframe_id: int
    source: PoseFlag  # which hypothesis found the pose


class Relocaliser:
    """Tries dead-reckoned and appearance hypotheses against the map snapshot."""

    def __init__(self, camera: CameraModel, tracker: Tracker, params: RelocaliserParams, seed: int) -> None:
        self.camera = camera
        self.tracker = tracker
        self.params = params
        self.seed = seed
        self.attempts = 0
        self._descriptors: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # keyframe id -> (image, descriptors)

    def relocalise(self, image: np.ndarray, snapshot: MapSnapshot, dead_reckoned: Pose | None,
                   plausible: Callable[["Recovery"], bool] = lambda _: True) -> Recovery | None:
        """A verified recovery the caller finds plausible (the next hypothesis is tried otherwise), or None
        (the caller reports LOST)."""
        if snapshot.num_keyframes == 0:
            return None
        self.attempts += 1
        if dead_reckoned is not None:
            kf = self.tracker.nearest_keyframe(snapshot, dead_reckoned, np.zeros(0, np.int64))
            found = self._verify(image, snapshot, dead_reckoned, kf, PoseFlag.DEAD_RECKONING)
            if found is not None and plausible(found):
                return found
        corners = detect_corners(image, 400, 10.0, 0.0003)
        if len(corners) < 20:
            return None
        descriptors, valid = orb_descriptors(image, corners)
        corners, descriptors = corners[valid], descriptors[valid]
        for kf in self._ranked(image, snapshot, dead_reckoned):
            pose = self._pose_from_matches(snapshot, kf, corners, descriptors)
            if pose is not None:
                found = self._verify(image, snapshot, pose, kf, PoseFlag.APPEARANCE)
                if found is not None and plausible(found):
                    return found
        return None

    def _ranked(self, image: np.ndarray, snapshot: MapSnapshot, near: Pose | None) -> list[Keyframe]:
        """Keyframes by thumbnail similarity (zero-mean NCC), best first."""
        scores = snapshot.thumbnails @ thumbnail(image).ravel()
        return [snapshot.keyframes[i] for i in np.argsort(-scores, kind="stable")[:self.params.candidates]]

    def keyframe_descriptors(self, kf: Keyframe) -> np.ndarray:
        """ORB descriptors of every keypoint of a keyframe, computed when first asked for (a flight that never
        relocalises never pays for them) and extended as keypoints are appended; the keyframe's image
        identifies it (a replaced map has other images)."""
        image, known = self._descriptors.get(kf.id, (None, np.zeros((0, 32), np.uint8)))
        if image is not kf.image:
            known = np.zeros((0, 32), np.uint8)
        if len(known) < len(kf.uv):
            added, _ = orb_descriptors(kf.image, kf.uv[len(known):])
            known = np.vstack((known, added))
            self._descriptors[kf.id] = (kf.image, known)
        return known[:len(kf.uv)]

    def _pose_from_matches(self, snapshot: MapSnapshot, kf: Keyframe, corners: np.ndarray,
                           descriptors: np.ndarray) -> Pose | None:
        has = kf.point_ids >= 0
        rows = snapshot.rows(kf.point_ids[has])
        kf_desc = self.keyframe_descriptors(kf)[has][rows >= 0]
        xyz = snapshot.points_xyz[rows[rows >= 0]]
        if len(kf_desc) < 10:
            return None
        matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        pairs = matcher.knnMatch(descriptors, kf_desc, k=2)
        uv, X = [], []
        for pair in pairs:
            if len(pair) < 2:
                continue
            best, second = pair
            p = self.params
            if best.distance <= p.max_descriptor_distance and best.distance < p.ratio_test * second.distance:
                uv.append(corners[best.queryIdx])
                X.append(xyz[best.trainIdx])
        if len(uv) < 12:
            return None
        found = absolute_pose_ransac(self.tracker.colmap_camera, np.array(uv), np.array(X),
                                     self.seed + self.attempts, 4.0)
        if found is None or found[1].sum() < 12:
            return None
        return found[0]

    def _verify(self, image: np.ndarray, snapshot: MapSnapshot, pose: Pose, kf: Keyframe | None,
                source: PoseFlag) -> Recovery | None:
        """Search the keyframe's points from the hypothesis; accept a pose only with many inliers."""
        if kf is None:
            return None
        plane = self.tracker.plane(kf, snapshot)
        if plane is None:
            return None
        has = kf.point_ids >= 0
        ids, uv_kf = kf.point_ids[has], kf.uv[has]
        rows = snapshot.rows(ids)
        ids, uv_kf, xyz = ids[rows >= 0], uv_kf[rows >= 0], snapshot.points_xyz[rows[rows >= 0]]
        proj, front = self.camera.project(pose.apply(xyz))
        visible = front & self.camera.inside(proj, 16.0)
        if visible.sum() < self.params.min_inliers:
            return None
        ids, uv_kf, xyz, proj = ids[visible], uv_kf[visible], xyz[visible], proj[visible]
        uv, ok = search_in_keyframe(self.camera, image, pose, kf, plane, uv_kf, proj, self.params.search_klt)
        if ok.sum() < self.params.min_inliers:
            return None
        found = absolute_pose_ransac(self.tracker.colmap_camera, uv[ok], xyz[ok], self.seed + self.attempts,
                                     self.params.inlier_px)
        if found is None:
            return None
        refined = refine_pose(self.tracker.colmap_camera, found[0], uv[ok][found[1]], xyz[ok][found[1]])
        if refined is None:
            return None
        inliers = reprojection_errors(self.camera, refined, xyz[ok], uv[ok]) < self.params.inlier_px
        if inliers.sum() < self.params.min_inliers or inliers.sum() < self.params.min_ratio * visible.sum():
            return None
        return Recovery(refined, ids[ok][inliers], uv[ok][inliers], kf.id, source)
