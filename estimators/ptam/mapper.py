"""The mapping thread's work: insert keyframes, triangulate new map points, bundle-adjust, cull.

New corners of a keyframe (where it has no observation yet, distinctive only) are searched in
its neighbour keyframes: the neighbour image is warped into the new view by the plane homography
of the new keyframe's points, KLT finds each corner there, and the pair is triangulated with the
parallax, reprojection and depth checks. Then a local BA over the new keyframe and its covisible
neighbours, or, every few keyframes, a global BA instead. The gauge (and the metric scale) is held
by the two oldest keyframes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from estimators.ptam import klt
from estimators.ptam.ba import BaOptions, BaReport, Solver, adjust
from estimators.ptam.camera import CameraModel
from estimators.ptam.features import Distinctiveness, detect_corners, occupancy_mask, orb_descriptors, thumbnail
from estimators.ptam.frames import Pose
from estimators.ptam.mapdata import Keyframe, Map, MapSnapshot
from estimators.ptam.tracker import dominant_plane
from estimators.ptam.warp import PlaneWarp
from estimators.ptam.triangulation import TriangulationChecks, triangulate

NEIGHBOUR_KLT = klt.KltOptions(window_px=15, levels=2, iterations=20, max_error=20.0, backward_tol_px=0.75)


@dataclass(frozen=True)
class MapperParams:
    """New points per keyframe, neighbour search, bundle adjustment windows and solver."""

    new_corners: int = 160
    corner_min_distance_px: float = 16.0
    corner_min_eigen: float = 0.0003
    occupied_radius_px: int = 14
    neighbours: int = 3
    triangulation: TriangulationChecks = field(default_factory=lambda: TriangulationChecks(
        min_parallax_deg=2.0, max_reprojection_px=2.0, min_depth_ratio=0.5, max_depth_ratio=2.0))
    local_window: int = 5
    global_every: int = 4  # keyframes between global bundle adjustments
    max_global_keyframes: int = 120  # above this, only local BA (the paper's computational limit)
    local_ba: BaOptions = field(default_factory=lambda: BaOptions(max_iterations=10))
    global_ba: BaOptions = field(default_factory=lambda: BaOptions(max_iterations=8))  # warm-started every few keyframes


@dataclass(frozen=True)
class KeyframeRequest:
    """Tracker to mapper: a new keyframe with the map points tracked in it (inliers)."""

    t_s: float
    image: np.ndarray
    pose: Pose
    point_ids: np.ndarray
    uv: np.ndarray


@dataclass(frozen=True)
class MapperReport:
    """What one mapping job did (for logs and benchmarks)."""

    keyframe_id: int | None
    new_points: int
    local_ba: BaReport | None
    global_ba: BaReport | None


def keyframe_median_depth(kf: Keyframe, the_map: Map) -> float | None:
    ids = [int(p) for p in kf.point_ids if p >= 0 and int(p) in the_map.points]
    if not ids:
        return None
    X = kf.pose.apply(np.array([the_map.points[p].xyz for p in ids]))
    return float(np.median(X[:, 2]))


class MapperCore:
    """Owns the map; every method mutates it and returns a fresh snapshot for the tracker."""

    def __init__(self, camera: CameraModel, params: MapperParams, solver: Solver | None = None) -> None:
        self.camera = camera
        self.params = params
        self.solver = solver or Solver()
        self.map = Map()
        self._since_global = 0
        self.reports: list[MapperReport] = []
        self._described: dict[int, int] = {}  # keyframe id -> leading keypoints with valid descriptors

    def install(self, the_map: Map) -> MapSnapshot:
        """Take over a map (bootstrap result or a stored map), completing what the tracker reads of it."""
        self.map = the_map
        self._described = {kf_id: len(kf.uv) for kf_id, kf in the_map.keyframes.items()
                           if kf.descriptors is not None and len(kf.descriptors) == len(kf.uv)}
        for kf_id in list(the_map.keyframes):
            self._describe(kf_id)
        self._since_global = 0
        return self.map.snapshot()

    def reset(self) -> MapSnapshot:
        self.map = Map()
        self._described.clear()
        return self.map.snapshot()

    def described_map(self) -> Map:
        """The map with the ORB descriptors of every keypoint (what a stored map keeps for relocalisation).

        Flights do not need them here: the relocaliser describes the few keyframes it tries itself.
        Keypoints are only ever appended and a descriptor depends on its keypoint and the image alone,
        so only the keypoints added since the last call are described.
        """
        for kf_id, kf in list(self.map.keyframes.items()):
            done = self._described.get(kf_id, 0)
            if done < len(kf.uv):
                added, _ = orb_descriptors(kf.image, kf.uv[done:])
                old = kf.descriptors[:done] if done else np.zeros((0, added.shape[1]), np.uint8)
                self.map.set_keyframe(replace(kf, descriptors=np.vstack((old, added))))
                self._described[kf_id] = len(kf.uv)
        return self.map

    def add_keyframe(self, request: KeyframeRequest) -> MapSnapshot:
        """Insert a keyframe, triangulate new points with its neighbours, then a local BA, or a global BA
        when one is due (it adjusts the local window too, with every observation: a local BA first would
        be spent work; the same accuracy over the paper missions, a quarter of the local BAs saved)."""
        the_map = self.map
        known = np.array([int(p) in the_map.points for p in request.point_ids], bool)
        kf_id = the_map.new_keyframe_id()
        kf = Keyframe(kf_id, request.t_s, request.image, request.pose, np.asarray(request.uv[known], float),
                      np.asarray(request.point_ids[known], np.int64))
        the_map.add_keyframe(kf)
        new_points, touched = self._triangulate_new(kf_id)
        for touched_id in [kf_id] + touched:
            self._describe(touched_id)
        p = self.params
        self._since_global += 1
        global_due = self._since_global >= p.global_every and len(the_map.keyframes) <= p.max_global_keyframes
        local = None if global_due else self._local_ba(kf_id)
        glob = self.global_ba() if global_due else None
        self.reports.append(MapperReport(kf_id, new_points, local, glob))
        return the_map.snapshot()

    def global_ba(self) -> BaReport | None:
        """Adjust every keyframe and point; the two oldest keyframes hold the gauge."""
        ids = sorted(self.map.keyframes)
        if len(ids) < 3:
            return None
        self._since_global = 0
        return adjust(self.map, self.camera, ids[2:], ids[:2], self.params.global_ba, solver=self.solver)

    # -- internals --------------------------------------------------------------------------------
    def _neighbours(self, kf_id: int) -> list[int]:
        """Keyframes sharing the most points with kf_id, then the nearest ones by position."""
        the_map = self.map
        kf = the_map.keyframes[kf_id]
        shared: dict[int, int] = {}
        for pid in kf.point_ids[kf.point_ids >= 0]:
            for other in the_map.points[int(pid)].observations:
                if other != kf_id:
                    shared[other] = shared.get(other, 0) + 1
        ranked = sorted(shared, key=lambda k: -shared[k])
        by_distance = sorted((k for k in the_map.keyframes if k != kf_id and k not in shared),
                             key=lambda k: np.linalg.norm(the_map.keyframes[k].center - kf.center))
        return (ranked + by_distance)[:self.params.neighbours]

    def _plane_of(self, kf: Keyframe) -> tuple[np.ndarray, float] | None:
        ids = [int(p) for p in kf.point_ids if p >= 0 and int(p) in self.map.points]
        if not ids:
            return None
        return dominant_plane(kf.pose.apply(np.array([self.map.points[p].xyz for p in ids])))

    def _triangulate_new(self, kf_id: int) -> tuple[int, list[int]]:
        """Corners of the new keyframe, matched in its neighbours and triangulated; (count, neighbours used).

        Only distinctive corners become points. The repetition test depends on nothing but the corner and
        the image (as do matching and triangulation), so it runs only on the corners about to become
        points: the same points as testing every corner first, for about half the cost.
        """
        p = self.params
        the_map = self.map
        kf = the_map.keyframes[kf_id]
        plane = self._plane_of(kf)
        if plane is None:
            return 0, []
        mask = occupancy_mask(kf.image.shape, kf.uv, p.occupied_radius_px)
        corners = detect_corners(kf.image, p.new_corners, p.corner_min_distance_px, p.corner_min_eigen, mask=mask)
        if len(corners) == 0:
            return 0, []
        repetition = Distinctiveness(kf.image)
        tested = np.zeros(len(corners), bool)
        added = 0
        touched: list[int] = []
        for nb_id in self._neighbours(kf_id):
            if len(corners) == 0:
                break
            idx, uv_nb, xyz = self._match(kf, the_map.keyframes[nb_id], corners, plane)
            fresh = idx[~tested[idx]]
            repetitive = fresh[~repetition.test(corners[fresh])]
            tested[fresh] = True
            keep = ~np.isin(idx, repetitive)
            idx, uv_nb, xyz = idx[keep], uv_nb[keep], xyz[keep]
            if len(idx):
                kf_slots = the_map.append_keypoints(kf_id, corners[idx])
                the_map.add_points(xyz, {kf_id: kf_slots, nb_id: the_map.append_keypoints(nb_id, uv_nb)})
                added += len(idx)
                touched.append(nb_id)
                kf = the_map.keyframes[kf_id]
            gone = np.concatenate((idx, repetitive))
            corners, tested = np.delete(corners, gone, axis=0), np.delete(tested, gone)
        return added, touched

    def _match(self, kf: Keyframe, nb: Keyframe, corners: np.ndarray, plane: tuple[np.ndarray, float]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The corners of kf found in the neighbour and triangulated: (indices, pixels in nb, points)."""
        empty = np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 3))
        nb_from_kf = kf.pose.compose(nb.pose.inverse()).inverse()
        # Warp the neighbour into the new keyframe's view through the new keyframe's plane.
        warp = PlaneWarp(self.camera, nb_from_kf, plane[0], plane[1])
        warped = warp.pull(nb.image)
        uv_w, ok = klt.track(kf.image, warped, corners, corners, NEIGHBOUR_KLT)
        uv_nb = warp.transfer(uv_w)
        ok &= self.camera.inside(uv_nb, 8.0)
        if not ok.any():
            return empty
        idx = np.flatnonzero(ok)
        xyz, good = triangulate(self.camera, kf.pose, nb.pose, corners[idx], uv_nb[idx], self.params.triangulation,
                                reference_depth=plane[1] / max(plane[0][2], 1e-3))
        return idx[good], uv_nb[idx[good]], xyz[good]

    def _local_ba(self, kf_id: int) -> BaReport | None:
        ids = sorted(self.map.keyframes)
        if len(ids) < 3:
            return None
        window = [kf_id] + [k for k in self._neighbours(kf_id) if k not in ids[:2]][:self.params.local_window - 1]
        return adjust(self.map, self.camera, window, ids[:2], self.params.local_ba, solver=self.solver)

    def _describe(self, kf_id: int) -> None:
        """What the tracker reads of a keyframe besides its points: its thumbnail (relocalisation ranking, once)
        and its median scene depth (keyframe selection)."""
        kf = self.map.keyframes[kf_id]
        thumb = thumbnail(kf.image) if kf.thumbnail is None else kf.thumbnail
        self.map.set_keyframe(replace(kf, thumbnail=thumb, median_depth=keyframe_median_depth(kf, self.map)))
