"""The map: keyframes and map points, owned by the mapper; immutable snapshots for the tracker.

Copy-on-write discipline: the mapper never changes an array it has published, it replaces it,
so a snapshot handed to the tracker (possibly in another thread) stays consistent.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from estimators.ptam.frames import Pose

NO_POINT = -1


@dataclass(frozen=True)
class Keyframe:
    """A keyframe: image, pose cam_from_world in M, keypoints (OpenCV pixels) and their map points."""

    id: int
    t_s: float
    image: np.ndarray
    pose: Pose
    uv: np.ndarray  # (N, 2) float64
    point_ids: np.ndarray  # (N,) int64, NO_POINT where a keypoint has no map point
    descriptors: np.ndarray | None = None  # (N, 32) uint8 ORB at uv (relocalisation)
    thumbnail: np.ndarray | None = None  # small zero-mean image (relocalisation ranking)
    median_depth: float | None = None  # of its map points along the optical axis (set by the mapper)

    @property
    def center(self) -> np.ndarray:
        return self.pose.center


@dataclass
class MapPoint:
    """A 3D point in M with its observations {keyframe id: keypoint index}."""

    id: int
    xyz: np.ndarray
    observations: dict[int, int] = field(default_factory=dict)
    created_kf: int = 0


@dataclass(frozen=True)
class MapSnapshot:
    """What the tracker reads: keyframes and point positions at one map version."""

    version: int
    keyframes: tuple[Keyframe, ...]
    point_ids: np.ndarray  # (P,) int64
    points_xyz: np.ndarray  # (P, 3)
    id_order: np.ndarray | None = None  # argsort of point_ids (for `rows`)
    centers: np.ndarray | None = None  # (N, 3) keyframe camera centres, in keyframe order
    thumbnails: np.ndarray | None = None  # (N, T) flattened relocalisation thumbnails (zeros if missing)

    @property
    def num_keyframes(self) -> int:
        return len(self.keyframes)

    @property
    def num_points(self) -> int:
        return len(self.point_ids)

    def rows(self, ids: np.ndarray) -> np.ndarray:
        """Row of each point id in points_xyz (-1 for ids not in the map)."""
        if len(self.point_ids) == 0 or len(ids) == 0:
            return np.full(len(ids), -1, np.int64)
        order = self.id_order if self.id_order is not None else np.argsort(self.point_ids)
        sorted_ids = self.point_ids[order]
        pos = np.minimum(np.searchsorted(sorted_ids, ids), len(sorted_ids) - 1)
        found = sorted_ids[pos] == ids
        return np.where(found, order[pos], -1)

    def nearest_keyframes(self, center: np.ndarray, count: int) -> list[Keyframe]:
        """The `count` keyframes whose camera centres are closest to `center` (vectorised)."""
        if not self.keyframes:
            return []
        distance = np.linalg.norm(self.centers - center, axis=1)
        return [self.keyframes[i] for i in np.argsort(distance, kind="stable")[:count]]


EMPTY_SNAPSHOT = MapSnapshot(0, (), np.zeros(0, np.int64), np.zeros((0, 3)))


class Map:
    """Keyframes and map points, mutated only by the mapper."""

    def __init__(self) -> None:
        self.keyframes: dict[int, Keyframe] = {}
        self.points: dict[int, MapPoint] = {}
        self.version = 0
        self._next_kf = 1
        self._next_point = 1

    def new_keyframe_id(self) -> int:
        kf_id = self._next_kf
        self._next_kf += 1
        return kf_id

    def add_keyframe(self, kf: Keyframe) -> None:
        self.keyframes[kf.id] = kf
        self._next_kf = max(self._next_kf, kf.id + 1)
        for idx, pid in enumerate(kf.point_ids):
            if pid != NO_POINT and pid in self.points:
                self.points[int(pid)].observations[kf.id] = idx

    def add_point(self, xyz: np.ndarray, observations: dict[int, int], point_id: int | None = None) -> int:
        """A new map point observed at the given keyframe keypoints (they must have no point yet)."""
        pid = self._next_point if point_id is None else point_id
        self._next_point = max(self._next_point, pid + 1)
        created = min(observations) if observations else 0
        self.points[pid] = MapPoint(pid, np.asarray(xyz, float), dict(observations), created_kf=created)
        for kf_id, idx in observations.items():
            self._set_point_id(kf_id, idx, pid)
        return pid

    def add_points(self, xyz: np.ndarray, slots: dict[int, np.ndarray]) -> np.ndarray:
        """New map points, the j-th observed at keypoint slots[kf][j] of each keyframe kf (keypoints without a
        point yet); their ids. As add_point for each, with one copy of each keyframe's point ids."""
        first = self._next_point
        ids = np.arange(first, first + len(xyz), dtype=np.int64)
        self._next_point = first + len(xyz)
        created = min(slots) if slots else 0
        for j, pid in enumerate(ids.tolist()):
            self.points[pid] = MapPoint(pid, np.asarray(xyz[j], float),
                                        {kf_id: int(kf_slots[j]) for kf_id, kf_slots in slots.items()}, created)
        for kf_id, kf_slots in slots.items():
            kf = self.keyframes[kf_id]
            point_ids = kf.point_ids.copy()
            point_ids[np.asarray(kf_slots, np.int64)] = ids
            self.keyframes[kf_id] = replace(kf, point_ids=point_ids)
        return ids

    def append_keypoints(self, kf_id: int, uv: np.ndarray) -> np.ndarray:
        """Add keypoints (without points) to a keyframe; returns their indices."""
        kf = self.keyframes[kf_id]
        start = len(kf.uv)
        self.keyframes[kf_id] = replace(kf, uv=np.vstack((kf.uv, uv)),
                                        point_ids=np.concatenate((kf.point_ids, np.full(len(uv), NO_POINT))),
                                        descriptors=None if kf.descriptors is None else np.vstack(
                                            (kf.descriptors, np.zeros((len(uv), kf.descriptors.shape[1]), np.uint8))))
        return np.arange(start, start + len(uv))

    def _set_point_id(self, kf_id: int, idx: int, pid: int) -> None:
        kf = self.keyframes[kf_id]
        ids = kf.point_ids.copy()
        ids[idx] = pid
        self.keyframes[kf_id] = replace(kf, point_ids=ids)

    def remove_point(self, pid: int) -> None:
        point = self.points.pop(pid)
        for kf_id, idx in point.observations.items():
            if kf_id in self.keyframes and self.keyframes[kf_id].point_ids[idx] == pid:
                self._set_point_id(kf_id, idx, NO_POINT)

    def remove_observation(self, pid: int, kf_id: int) -> None:
        point = self.points[pid]
        idx = point.observations.pop(kf_id, None)
        if idx is not None and self.keyframes[kf_id].point_ids[idx] == pid:
            self._set_point_id(kf_id, idx, NO_POINT)

    def set_keyframe_pose(self, kf_id: int, pose: Pose) -> None:
        self.keyframes[kf_id] = replace(self.keyframes[kf_id], pose=pose)

    def set_keyframe(self, kf: Keyframe) -> None:
        self.keyframes[kf.id] = kf

    def snapshot(self) -> MapSnapshot:
        """An immutable view for the tracker (bumps the version)."""
        self.version += 1
        ids = np.fromiter(self.points.keys(), np.int64, len(self.points))
        xyz = np.array([p.xyz for p in self.points.values()]).reshape(-1, 3)
        kfs = tuple(self.keyframes[k] for k in sorted(self.keyframes))
        centers = np.array([kf.center for kf in kfs]).reshape(-1, 3)
        size = next((kf.thumbnail.size for kf in kfs if kf.thumbnail is not None), 1)
        thumbs = np.array([kf.thumbnail.ravel() if kf.thumbnail is not None else np.zeros(size, np.float32)
                           for kf in kfs]).reshape(len(kfs), size)
        return MapSnapshot(self.version, kfs, ids, xyz, np.argsort(ids), centers, thumbs)

    def clear(self) -> None:
        self.keyframes.clear()
        self.points.clear()
        self.version += 1
