"""Local and global bundle adjustment of the map with pycolmap (Ceres), solver tuned for speed.

COLMAP's defaults (function_tolerance 0, 100 iterations) spend most of their time on negligible
gains; a capped iteration count and ftol 1e-6 give the same accuracy about five times faster.
Local BA adds only the window's keyframes as images and their points as variable points; the
other keyframes observing those points enter as constant-pose residuals.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np
import pycolmap

from estimators.ptam.camera import CameraModel, to_colmap
from estimators.ptam.colmap import from_rigid, to_rigid
from estimators.ptam.frames import Pose
from estimators.ptam.mapdata import Map
from estimators.ptam.triangulation import reprojection_errors


@dataclass(frozen=True)
class BaOptions:
    """Solver settings (see the module docstring) and the outlier threshold applied afterwards."""

    max_iterations: int = 15
    function_tolerance: float = 1e-6
    loss_scale_px: float = 1.0
    outlier_px: float = 3.0
    constant_rotations: bool = False  # keyframe rotations held (they come from the inertial attitude)


@dataclass(frozen=True)
class BaReport:
    """What one adjustment did."""

    keyframes: int
    points: int
    observations: int
    iterations: int
    removed_observations: int
    removed_points: int
    usable: bool


def _solver_options(options: BaOptions) -> pycolmap.BundleAdjustmentOptions:
    opt = pycolmap.BundleAdjustmentOptions()
    opt.refine_focal_length = False
    opt.refine_principal_point = False
    opt.refine_extra_params = False
    opt.print_summary = False
    opt.constant_rig_from_world_rotation = options.constant_rotations
    opt.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    opt.ceres.loss_function_scale = options.loss_scale_px
    solver = opt.ceres.solver_options
    solver.num_threads = 1
    solver.max_num_iterations = options.max_iterations
    solver.function_tolerance = options.function_tolerance
    return opt


@dataclass(frozen=True)
class BaProblem:
    """One adjustment as plain arrays (picklable, so a solver process can take it).

    Images are keyframes (image id = keyframe id) with the keypoints in play; each observation
    (track element) names a point row, an image id and a keypoint slot of that image.
    """

    camera: CameraModel
    image_ids: np.ndarray  # (K,)
    R: np.ndarray  # (K, 3, 3) cam_from_world rotations
    t: np.ndarray  # (K, 3)
    keypoints: tuple[np.ndarray, ...]  # (M_k, 2) OpenCV pixels per image
    point_ids: np.ndarray  # (P,)
    xyz: np.ndarray  # (P, 3)
    track_point: np.ndarray  # (E,) row into point_ids
    track_image: np.ndarray  # (E,) image id
    track_slot: np.ndarray  # (E,) keypoint slot in that image
    variable_ids: np.ndarray  # images whose poses are refined; the others are constant
    options: BaOptions


@dataclass(frozen=True)
class BaSolution:
    """What the solver changed: refined poses of the variable images and the points."""

    usable: bool
    iterations: int
    image_ids: np.ndarray
    R: np.ndarray
    t: np.ndarray
    point_ids: np.ndarray
    xyz: np.ndarray
    observations: int


def pack_problem(the_map: Map, camera: CameraModel, keyframe_ids: Iterable[int], point_ids: Iterable[int],
                 variable_ids: Iterable[int], options: BaOptions, all_keypoints: bool = False) -> BaProblem:
    """The adjustment of the given points over the given keyframes (each image gets the keypoints observing
    those points, or with `all_keypoints` every keypoint, so slots equal keypoint indices).

    Observations are read from each keyframe's keypoint-to-point array (one vectorised pass per keyframe).
    """
    kf_ids = sorted(set(keyframe_ids))
    chosen = np.array(sorted(set(point_ids)), np.int64)
    keypoints, rows, images, slots_used = [], [], [], []
    for kf_id in kf_ids:
        kf = the_map.keyframes[kf_id]
        row = _rows_in(chosen, kf.point_ids)
        observed = np.flatnonzero(row >= 0)
        if all_keypoints:
            keypoints.append(np.asarray(kf.uv, float).reshape(-1, 2))
            slots = observed
        else:
            keypoints.append(np.asarray(kf.uv[observed], float).reshape(-1, 2))
            slots = np.arange(len(observed))
        rows.append(row[observed])
        images.append(np.full(len(observed), kf_id, np.int64))
        slots_used.append(slots)
    poses = [the_map.keyframes[k].pose for k in kf_ids]
    empty = np.zeros(0, np.int64)
    return BaProblem(camera, np.array(kf_ids, np.int64), np.array([p.R for p in poses]).reshape(-1, 3, 3),
                     np.array([p.t for p in poses]).reshape(-1, 3), tuple(keypoints), chosen,
                     np.array([the_map.points[int(p)].xyz for p in chosen]).reshape(-1, 3),
                     np.concatenate(rows or [empty]).astype(np.int64), np.concatenate(images or [empty]),
                     np.concatenate(slots_used or [empty]).astype(np.int64),
                     np.array(sorted(set(variable_ids)), np.int64), options)


def _rows_in(sorted_ids: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Row of each id in the sorted id array, -1 where absent (NO_POINT included)."""
    if len(sorted_ids) == 0 or len(ids) == 0:
        return np.full(len(ids), -1, np.int64)
    pos = np.clip(np.searchsorted(sorted_ids, ids), 0, len(sorted_ids) - 1)
    return np.where(sorted_ids[pos] == ids, pos, -1)


