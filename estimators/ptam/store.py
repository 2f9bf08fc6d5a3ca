"""Stored maps: a COLMAP model plus the keyframe images and a small sidecar, swapped in atomically.

Layout of a map directory DIR (what `save_map` writes and `load_map` reads):
  current       symlink to the version in force (v000003); replaced with os.replace, so at every instant it
                names one complete, fsynced version: the previous map until the new one is whole
  map.json      symlink to current/map.json (so a mission's `map_path` can name DIR/map.json)
  v000003/      one version:
    sparse/       COLMAP binary model (pycolmap Reconstruction.write; read it with
                  `pycolmap.Reconstruction(DIR / "current" / "sparse")` or COLMAP's GUI / model_converter): cameras,
                  rigs, frames, images with every keypoint, points3D with their tracks and mean reprojection
                  error (px); image id = keyframe id, point id = map point id; poses are cam_from_world in the
                  map frame M (x_I = scale R_IM x_M + t_IM, from map.json)
    images/       the keyframe images (PNG), which the tracker searches and relocalises against
    map.json      format, camera, map-to-inertial alignment (scale, R_IM, t_IM), metric flag, keyframe times
    features.npz  ORB descriptors of every keyframe keypoint (relocalisation)
A version is written as vNNNNNN.writing and renamed when complete; a save removes what killed saves left
(partial versions, stray links) and the versions no longer current. A directory holding the files of one
version directly (the earlier layout) is still read, and is converted by the next save.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from estimators.ptam.ba import build_reconstruction
from estimators.ptam.camera import CameraModel, from_colmap
from estimators.ptam.colmap import from_rigid
from estimators.ptam.frames import MapAlignment
from estimators.ptam.mapdata import NO_POINT, Keyframe, Map

FORMAT = "ptam-map/1"
SIDECAR = "map.json"
CURRENT = "current"
VERSION = re.compile(r"(?:v(\d{6}))(?:\.writing)?")
LEGACY = ("sparse", "images", "features.npz", SIDECAR)  # a version's files directly in the map directory


class MapStoreError(ValueError):
    """A stored map that cannot be read (one-line reason naming the file)."""


@dataclass(frozen=True)
class StoredMap:
    the_map: Map
    camera: CameraModel
    alignment: MapAlignment
    metric: bool


def map_directory(path: str | Path) -> Path:
    """The map directory for a path naming either the directory or its map.json."""
    p = Path(path)
    return p.parent if p.name == SIDECAR else p


def save_map(path: str | Path, the_map: Map, camera: CameraModel, alignment: MapAlignment, metric: bool) -> Path:
    """Write the map as a new version under `path` (a directory) and make it current atomically; returns the
    directory. Killed at any point, the directory still holds the previous map (or none, the first time)."""
    target = map_directory(path)
    target.mkdir(parents=True, exist_ok=True)
    _remove_leftovers(target)
    version = f"v{_next_version(target):06d}"
    staging = target / f"{version}.writing"
    _write_version(staging, the_map, camera, alignment, metric)
    _fsync_tree(staging)
    os.replace(staging, target / version)
    _fsync_dir(target)
    _point(target, CURRENT, version)
    _point(target, SIDECAR, f"{CURRENT}/{SIDECAR}")
    _remove_leftovers(target)
    return target


def _write_version(folder: Path, the_map: Map, camera: CameraModel, alignment: MapAlignment, metric: bool) -> None:
    """The files of one version: COLMAP model, keyframe images, descriptors, sidecar."""
    (folder / "sparse").mkdir(parents=True)
    (folder / "images").mkdir()
    kf_ids = sorted(the_map.keyframes)
    rec = build_reconstruction(the_map, camera, kf_ids, the_map.points.keys(), all_keypoints=True)
    rec.update_point_3d_errors()  # each point's mean reprojection error (px), which COLMAP tools read
    rec.write(str(folder / "sparse"))
    descriptors = {}
    for kf_id in kf_ids:
        kf = the_map.keyframes[kf_id]
        if not cv2.imwrite(str(folder / "images" / f"kf{kf_id:06d}.png"), kf.image):
            raise OSError(f"could not write keyframe image {kf_id} under {folder}")
        if kf.descriptors is not None:
            descriptors[f"kf{kf_id}"] = kf.descriptors
    np.savez_compressed(folder / "features.npz", **descriptors)
    sidecar = {
        "format": FORMAT,
        "camera": {"width": camera.width, "height": camera.height, "fx": camera.fx, "fy": camera.fy,
                   "cx": camera.cx, "cy": camera.cy, "distortion": list(camera.distortion),
                   "distortion_model": camera.distortion_model},
        "alignment": {"scale": alignment.scale, "R_IM": alignment.R_IM.tolist(), "t_IM": alignment.t_IM.tolist()},
        "metric": bool(metric),
        "keyframes": [{"id": k, "t_s": the_map.keyframes[k].t_s} for k in kf_ids],
        "points": len(the_map.points),
    }
    (folder / SIDECAR).write_text(json.dumps(sidecar, indent=1) + "\n")


def _point(directory: Path, name: str, to: str) -> None:
    """Make directory/name a symlink to `to` (relative) in one step: a new link renamed over the old."""
    link = directory / f".{name}.{os.getpid()}.link"
    if link.is_symlink() or link.exists():
        link.unlink()
    os.symlink(to, link)
    os.replace(link, directory / name)
    _fsync_dir(directory)


def _next_version(directory: Path) -> int:
    numbers = [int(m.group(1)) for p in directory.iterdir() if (m := VERSION.fullmatch(p.name))]
    return max(numbers, default=0) + 1


def _remove_leftovers(directory: Path) -> None:
    """Remove what is not the current version: killed saves' partial versions and links, retired versions,
    and the files of the earlier single-version layout once a current version exists."""
    current = os.readlink(directory / CURRENT) if (directory / CURRENT).is_symlink() else None
    for entry in directory.iterdir():
        name = entry.name
        stale = (VERSION.fullmatch(name) and name != current) or name.startswith(".") and name.endswith(".link")
        legacy = current is not None and name in LEGACY and not entry.is_symlink()
        if not (stale or legacy):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    _fsync_dir(directory)


def load_map(path: str | Path) -> StoredMap:
    """Read a stored map (the current version, resolved once); MapStoreError with a one-line reason when it is
    missing or broken."""
    directory = current_version(map_directory(path))
    sidecar_path = directory / SIDECAR
    if not sidecar_path.is_file():
        raise MapStoreError(f"{sidecar_path}: no stored map here (missing {SIDECAR})")
    try:
        sidecar = json.loads(sidecar_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise MapStoreError(f"{sidecar_path}: unreadable sidecar: {exc}") from None
    if sidecar.get("format") != FORMAT:
        raise MapStoreError(f"{sidecar_path}: format {sidecar.get('format')!r}, expected {FORMAT!r}")
    try:
        rec = pycolmap.Reconstruction(str(directory / "sparse"))
    except Exception as exc:
        raise MapStoreError(f"{directory / 'sparse'}: unreadable COLMAP model: {exc}") from None
    try:
        features = dict(np.load(directory / "features.npz"))
    except (OSError, ValueError) as exc:
        raise MapStoreError(f"{directory / 'features.npz'}: unreadable: {exc}") from None
    cam = sidecar["camera"]
    camera = CameraModel(cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"],
                         tuple(cam["distortion"]), cam.get("distortion_model", "radial-tangential"))
    times = {kf["id"]: kf["t_s"] for kf in sidecar["keyframes"]}
    the_map = Map()
    for image_id in sorted(rec.images):
        image = rec.images[image_id]
        picture = cv2.imread(str(directory / "images" / f"kf{image_id:06d}.png"), cv2.IMREAD_GRAYSCALE)
        if picture is None:
            raise MapStoreError(f"{directory / 'images'}: keyframe image {image_id} missing or unreadable")
        uv = from_colmap(np.array([p.xy for p in image.points2D], float).reshape(-1, 2))
        ids = np.array([p.point3D_id if p.has_point3D() else NO_POINT for p in image.points2D], np.int64)
        kf = Keyframe(int(image_id), float(times.get(image_id, 0.0)), picture, from_rigid(image.cam_from_world()),
                      uv, np.full(len(uv), NO_POINT), features.get(f"kf{image_id}"))
        the_map.add_keyframe(kf)
        the_map.set_keyframe(replace(kf, point_ids=ids))
    for pid in sorted(rec.points3D):
        point = rec.points3D[pid]
        observations = {int(e.image_id): int(e.point2D_idx) for e in point.track.elements}
        the_map.add_point(np.array(point.xyz, float), observations, point_id=int(pid))
    a = sidecar["alignment"]
    alignment = MapAlignment(float(a["scale"]), np.array(a["R_IM"], float), np.array(a["t_IM"], float))
    return StoredMap(the_map, camera, alignment, bool(sidecar["metric"]))


def current_version(directory: Path) -> Path:
    """The folder holding the map files: the target of `current`, or the directory itself (earlier layout)."""
    link = directory / CURRENT
    return (directory / os.readlink(link)) if link.is_symlink() else directory


def _fsync_tree(root: Path) -> None:
    """Every file and folder under root on disk (folders too, so their entries survive a power cut)."""
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            with open(os.path.join(dirpath, name), "rb") as handle:
                os.fsync(handle.fileno())
        _fsync_dir(Path(dirpath))


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
