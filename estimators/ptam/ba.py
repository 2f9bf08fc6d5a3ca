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
from estimators.ptam.mapdata import Map
from estimators.ptam.triangulation import reprojection_errors


@dataclass(frozen=True)
class BaOptions:
    """Solver settings (see the module docstring) and the outlier threshold applied afterwards."""

    max_iterations: int = 15
    function_tolerance: float = 1e-6
    loss_scale_px: float = 1.0
    outlier_px: float = 3.0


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
    opt.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    opt.ceres.loss_function_scale = options.loss_scale_px
    solver = opt.ceres.solver_options
    solver.num_threads = 1
    solver.max_num_iterations = options.max_iterations
    solver.function_tolerance = options.function_tolerance
    return opt


def build_reconstruction(the_map: Map, camera: CameraModel, keyframe_ids: Iterable[int],
                         point_ids: Iterable[int]) -> pycolmap.Reconstruction:
    """A Reconstruction of the given keyframes (image id = keyframe id) and points (same ids).

    Each image gets only the keypoints observing the chosen points, in keypoint order.
    """
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(camera.pycolmap_camera(1))
    kf_ids = sorted(set(keyframe_ids))
    chosen = set(point_ids)
    slots: dict[int, dict[int, int]] = {}
    for kf_id in kf_ids:
        kf = the_map.keyframes[kf_id]
        idx = np.flatnonzero(np.isin(kf.point_ids, list(chosen))) if chosen else np.zeros(0, int)
        image = pycolmap.Image(name=f"kf{kf_id:06d}.png", keypoints=to_colmap(kf.uv[idx]).reshape(-1, 2),
                               camera_id=1, image_id=kf_id)
        rec.add_image_with_trivial_frame(image, to_rigid(kf.pose))
        slots[kf_id] = {int(k): j for j, k in enumerate(idx)}
    for pid in sorted(chosen):
        point = the_map.points[pid]
        elements = [pycolmap.TrackElement(kf_id, slots[kf_id][idx]) for kf_id, idx in point.observations.items()
                    if kf_id in slots and idx in slots[kf_id]]
        if len(elements) >= 2:
            rec.add_point3D_with_id(pid, point.xyz, pycolmap.Track(elements))
    return rec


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


def adjust(the_map: Map, camera: CameraModel, variable_kfs: Iterable[int], fixed_kfs: Iterable[int],
           options: BaOptions) -> BaReport:
    """Bundle-adjust the points seen by `variable_kfs`, with `fixed_kfs` held constant; write back.

    Keyframes that observe those points but are in neither set also enter as constant residuals
    (local BA); passing every keyframe makes it a global BA.
    """
    variable = sorted(set(variable_kfs))
    fixed = sorted(set(fixed_kfs) - set(variable))
    point_ids = {int(p) for kf_id in variable for p in the_map.keyframes[kf_id].point_ids if p >= 0}
    observers = {kf_id for pid in point_ids for kf_id in the_map.points[pid].observations}
    others = sorted(observers - set(variable) - set(fixed))
    rec = build_reconstruction(the_map, camera, variable + fixed + others, point_ids)
    observations = int(sum(p.track.length() for p in rec.points3D.values()))
    if rec.num_points3D() == 0:
        return BaReport(len(variable), 0, 0, 0, 0, 0, False)
    iterations = _solve(rec, variable, fixed + others, options)
    usable = iterations >= 0
    if usable:
        for kf_id in variable:
            the_map.set_keyframe_pose(kf_id, from_rigid(rec.images[kf_id].cam_from_world()))
        for pid, point in rec.points3D.items():
            the_map.points[pid].xyz = np.array(point.xyz, float)
    removed_obs, removed_points = cull_observations(the_map, camera, point_ids, options.outlier_px)
    return BaReport(len(variable), rec.num_points3D(), observations, max(iterations, 0), removed_obs,
                    removed_points, usable)


def cull_observations(the_map: Map, camera: CameraModel, point_ids: Iterable[int], max_error_px: float
                      ) -> tuple[int, int]:
    """Drop observations reprojecting worse than max_error_px; drop points left with < 2 observations."""
    chosen = {p for p in point_ids if p in the_map.points}
    by_kf: dict[int, list[tuple[int, int]]] = {}
    for pid in chosen:
        for kf_id, idx in the_map.points[pid].observations.items():
            by_kf.setdefault(kf_id, []).append((pid, idx))
    removed_obs = 0
    for kf_id, items in by_kf.items():
        kf = the_map.keyframes[kf_id]
        pids = np.array([p for p, _ in items])
        idx = np.array([i for _, i in items])
        xyz = np.array([the_map.points[p].xyz for p in pids])
        bad = reprojection_errors(camera, kf.pose, xyz, kf.uv[idx]) > max_error_px
        for pid in pids[bad]:
            the_map.remove_observation(int(pid), kf_id)
        removed_obs += int(bad.sum())
    removed_points = 0
    for pid in chosen:
        if len(the_map.points[pid].observations) < 2:
            the_map.remove_point(pid)
            removed_points += 1
    return removed_obs, removed_points
