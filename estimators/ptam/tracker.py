"""The tracking thread's per-frame work: find map points in the image and refine the camera pose.

Tracked map points move frame to frame by KLT started at their projection under the motion
model's predicted pose; the pose is refined robustly (pycolmap, Cauchy loss; seeded RANSAC when
the prediction fails). Map points are (re)acquired from the nearest keyframe: its image is warped
into the current view by the homography of its dominant plane, then KLT finds each point near its
projection. Re-acquiring long tracks the same way removes KLT drift: every measurement stays
anchored to a keyframe's appearance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators.ptam import klt
from estimators.ptam.camera import CameraModel
from estimators.ptam.colmap import absolute_pose_ransac, refine_pose
from estimators.ptam.frames import Pose
from estimators.ptam.mapdata import Keyframe, MapSnapshot
from estimators.ptam.triangulation import reprojection_errors
from estimators.ptam.warp import PlaneWarp
from hal.frames import rotation_angle


@dataclass(frozen=True)
class TrackerParams:
    """How many points to track, how to search for them and when a correspondence is an inlier."""

    max_points: int = 200  # paper Section 4.3: reduced from 1000 to 200
    # The inertial prediction lands within a few pixels: one pyramid level is capture range enough. (Without it
    # KLT would do, at half the cost, but it keeps points on texture-less ground for a few frames: the coarse
    # level is what makes them fail at once.)
    klt: klt.KltOptions = field(default_factory=lambda: klt.KltOptions(window_px=13, levels=1, iterations=10))
    acquire_klt: klt.KltOptions = field(default_factory=lambda: klt.KltOptions(window_px=15, levels=0,
                                                                               iterations=20, max_error=25.0))
    inlier_px: float = 2.5
    acquire_every_frames: int = 3
    max_acquire: int = 120
    reanchor_age_frames: int = 20
    margin_px: int = 12
    grid: tuple[int, int] = (10, 6)
    visual_rotation_every_frames: int = 9  # with the inertial rotation held: how often vision refines its own


@dataclass(frozen=True)
class TrackResult:
    """One frame's outcome: pose cam_from_world in M (None when it failed) and the statistics."""

    pose: Pose | None
    inliers: int
    candidates: int
    used_ransac: bool
    anchor_kf: int | None  # keyframe used for (re)acquisition in this frame
    visual_R: np.ndarray | None = None  # R_CM of the freely refined pose (vision's own rotation), when refined

    @property
    def ratio(self) -> float:
        return self.inliers / self.candidates if self.candidates else 0.0


