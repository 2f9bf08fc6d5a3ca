"""Rendering the ground through an equidistant fisheye: every pixel's ray, intersected with the plane z_I = 0.

A pixel's undistorted normalised coordinates (x/z, y/z) are fixed by the lens; the ground point they see is the
homography of those coordinates that a pinhole at the same pose would use, so a frame is one
`cv2.perspectiveTransform` of the fixed coordinates and one `cv2.remap` per mip level. The ground is minified
more towards the rim (radially by 1 / cos^2 theta, tangentially by tan theta / theta), so the pixels are split
into rings by that factor and each ring samples the mip level one or more octaves above the centre's: no
aliasing at the rim. Rays at or beyond `MAX_THETA_RAD`, or that miss the ground, are black.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from hal.types import CameraCalibration

MAX_THETA_RAD = math.radians(88.0)
ROW_PX = 1024
MIN_RAY_DOWN = 1e-3  # a ray whose depth factor is below this (ground further than ~1000 heights) stays black


def fisheye_rays(cal: CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
    """(theta, normalised xy) of every pixel, row-major (N,) and (N, 2): the lens's unprojection (Newton)."""
    u, v = np.meshgrid(np.arange(cal.width, dtype=np.float64), np.arange(cal.height, dtype=np.float64))
    mx, my = ((u - cal.cx) / cal.fx).ravel(), ((v - cal.cy) / cal.fy).ravel()
    theta_d = np.hypot(mx, my)
    k1, k2, k3, k4 = cal.distortion
    theta = theta_d.copy()
    for _ in range(10):
        t2 = theta * theta
        f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
        slope = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
        theta = theta - f / slope
    scale = np.tan(np.minimum(theta, MAX_THETA_RAD)) / np.where(theta_d > 1e-12, theta_d, 1.0)
    return theta, np.column_stack((mx * scale, my * scale))


def fisheye_project(cal: CameraCalibration, X_C: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of camera-frame points (N, 3) through the equidistant lens, their angle off the axis clamped to
    `MAX_THETA_RAD` (a point beyond it lands on the rim of what the lens sees)."""
    rho = np.hypot(X_C[:, 0], X_C[:, 1])
    theta = np.minimum(np.arctan2(rho, X_C[:, 2]), MAX_THETA_RAD)
    k1, k2, k3, k4 = cal.distortion
    t2 = theta * theta
    theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    scale = np.where(rho > 1e-12, theta_d / np.maximum(rho, 1e-12), 0.0)
    return np.column_stack((cal.cx + cal.fx * scale * X_C[:, 0], cal.cy + cal.fy * scale * X_C[:, 1]))


class FisheyeRaster:
    """The fixed per-pixel geometry of a fisheye camera, grouped in rings of one mip octave each."""

    def __init__(self, cal: CameraCalibration) -> None:
        self.shape = (cal.height, cal.width)
        theta, xy = fisheye_rays(cal)
        inside = theta < MAX_THETA_RAD
        t = np.where(inside, theta, 0.0)
        minification = np.sqrt(1.0 / np.cos(t) ** 2 * np.where(t > 1e-9, np.tan(t) / np.maximum(t, 1e-9), 1.0))
        octave = np.floor(np.log2(minification) + 0.5).astype(int)
        self.rings: list[tuple[int, np.ndarray, np.ndarray]] = []  # (octave, pixel indices, normalised xy)
        for k in range(int(octave[inside].max()) + 1):
            idx = np.flatnonzero(inside & (octave == k))
            if len(idx):  # laid out ROW_PX wide (remap takes maps under 32767 pixels a side), padded at the end
                pad = -len(idx) % ROW_PX
                ring_xy = np.vstack((xy[idx], np.repeat(xy[idx[-1:]], pad, axis=0)))
                self.rings.append((k, idx, ring_xy.astype(np.float32).reshape(-1, ROW_PX, 2)))

    def render(self, levels: list[np.ndarray], base_level: int, texture_from_ray: list[np.ndarray]) -> np.ndarray:
        """One frame: each ring sampled from mip level base_level + its octave; `texture_from_ray[level]` maps a
        pixel's (x/z, y/z, 1) to that level's texture pixel (homogeneous)."""
        image = np.zeros(self.shape, np.uint8)
        flat = image.reshape(-1)
        for octave, idx, xy in self.rings:
            level = min(base_level + octave, len(levels) - 1)
            A = texture_from_ray[level]
            uv = cv2.perspectiveTransform(xy, A)
            depth = cv2.transform(xy, A[2:3].reshape(1, 3))[..., 0]
            uv[depth <= MIN_RAY_DOWN] = -1.0e4
            flat[idx] = cv2.remap(levels[level], uv[..., 0], uv[..., 1], cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0).reshape(-1)[:len(idx)]
        return image


@functools.lru_cache(maxsize=4)
def fisheye_raster(cal: CameraCalibration) -> FisheyeRaster:
    """The raster geometry of a calibration, built once per process (a campaign worker flies many flights)."""
    return FisheyeRaster(cal)
