"""Views mapped into each other through a plane: pixel transfer and image warps for any lens.

Under a pinhole lens the map from one view's pixels to another's through a plane is the homography
K (R + t n^T / d) K^-1, and image warps are `cv2.warpPerspective`. Under a fisheye it is that homography
between bearing rays, between the lens's unprojection and projection: pixels transfer exactly, and a whole
image is remapped through the exact transfer on a coarse grid (every `GRID_PX` pixels, bilinear between:
the map is smooth, the error a few hundredths of a pixel away from the horizon).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from estimators.ptam.camera import CameraModel
from estimators.ptam.frames import Pose

GRID_PX = 8


def plane_homography(camera: CameraModel, cur_from_kf: Pose, normal_kf: np.ndarray, distance_kf: float) -> np.ndarray:
    """Homography mapping keyframe pixels to current pixels for the plane n.X = d (keyframe frame), pinhole."""
    K = camera.K
    H = K @ (cur_from_kf.R + np.outer(cur_from_kf.t, normal_kf) / distance_kf) @ np.linalg.inv(K)
    return H / H[2, 2]


def apply_homography(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = np.column_stack((uv, np.ones(len(uv)))) @ H.T
    return p[:, :2] / p[:, 2:3]


@functools.lru_cache(maxsize=4)
def _grid(camera: CameraModel) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The coarse grid's pixels (N, 2), their rays (N, 3) and the grid's shape (rows, cols)."""
    us = np.arange(0, camera.width + GRID_PX, GRID_PX, dtype=np.float64)
    vs = np.arange(0, camera.height + GRID_PX, GRID_PX, dtype=np.float64)
    uu, vv = np.meshgrid(us, vs)
    uv = np.column_stack((uu.ravel(), vv.ravel()))
    return uv, camera.rays(uv), uu.shape


@functools.lru_cache(maxsize=4)
def _upsampling(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Where each image pixel falls on the coarse grid (grid units): bilinear upsampling of a grid map by remap."""
    gx, gy = np.meshgrid(np.arange(camera.width, dtype=np.float32) / GRID_PX,
                         np.arange(camera.height, dtype=np.float32) / GRID_PX)
    return gx, gy


class PlaneWarp:
    """The map from the pixels of view `from` to those of view `to` through the plane n.X = d of `from`."""

    def __init__(self, camera: CameraModel, to_from_from: Pose, normal: np.ndarray, distance: float) -> None:
        self.camera = camera
        self.pinhole = not camera.fisheye and not camera.distorted
        self.H_rays = to_from_from.R + np.outer(to_from_from.t, normal) / distance
        self.H = plane_homography(camera, to_from_from, normal, distance) if self.pinhole else None

    def transfer(self, uv_from: np.ndarray) -> np.ndarray:
        """Pixels of `to` of the plane's points seen at uv_from in `from`."""
        if self.H is not None:
            return apply_homography(self.H, uv_from)
        return self._through(self.H_rays, uv_from)

    def _through(self, H_rays: np.ndarray, uv: np.ndarray) -> np.ndarray:
        return self.camera.project(self.camera.rays(uv) @ H_rays.T)[0]

    def push(self, image_from: np.ndarray, border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
        """`from`'s image as `to` would see it: out(uv_to) = image_from(uv_from)."""
        if self.H is not None:
            return cv2.warpPerspective(image_from, self.H, self._size(), flags=cv2.INTER_LINEAR, borderMode=border)
        return self._remap(image_from, np.linalg.inv(self.H_rays), border)

    def pull(self, image_to: np.ndarray, border: int = cv2.BORDER_CONSTANT) -> np.ndarray:
        """`to`'s image as `from` would see it: out(uv_from) = image_to(transfer(uv_from))."""
        if self.H is not None:
            return cv2.warpPerspective(image_to, np.linalg.inv(self.H), self._size(), flags=cv2.INTER_LINEAR,
                                       borderMode=border, borderValue=0)
        return self._remap(image_to, self.H_rays, border)

    def push_patches(self, image_from: np.ndarray, uv_from: np.ndarray, uv_to: np.ndarray, tile_px: int
                     ) -> np.ndarray:
        """`push`, computed only in tiles around the points' pixels uv_to = transfer(uv_from) (zero elsewhere):
        what a KLT without a pyramid reads. Each tile is warped by the homography exact at its point's corners."""
        width, height = self._size()
        canvas = np.zeros((height, width), np.uint8)
        if len(uv_from) == 0:
            return canvas
        half = tile_px // 2
        local = self._local_homographies(uv_from, half) if self.H is None else None
        for i, (u, v) in enumerate(np.floor(uv_to).astype(int)):
            x0, y0 = max(0, u - half), max(0, v - half)
            x1, y1 = min(width, u - half + tile_px), min(height, v - half + tile_px)
            if x1 <= x0 or y1 <= y0:
                continue
            H = self.H if local is None else local[i]
            shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
            canvas[y0:y1, x0:x1] = cv2.warpPerspective(image_from, shift @ H, (x1 - x0, y1 - y0),
                                                       flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return canvas

    def _local_homographies(self, uv_from: np.ndarray, half: int) -> list[np.ndarray]:
        offsets = np.array([[-half, -half], [half, -half], [half, half], [-half, half]], np.float64)
        corners = (uv_from[:, None, :] + offsets[None]).reshape(-1, 2)
        moved = self.transfer(corners).reshape(-1, 4, 2)
        return [cv2.getPerspectiveTransform(c.astype(np.float32), m.astype(np.float32))
                for c, m in zip(corners.reshape(-1, 4, 2), moved)]

    def _remap(self, image: np.ndarray, H_rays: np.ndarray, border: int) -> np.ndarray:
        """out(uv) = image(project(H_rays ray(uv))), the exact map on the coarse grid, bilinear between."""
        uv, rays, shape = _grid(self.camera)
        X = rays @ H_rays.T
        src, front = self.camera.project(X)
        src[~front] = -1.0e4
        gx, gy = _upsampling(self.camera)
        map_x = cv2.remap(src[:, 0].reshape(shape).astype(np.float32), gx, gy, cv2.INTER_LINEAR)
        map_y = cv2.remap(src[:, 1].reshape(shape).astype(np.float32), gx, gy, cv2.INTER_LINEAR)
        return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=border, borderValue=0)

    def _size(self) -> tuple[int, int]:
        return self.camera.width, self.camera.height
