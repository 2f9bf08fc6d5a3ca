"""Map acquire: two views, pycolmap's two-view geometry, triangulation and a first bundle adjustment.

Corners are tracked by KLT from a reference frame until the baseline is long enough. The ground
is planar, so pycolmap selects the homography model and decomposes it (OpenCV's essential
matrix path fails on planes). With the strapdown INS (IMU since rest at a known height) the
two-view result must agree with the INS (rotation, direction of travel); the keyframes then take
the INS poses, which over this short, mostly forward baseline are better conditioned than the
visual ones (gyro rotation, metric baseline), and the first bundle adjustment refines the points.
The ground must come out at the height the vehicle started from, and it sets the map's scale: over
this baseline the triangulated depths carry errors of up to ~13 % that the baseline does not show,
while the camera's height above the start ground is known to millimetres (see `_ground_scale`). Attempts are bounded; each
failure restarts from the current frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estimators.ptam import klt
from estimators.ptam.ba import BaOptions, adjust
from estimators.ptam.camera import CameraModel
from estimators.ptam.colmap import two_view
from estimators.ptam.features import detect_corners
from estimators.ptam.frames import MapAlignment, Pose
from estimators.ptam.mapdata import NO_POINT, Keyframe, Map
from estimators.ptam.warp import PlaneWarp
from estimators.ptam.triangulation import TriangulationChecks, triangulate
from hal.frames import rotation_angle

E_Z = np.array([0.0, 0.0, 1.0])
MIN_TRIANGULATED_SHARE = 0.5  # of the two-view inliers, between the INS poses, or the direction is re-estimated


@dataclass(frozen=True)
class BootstrapParams:
    """Corner tracking, when to try two-view geometry, and the sanity checks of the result."""

    max_corners: int = 400
    min_corners: int = 60
    min_distance_px: float = 12.0
    min_eigen: float = 0.0003
    min_tracks: int = 50
    min_baseline_ratio: float = 0.3  # INS baseline over camera height before trying
    min_median_flow_px: float = 40.0  # without INS: median corner displacement before trying
    max_attempts: int = 10
    min_points: int = 40
    max_rotation_disagreement_deg: float = 3.0
    max_direction_disagreement_deg: float = 20.0
    ground_tolerance: float = 0.3  # |median ground height| within this share of the camera height
    parallax_deg: float = 1.0
    plane_tolerance: float = 0.1  # a point within this share of the ground distance lies on the ground plane
    min_on_plane: float = 0.5  # share of points on the plane before the ground may set the scale


@dataclass(frozen=True)
class CameraInI:
    """A camera pose in I from the INS: rotation R_IC and centre p_C (metres, z down)."""

    R_IC: np.ndarray
    p_C: np.ndarray

    def cam_from_world(self) -> Pose:
        return Pose.from_center(self.R_IC.T, self.p_C)


@dataclass(frozen=True)
class BootstrapResult:
    """The first map (two keyframes, metric when the INS was used) and the tracks into its last frame."""

    the_map: Map
    point_ids: np.ndarray
    uv_last: np.ndarray
    metric: bool
    alignment: MapAlignment = field(default_factory=MapAlignment.identity)  # the map in I (scale from the ground)


class Bootstrapper:
    """Tracks corners from a reference frame and tries two-view initialisation when the baseline allows."""

    def __init__(self, camera: CameraModel, params: BootstrapParams, seed: int,
                 ground_check: bool = True, known_height_m: float = 0.0) -> None:
        """ground_check: the camera looks at the ground z_I = 0 the vehicle started from (downward camera);
        it enables the ground-plane KLT prediction, the height-relative baseline and the ground test."""
        self.camera = camera
        self.params = params
        self.seed = seed
        self.ground_check = ground_check
        self.known_height_m = known_height_m
        self.attempts = 0
        self.last_failure = ""
        self._ref: tuple[np.ndarray, float, CameraInI | None] | None = None
        self._uv_ref = np.zeros((0, 2))
        self._uv = np.zeros((0, 2))
        self._prev: tuple[np.ndarray, CameraInI | None] | None = None
        self._ba = BaOptions(max_iterations=30)

    @property
    def exhausted(self) -> bool:
        return self.attempts >= self.params.max_attempts

    def reset(self) -> None:
        """Forget the reference frame and allow a fresh set of attempts."""
        self.attempts = 0
        self._ref = None
        self._prev = None

    def feed(self, image: np.ndarray, t_s: float, ins: CameraInI | None) -> BootstrapResult | None:
        """One frame; returns the first map when an attempt succeeds."""
        if self.exhausted:
            return None
        if self._ref is None:
            self._start(image, t_s, ins)
            return None
        prev_image, prev_ins = self._prev
        guess = self._predict(prev_ins, ins)
        opts = klt.KltOptions(window_px=21, levels=3, iterations=30, max_error=40.0, backward_tol_px=1.0)
        uv, ok = klt.track(prev_image, image, self._uv, guess, opts)
        self._uv_ref, self._uv = self._uv_ref[ok], uv[ok]
        self._prev = (image, ins)
        if len(self._uv) < self.params.min_tracks:
            self.last_failure = f"only {len(self._uv)} corners survived tracking"
            self._start(image, t_s, ins)
            return None
        if not self._baseline_ready(ins):
            return None
        self.attempts += 1
        result = self._attempt(image, t_s, ins)
        if result is None:
            self._start(image, t_s, ins)
        return result

    def _start(self, image: np.ndarray, t_s: float, ins: CameraInI | None) -> None:
        p = self.params
        corners = detect_corners(image, p.max_corners, p.min_distance_px, p.min_eigen)
        if len(corners) < p.min_corners:
            self._ref = None
            self.last_failure = f"only {len(corners)} corners in view"
            return
        self._ref = (image, t_s, ins)
        self._uv_ref = corners
        self._uv = corners.copy()
        self._prev = (image, ins)

    def _predict(self, prev: CameraInI | None, cur: CameraInI | None) -> np.ndarray | None:
        """KLT start: the ground-plane homography of the INS motion (z_I = 0 below the camera)."""
        if not self.ground_check or prev is None or cur is None or prev.p_C[2] >= -1e-3:
            return None
        cur_from_prev = cur.cam_from_world().compose(prev.cam_from_world().inverse())
        return PlaneWarp(self.camera, cur_from_prev, prev.R_IC.T @ E_Z, -float(prev.p_C[2])).transfer(self._uv)

    def _baseline_ready(self, ins: CameraInI | None) -> bool:
        ref_ins = self._ref[2]
        if self.ground_check and ins is not None and ref_ins is not None:
            height = max(-float(ins.p_C[2]), 0.05)
            return float(np.linalg.norm(ins.p_C - ref_ins.p_C)) >= self.params.min_baseline_ratio * height
        flow = np.linalg.norm(self._uv - self._uv_ref, axis=1)
        return float(np.median(flow)) >= self.params.min_median_flow_px

    def _attempt(self, image: np.ndarray, t_s: float, ins: CameraInI | None) -> BootstrapResult | None:
        p = self.params
        ref_image, ref_t, ref_ins = self._ref
        geometry = two_view(self.camera, self._uv_ref, self._uv, self.seed + self.attempts)
        if geometry is None or len(geometry.inliers) < p.min_points:
            self.last_failure = "no two-view geometry"
            return None
        rel = geometry.cam2_from_cam1
        use_ins = ins is not None and ref_ins is not None
        if use_ins:
            pose1 = ref_ins.cam_from_world()
            ins_rel = ins.cam_from_world().compose(pose1.inverse())
            if math.degrees(rotation_angle(rel.R @ ins_rel.R.T)) > p.max_rotation_disagreement_deg:
                self.last_failure = "two-view rotation disagrees with the gyro"
                return None
            direction = ins_rel.t / max(np.linalg.norm(ins_rel.t), 1e-9)
            angle = math.degrees(math.acos(max(-1.0, min(1.0, float(direction @ rel.t)))))
            if angle > p.max_direction_disagreement_deg:
                self.last_failure = "two-view translation disagrees with the INS"
                return None
            pose2 = ins.cam_from_world()
            baseline = float(np.linalg.norm(ins.p_C - ref_ins.p_C))
        else:
            pose1 = Pose.identity()
            ratio = geometry.baseline_over_plane_distance
            baseline = ratio * self.known_height_m if (self.known_height_m > 0 and ratio) else 1.0
            pose2 = Pose(rel.R, rel.t * baseline).compose(pose1)
        idx = geometry.inliers
        pose2, xyz, ok, ins_poses = self._triangulate(pose1, pose2, idx, (ins_rel, baseline) if use_ins else None)
        if ok.sum() < p.min_points:
            self.last_failure = f"only {int(ok.sum())} points triangulated"
            return None
        idx, xyz = idx[ok], xyz[ok]
        the_map = Map()
        n = len(idx)
        kf1 = Keyframe(1, ref_t, ref_image, pose1, self._uv_ref[idx].copy(), np.full(n, NO_POINT))
        kf2 = Keyframe(2, t_s, image, pose2, self._uv[idx].copy(), np.full(n, NO_POINT))
        the_map.add_keyframe(kf1)
        the_map.add_keyframe(kf2)
        for j in range(n):
            the_map.add_point(xyz[j], {1: j, 2: j})
        if ins_poses:
            adjust(the_map, self.camera, [], [1, 2], self._ba, points_of=[1, 2])
        else:
            adjust(the_map, self.camera, [2], [1], self._ba)
            _restore_baseline(the_map, baseline)
        if len(the_map.points) < p.min_points:
            self.last_failure = f"only {len(the_map.points)} points after bundle adjustment"
            return None
        alignment = MapAlignment.identity()
        if use_ins and self.ground_check:
            if not self._ground_ok(the_map, ref_ins):
                return None
            alignment = self._ground_scale(the_map, ins)
        kf2 = the_map.keyframes[2]
        has = kf2.point_ids >= 0
        return BootstrapResult(the_map, kf2.point_ids[has].copy(), kf2.uv[has].copy(), metric=use_ins or
                               (self.known_height_m > 0 and geometry.baseline_over_plane_distance is not None),
                               alignment=alignment)

    def _triangulate(self, pose1: Pose, pose2: Pose, idx: np.ndarray, ins: tuple[Pose, float] | None
                     ) -> tuple[Pose, np.ndarray, np.ndarray, bool]:
        """(pose2, points, ok, whether pose2 is the INS's) of the inliers `idx` between the two poses. With the
        INS (its relative pose kf1 -> kf2 and baseline), too few points (or under half the inliers: case 1116
        bootstrapped on 54 of 367 and never tracked well): the INS position drifts over a long blind hover
        (fault case 1239: a baseline 7 deg off vision's after 6 s, 0 points within 2 px), its rotation does not,
        so pose2 takes the direction of travel the correspondences give under the gyro's rotation, at the INS
        baseline, when that triangulates more."""
        checks = TriangulationChecks(min_parallax_deg=self.params.parallax_deg, max_reprojection_px=2.0)
        uv1, uv2 = self._uv_ref[idx], self._uv[idx]
        xyz, ok = triangulate(self.camera, pose1, pose2, uv1, uv2, checks)
        if ins is None or ok.sum() >= max(self.params.min_points, MIN_TRIANGULATED_SHARE * len(idx)):
            return pose2, xyz, ok, ins is not None
        ins_rel, baseline = ins
        direction = _direction_given_rotation(self.camera, ins_rel.R, uv1, uv2, ins_rel.t)
        visual2 = Pose(ins_rel.R, direction * baseline).compose(pose1)
        xyz_v, ok_v = triangulate(self.camera, pose1, visual2, uv1, uv2, checks)
        if ok_v.sum() > ok.sum():
            return visual2, xyz_v, ok_v, False
        return pose2, xyz, ok, True

    def _ground_ok(self, the_map: Map, ref_ins: CameraInI) -> bool:
        """The points must lie on the ground z_I = 0 the vehicle started from (metric sanity check)."""
        z = np.array([pt.xyz[2] for pt in the_map.points.values()])
        height = -float(ref_ins.p_C[2])
        median = float(np.median(z))
        if abs(median) > self.params.ground_tolerance * height:
            self.last_failure = f"ground at {median:+.3f} m, expected 0 (camera {height:.2f} m up)"
            return False
        return True

    def _on_ground(self, the_map: Map) -> tuple[np.ndarray, float]:
        """(the points near the median ground height, that height's distance below the camera) in the map."""
        xyz = np.array([pt.xyz for pt in the_map.points.values()])
        ground = float(np.median(xyz[:, 2]))
        depth = ground - float(the_map.keyframes[max(the_map.keyframes)].center[2])  # the INS's, or vision's kf2
        if depth <= 0:
            return xyz[:0], depth
        return xyz[np.abs(xyz[:, 2] - ground) <= self.params.plane_tolerance * depth], depth

    def _ground_scale(self, the_map: Map, ins: CameraInI) -> MapAlignment:
        """The map (in the INS frame) scaled about the last keyframe so its ground lies at z_I = 0.

        The INS baseline is good to a few percent, yet the points triangulated over it (a climb of 10-15 cm,
        mostly along the optical axis) came out 2-13 % too near or too far in the nominal campaign; the map's
        scale then stayed that far off for the whole flight (GOOD poses 0.5 m off at 4 m from the start) because
        the scale EKF takes a bootstrap scale as known. The camera's height over the start ground, integrated from
        rest at a known height, is good to millimetres, so height over the map's ground distance is the scale
        (it predicted the flights' true scale within 2 %). Only when most points lie on one plane."""
        on_plane, depth = self._on_ground(the_map)
        if len(on_plane) < self.params.min_on_plane * len(the_map.points):
            return MapAlignment.identity()
        scale = -float(ins.p_C[2]) / depth
        centre = the_map.keyframes[max(the_map.keyframes)].center
        return MapAlignment(scale, np.eye(3), (1.0 - scale) * centre)


def _direction_given_rotation(camera: CameraModel, R_21: np.ndarray, uv1: np.ndarray, uv2: np.ndarray,
                              near: np.ndarray) -> np.ndarray:
    """Unit t of cam2_from_cam1 = (R_21, t) from the epipolar constraint f2 . (t x R f1) = 0, linear in t when
    R is known: the least-squares null vector, its sign the one nearer `near`."""
    f1, f2 = camera.rays(uv1), camera.rays(uv2)
    rows = np.cross(f1 @ np.asarray(R_21, float).T, f2)
    t = np.linalg.svd(rows)[2][-1]
    return t if float(t @ near) >= 0.0 else -t


def _restore_baseline(the_map: Map, baseline: float) -> None:
    """Scale the map about keyframe 1 so the two keyframes are `baseline` apart again (BA gauge)."""
    c1 = the_map.keyframes[1].center
    c2 = the_map.keyframes[2].center
    current = float(np.linalg.norm(c2 - c1))
    if current < 1e-9:
        return
    s = baseline / current
    kf2 = the_map.keyframes[2]
    the_map.set_keyframe_pose(2, Pose.from_center(kf2.pose.R, c1 + s * (c2 - c1)))
    for point in the_map.points.values():
        point.xyz = c1 + s * (point.xyz - c1)