def reconstruction_from(problem: BaProblem, min_track: int = 2) -> pycolmap.Reconstruction:
    """The pycolmap Reconstruction of a problem (points with fewer than min_track observations left out)."""
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(problem.camera.pycolmap_camera(1))
    for image_id, R, t, uv in zip(problem.image_ids, problem.R, problem.t, problem.keypoints):
        image = pycolmap.Image(name=f"kf{int(image_id):06d}.png", keypoints=to_colmap(uv).reshape(-1, 2),
                               camera_id=1, image_id=int(image_id))
        rec.add_image_with_trivial_frame(image, to_rigid(Pose(R, t)))
    order = np.argsort(problem.track_point, kind="stable")
    starts = np.searchsorted(problem.track_point[order], np.arange(len(problem.point_ids) + 1)).tolist()
    images, slots = problem.track_image[order].tolist(), problem.track_slot[order].tolist()
    xyz = problem.xyz.tolist()
    # Plain lists and attribute assignment: building pycolmap objects dominates this loop.
    for row, pid in enumerate(problem.point_ids.tolist()):
        first, last = starts[row], starts[row + 1]
        if last - first < min_track:
            continue
        track = pycolmap.Track()
        for e in range(first, last):
            track.add_element(images[e], slots[e])
        point = pycolmap.Point3D()
        point.xyz = xyz[row]
        point.track = track
        rec.add_point3D_with_id(pid, point)
    return rec


def solve_problem(problem: BaProblem) -> BaSolution:
    """Build and solve with Ceres (in this process or a solver process)."""
    rec = reconstruction_from(problem)
    variable = [int(i) for i in problem.variable_ids]
    constant = [int(i) for i in problem.image_ids if int(i) not in set(variable)]
    per_point = np.bincount(problem.track_point, minlength=len(problem.point_ids))
    observations = int(per_point[per_point >= 2].sum())
    empty = np.zeros(0, np.int64)
    if rec.num_points3D() == 0:
        return BaSolution(False, 0, empty, np.zeros((0, 3, 3)), np.zeros((0, 3)), empty, np.zeros((0, 3)), 0)
    iterations = _solve(rec, variable, constant, problem.options)
    poses = [from_rigid(rec.images[i].cam_from_world()) for i in variable]
    points = rec.points3D
    ids = np.array(sorted(points), np.int64)
    return BaSolution(iterations >= 0, max(iterations, 0), np.array(variable, np.int64),
                      np.array([p.R for p in poses]).reshape(-1, 3, 3), np.array([p.t for p in poses]).reshape(-1, 3),
                      ids, np.array([points[i].xyz for i in ids.tolist()]).reshape(-1, 3), observations)


def build_reconstruction(the_map: Map, camera: CameraModel, keyframe_ids: Iterable[int],
                         point_ids: Iterable[int], all_keypoints: bool = False) -> pycolmap.Reconstruction:
    """A Reconstruction of the given keyframes and points (image id = keyframe id, point id = map point id)."""
    problem = pack_problem(the_map, camera, keyframe_ids, point_ids, (), BaOptions(), all_keypoints)
    return reconstruction_from(problem, min_track=1 if all_keypoints else 2)