def dominant_plane(X_C: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Plane (n, d), n.X = d with n towards the scene, through camera-frame points (least squares).

    Falls back to the fronto-parallel plane at the median depth when the fit is implausible.
    """
    if len(X_C) < 8:
        return None
    centroid = np.median(X_C, axis=0)
    _, _, Vt = np.linalg.svd(X_C - centroid, full_matrices=False)
    n = Vt[2] if Vt[2][2] >= 0 else -Vt[2]
    d = float(n @ centroid)
    if d <= 1e-6 or n[2] < 0.3:
        return np.array([0.0, 0.0, 1.0]), max(float(np.median(X_C[:, 2])), 1e-3)
    return n, d


def keyframe_plane(kf: Keyframe, snapshot: MapSnapshot) -> tuple[np.ndarray, float] | None:
    """The dominant plane of a keyframe's map points in its camera frame."""
    rows = snapshot.rows(kf.point_ids[kf.point_ids >= 0])
    rows = rows[rows >= 0]
    return dominant_plane(kf.pose.apply(snapshot.points_xyz[rows]))


def search_in_keyframe(camera: CameraModel, image: np.ndarray, pose: Pose, kf: Keyframe,
                       plane: tuple[np.ndarray, float], uv_kf: np.ndarray, uv_guess: np.ndarray,
                       options: klt.KltOptions) -> tuple[np.ndarray, np.ndarray]:
    """Find keyframe keypoints in the image: warp the keyframe into the view of `pose`, then KLT.

    With a pyramid (a rough hypothesis) the whole keyframe is warped; without one (the guess is a
    projection from a tracked pose, within a window) only a patch around each point is, which costs
    a fraction of a full-image warp.
    """
    warp = PlaneWarp(camera, pose.compose(kf.pose.inverse()), plane[0], plane[1])
    uv_warped = warp.transfer(uv_kf)
    if options.levels == 0:
        warped = warp.push_patches(kf.image, uv_kf, uv_warped, options.window_px + 4)
    else:
        warped = warp.push(kf.image)
    return klt.track(warped, image, uv_warped, uv_guess, options)


def refine_translation(camera: CameraModel, prior: Pose, uv: np.ndarray, xyz: np.ndarray,
                       loss_px: float = 1.5, iterations: int = 6) -> Pose | None:
    """cam_from_world with the rotation held at the prior's, translation by robust Gauss-Newton.

    The inertial attitude fixes the rotation; three unknowns are well conditioned even where the
    full pose is not (the tilt-translation ambiguity over a planar, centred set of points).
    """
    if len(uv) < 4:
        return None
    xy = camera.normalized(uv)
    f = 0.5 * (camera.fx + camera.fy)
    X_r = xyz @ prior.R.T
    t = prior.t.astype(float).copy()
    for _ in range(iterations):
        X_c = X_r + t
        z = X_c[:, 2]
        if np.any(z <= 1e-6):
            return None
        inv_z = 1.0 / z
        a, b = X_c[:, 0] * inv_z, X_c[:, 1] * inv_z
        ru, rv = f * (a - xy[:, 0]), f * (b - xy[:, 1])
        w = 1.0 / (1.0 + (ru * ru + rv * rv) / (loss_px * loss_px))
        # Jacobian rows: d(ru)/dt = f/z (1, 0, -a), d(rv)/dt = f/z (0, 1, -b).
        g = w * (f * inv_z) ** 2
        g_sum, ga, gb = g.sum(), -(g * a).sum(), -(g * b).sum()
        A = np.array([[g_sum, 0.0, ga], [0.0, g_sum, gb], [ga, gb, (g * (a * a + b * b)).sum()]])
        h = w * f * inv_z
        rhs = np.array([(h * ru).sum(), (h * rv).sum(), -(h * (a * ru + b * rv)).sum()])
        try:
            step = np.linalg.solve(A + 1e-9 * np.eye(3), -rhs)
        except np.linalg.LinAlgError:
            return None
        t += step
        if float(step @ step) < 1e-10:  # 0.01 mm in a metric map
            break
    return Pose(prior.R, t)


def grid_cells(uv: np.ndarray, camera: CameraModel, grid: tuple[int, int]) -> np.ndarray:
    cols, rows = grid
    cx = np.clip((uv[:, 0] * cols / camera.width).astype(int), 0, cols - 1)
    cy = np.clip((uv[:, 1] * rows / camera.height).astype(int), 0, rows - 1)
    return cy * cols + cx


def spread_selection(uv: np.ndarray, camera: CameraModel, grid: tuple[int, int], limit: int,
                     priority: np.ndarray | None = None) -> np.ndarray:
    """Indices of at most `limit` points taken round-robin over grid cells (by priority within a cell)."""
    n = len(uv)
    if n <= limit:
        return np.arange(n)
    cells = grid_cells(uv, camera, grid)
    prio = np.zeros(n) if priority is None else priority
    order = np.lexsort((-prio, cells))
    sorted_cells = cells[order]
    first = np.searchsorted(sorted_cells, sorted_cells, side="left")
    rank = np.arange(n) - first
    chosen = order[np.lexsort((sorted_cells, rank))][:limit]
    return np.sort(chosen)


def _positions(haystack: np.ndarray, needles: np.ndarray) -> np.ndarray:
    """Index of each needle in haystack (unique ids), -1 where absent."""
    if len(haystack) == 0:
        return np.full(len(needles), -1, np.int64)
    order = np.argsort(haystack)
    pos = np.clip(np.searchsorted(haystack[order], needles), 0, len(haystack) - 1)
    return np.where(haystack[order][pos] == needles, order[pos], -1)


class Tracker:
    """Frame-to-frame tracking against the map snapshot; keeps the set of tracked map points."""

    def __init__(self, camera: CameraModel, params: TrackerParams, seed: int) -> None:
        self.camera = camera
        self.colmap_camera = camera.pycolmap_camera()
        self.params = params
        self.seed = seed
        self.ids = np.zeros(0, np.int64)
        self.uv = np.zeros((0, 2))
        self.age = np.zeros(0, np.int64)
        self.prev_image: np.ndarray | None = None
        self.frame_count = 0
        self.frames_since_visual = 0
        self._plane_cache: dict[tuple[int, int], tuple[np.ndarray, float] | None] = {}

    def reset(self, image: np.ndarray, ids: np.ndarray, uv: np.ndarray) -> None:
        """Start tracking these map points, observed at uv in image."""
        self.ids = np.asarray(ids, np.int64).copy()
        self.uv = np.asarray(uv, float).copy()
        self.age = np.zeros(len(ids), np.int64)
        self.prev_image = image

    def clear(self) -> None:
        self.reset(None, np.zeros(0, np.int64), np.zeros((0, 2)))

    @property
    def num_tracked(self) -> int:
        return len(self.ids)

    def track(self, image: np.ndarray, predicted: Pose, snapshot: MapSnapshot,
              hold_rotation: bool = False) -> TrackResult:
        """Track one frame from the predicted pose; updates the tracked set.

        With hold_rotation the reported pose keeps the predicted (inertial) rotation and only its
        translation is refined; the freely refined rotation is reported as `visual_R` on every few frames.
        """
        self.frame_count += 1
        p = self.params
        uv_cur, xyz, ids, age = self._follow(image, predicted, snapshot)
        pose, inliers, used_ransac = self._estimate(predicted, uv_cur, xyz, hold_rotation)
        candidates = len(ids)
        if pose is None:
            self.reset(image, np.zeros(0, np.int64), np.zeros((0, 2)))
            return TrackResult(None, 0, candidates, used_ransac, None)
        ids, uv_cur, age = ids[inliers], uv_cur[inliers], age[inliers]
        anchor = None
        due = self.frame_count % p.acquire_every_frames == 0 or len(ids) < p.max_points * 0.6
        if due and snapshot.num_keyframes:
            anchor_kf = self.nearest_keyframe(snapshot, pose, ids)
            if anchor_kf is not None:
                anchor = anchor_kf.id
                ids, uv_cur, age, added = self._acquire(image, pose, snapshot, anchor_kf, ids, uv_cur, age)
                candidates += added
        rows = snapshot.rows(ids)
        xyz = snapshot.points_xyz[rows]
        if hold_rotation:
            # The inertial rotation stays. Vision's own rotation (for the attitude filter's slow pull) comes
            # from RANSAC, or is refined every few frames: on a frame without acquisition, or on any frame
            # once overdue (acquisition runs on every frame while few points are tracked).
            visual = pose if used_ransac else None
            self.frames_since_visual += 1
            every = p.visual_rotation_every_frames
            due_visual = self.frames_since_visual >= (every if anchor is None else 2 * every)
            if visual is None and due_visual and len(ids) >= 6:
                visual = refine_pose(self.colmap_camera, pose, uv_cur, xyz)
            if visual is not None:
                self.frames_since_visual = 0
            final = refine_translation(self.camera, Pose.from_center(predicted.R, pose.center), uv_cur, xyz)
        else:
            visual = refine_pose(self.colmap_camera, pose, uv_cur, xyz) if len(ids) >= 6 else None
            visual = final = visual or pose
        if final is None:
            self.reset(image, np.zeros(0, np.int64), np.zeros((0, 2)))
            return TrackResult(None, 0, candidates, used_ransac, anchor)
        keep = reprojection_errors(self.camera, final, xyz, uv_cur) < self.params.inlier_px
        if keep.sum() < 6:
            self.reset(image, np.zeros(0, np.int64), np.zeros((0, 2)))
            return TrackResult(None, int(keep.sum()), candidates, used_ransac, anchor)
        ids, uv_cur, age = ids[keep], uv_cur[keep], age[keep]
        keep = spread_selection(uv_cur, self.camera, self.params.grid, self.params.max_points, priority=age)
        self.ids, self.uv, self.age = ids[keep], uv_cur[keep], age[keep] + 1
        self.prev_image = image
        return TrackResult(final, len(self.ids), max(candidates, len(self.ids)), used_ransac, anchor,
                           None if visual is None else visual.R)

    def _follow(self, image: np.ndarray, predicted: Pose, snapshot: MapSnapshot):
        """KLT of the tracked points from the previous frame, started at their predicted projections."""
        rows = snapshot.rows(self.ids)
        known = rows >= 0
        ids, uv_prev, age, rows = self.ids[known], self.uv[known], self.age[known], rows[known]
        if len(ids) == 0 or self.prev_image is None:
            return np.zeros((0, 2)), np.zeros((0, 3)), ids, age
        xyz = snapshot.points_xyz[rows]
        proj, front = self.camera.project(predicted.apply(xyz))
        guess = np.where((front & self.camera.inside(proj, -30.0))[:, None], proj, uv_prev)
        uv_cur, ok = klt.track(self.prev_image, image, uv_prev, guess, self.params.klt)
        return uv_cur[ok], xyz[ok], ids[ok], age[ok]

    def _estimate(self, predicted: Pose, uv: np.ndarray, xyz: np.ndarray, hold_rotation: bool
                  ) -> tuple[Pose | None, np.ndarray, bool]:
        """Robust refinement from the prediction (translation only when the rotation is held); RANSAC
        when too many correspondences disagree."""
        thr = self.params.inlier_px
        pose = None
        if len(uv) >= 6:
            pose = (refine_translation(self.camera, predicted, uv, xyz) if hold_rotation
                    else refine_pose(self.colmap_camera, predicted, uv, xyz))
        if pose is not None:
            inliers = reprojection_errors(self.camera, pose, xyz, uv) < thr
            if inliers.sum() >= 15 and inliers.mean() >= 0.6:
                return pose, inliers, False
        found = absolute_pose_ransac(self.colmap_camera, uv, xyz, self.seed + self.frame_count, thr)
        if found is None:
            return None, np.zeros(len(uv), bool), True
        pose, _ = found
        inliers = reprojection_errors(self.camera, pose, xyz, uv) < thr
        if inliers.sum() < 6:
            return None, inliers, True
        return pose, inliers, True

    def nearest_keyframe(self, snapshot: MapSnapshot, pose: Pose, tracked_ids: np.ndarray) -> Keyframe | None:
        """The keyframe whose viewpoint is closest to the current one (position over depth, rotation),
        among the nearest few by position: the cost does not grow with the map."""
        rows = snapshot.rows(tracked_ids)
        rows = rows[rows >= 0]
        depth = float(np.median(pose.apply(snapshot.points_xyz[rows])[:, 2])) if len(rows) else 1.0
        depth = max(depth, 1e-3)
        best, best_score = None, np.inf
        for kf in snapshot.nearest_keyframes(pose.center, 8):
            offset = np.linalg.norm(kf.center - pose.center) / depth
            score = offset + 2.0 * rotation_angle(kf.pose.R @ pose.R.T)
            if score < best_score:
                best, best_score = kf, score
        return best

    def plane(self, kf: Keyframe, snapshot: MapSnapshot) -> tuple[np.ndarray, float] | None:
        """The keyframe's dominant plane, cached per map version."""
        key = (kf.id, snapshot.version)
        if key not in self._plane_cache:
            if len(self._plane_cache) > 64:
                self._plane_cache.clear()
            self._plane_cache[key] = keyframe_plane(kf, snapshot)
        return self._plane_cache[key]

    def _acquire(self, image: np.ndarray, pose: Pose, snapshot: MapSnapshot, kf: Keyframe, ids: np.ndarray,
                 uv: np.ndarray, age: np.ndarray):
        """Find the keyframe's map points in the image (new ones, and old tracks to re-anchor)."""
        p = self.params
        plane = self.plane(kf, snapshot)
        if plane is None:
            return ids, uv, age, 0
        has_point = kf.point_ids >= 0
        kf_ids = kf.point_ids[has_point]
        kf_uv = kf.uv[has_point]
        rows = snapshot.rows(kf_ids)
        valid = rows >= 0
        kf_ids, kf_uv, rows = kf_ids[valid], kf_uv[valid], rows[valid]
        xyz = snapshot.points_xyz[rows]
        proj, front = self.camera.project(pose.apply(xyz))
        visible = front & self.camera.inside(proj, p.margin_px)
        tracked_at = _positions(ids, kf_ids)
        is_tracked = tracked_at >= 0
        old = is_tracked & (age[np.maximum(tracked_at, 0)] >= p.reanchor_age_frames)
        new = visible & ~is_tracked
        reanchor = visible & old
        room = max(0, p.max_points - len(ids))
        new_idx = np.flatnonzero(new)
        if len(new_idx) > min(room + 20, p.max_acquire):
            occupied = np.bincount(grid_cells(uv, self.camera, p.grid), minlength=p.grid[0] * p.grid[1])
            sparse_first = occupied[grid_cells(proj[new_idx], self.camera, p.grid)]
            new_idx = new_idx[np.argsort(sparse_first, kind="stable")[:min(room + 20, p.max_acquire)]]
        chosen = np.concatenate((new_idx, np.flatnonzero(reanchor)[:p.max_acquire]))
        if len(chosen) == 0:
            return ids, uv, age, 0
        found_uv, ok = search_in_keyframe(self.camera, image, pose, kf, plane, kf_uv[chosen], proj[chosen],
                                          p.acquire_klt)
        err = reprojection_errors(self.camera, pose, xyz[chosen], found_uv)
        ok &= err < p.inlier_px
        n_new = len(new_idx)
        got_new = ok[:n_new]
        got_old = ok[n_new:]
        uv, age = uv.copy(), age.copy()
        slots = tracked_at[chosen[n_new:][got_old]]
        uv[slots] = found_uv[n_new:][got_old]
        age[slots] = 0
        ids = np.concatenate((ids, kf_ids[new_idx[got_new]]))
        uv = np.vstack((uv, found_uv[:n_new][got_new]))
        age = np.concatenate((age, np.zeros(int(got_new.sum()), np.int64)))
        return ids, uv, age, int(got_new.sum())