def _solve(rec: pycolmap.Reconstruction, variable_kfs: list[int], constant_kfs: list[int],
           options: BaOptions) -> int:
    """Run Ceres; the number of iterations, or -1 when the solution is unusable."""
    config = pycolmap.BundleAdjustmentConfig()
    for kf_id in variable_kfs + constant_kfs:
        config.add_image(kf_id)
    for kf_id in constant_kfs:
        config.set_constant_rig_from_world_pose(rec.images[kf_id].frame_id)
    config.set_constant_cam_intrinsics(1)
    adjuster = pycolmap.create_default_bundle_adjuster(_solver_options(options), config, rec)
    summary = adjuster.solve()
    if not summary.is_solution_usable():
        return -1
    ceres = getattr(summary, "ceres_summary", None)
    if ceres is None:
        return 0
    return int(ceres.num_successful_steps + ceres.num_unsuccessful_steps)


class Solver:
    """Runs solve_problem here (deterministic mode, tools)."""

    def solve(self, problem: BaProblem) -> BaSolution:
        return solve_problem(problem)

    def close(self) -> None:
        """Nothing to stop."""


def adjust(the_map: Map, camera: CameraModel, variable_kfs: Iterable[int], fixed_kfs: Iterable[int],
           options: BaOptions, points_of: Iterable[int] | None = None, solver: Solver | None = None) -> BaReport:
    """Bundle-adjust the points seen by `variable_kfs` (or `points_of`), `fixed_kfs` constant; write back.

    Keyframes that observe those points but are in neither set also enter as constant residuals
    (local BA); passing every keyframe makes it a global BA.
    """
    variable = sorted(set(variable_kfs))
    fixed = sorted(set(fixed_kfs) - set(variable))
    owners = variable if points_of is None else sorted(set(points_of))
    owned = np.concatenate([the_map.keyframes[kf_id].point_ids for kf_id in owners] or [np.zeros(0, np.int64)])
    point_ids = set(owned[owned >= 0].tolist())
    observers = {kf_id for pid in point_ids for kf_id in the_map.points[pid].observations}
    others = sorted(observers - set(variable) - set(fixed))
    problem = pack_problem(the_map, camera, variable + fixed + others, point_ids, variable, options)
    solution = (solver or Solver()).solve(problem)
    if solution.usable:
        for kf_id, R, t in zip(solution.image_ids, solution.R, solution.t):
            the_map.set_keyframe_pose(int(kf_id), Pose(R, t))
        for pid, xyz in zip(solution.point_ids, solution.xyz):
            the_map.points[int(pid)].xyz = np.array(xyz, float)
    removed_obs, removed_points = cull_observations(the_map, camera, point_ids, options.outlier_px)
    return BaReport(len(variable), len(solution.point_ids), solution.observations, solution.iterations,
                    removed_obs, removed_points, solution.usable)


def cull_observations(the_map: Map, camera: CameraModel, point_ids: Iterable[int], max_error_px: float
                      ) -> tuple[int, int]:
    """Drop observations reprojecting worse than max_error_px; drop points left with < 2 observations."""
    chosen = np.array(sorted({p for p in point_ids if p in the_map.points}), np.int64)
    if len(chosen) == 0:
        return 0, 0
    observers = sorted({kf_id for pid in chosen.tolist() for kf_id in the_map.points[pid].observations})
    xyz_of = np.array([the_map.points[pid].xyz for pid in chosen.tolist()]).reshape(-1, 3)
    removed_obs = 0
    for kf_id in observers:
        kf = the_map.keyframes[kf_id]
        row = _rows_in(chosen, kf.point_ids)
        observed = np.flatnonzero(row >= 0)
        bad = reprojection_errors(camera, kf.pose, xyz_of[row[observed]], kf.uv[observed]) > max_error_px
        for pid in chosen[row[observed[bad]]].tolist():
            the_map.remove_observation(pid, kf_id)
        removed_obs += int(bad.sum())
    removed_points = 0
    for pid in chosen.tolist():
        if len(the_map.points[pid].observations) < 2:
            the_map.remove_point(pid)
            removed_points += 1
    return removed_obs, removed_points
