"""The camera model, OpenCV pixels: pinhole with radial-tangential distortion (k1, k2, p1, p2), or the
equidistant fisheye of wide lenses (r = f theta (1 + k1 theta^2 + ... + k4 theta^8), OpenCV's `fisheye` and
COLMAP's OPENCV_FISHEYE), in the EuRoC / Kalibr names of the two.

Everything inside the estimator uses OpenCV's pixel convention (pixel centre (0, 0) at 0);
pycolmap puts pixel centres at +0.5, so `to_colmap` shifts points and the pycolmap camera's
principal point by half a pixel at that boundary only.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pycolmap

from hal.types import CameraCalibration

COLMAP_PIXEL_SHIFT = 0.5
DISTORTION_MODELS = ("radial-tangential", "equidistant")


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics and distortion of one camera; projection and undistortion, vectorised."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    distortion_model: str = "radial-tangential"

    def __post_init__(self) -> None:
        if self.distortion_model not in DISTORTION_MODELS:
            raise ValueError(f"distortion_model: must be one of {', '.join(DISTORTION_MODELS)}, "
                             f"got {self.distortion_model!r}")

    @staticmethod
    def from_calibration(cal: CameraCalibration) -> "CameraModel":
        return CameraModel(cal.width, cal.height, cal.fx, cal.fy, cal.cx, cal.cy, tuple(cal.distortion),
                           cal.distortion_model)

    @property
    def fisheye(self) -> bool:
        return self.distortion_model == "equidistant"

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distorted(self) -> bool:
        return any(d != 0.0 for d in self.distortion)

    def distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Apply the lens model to normalised image coordinates (N, 2)."""
        if self.fisheye:
            r = np.hypot(xy[:, 0], xy[:, 1])
            theta = np.arctan(r)
            return xy * (self._theta_d(theta) / np.where(r > 1e-12, r, 1.0) + (r <= 1e-12))[:, None]
        if not self.distorted:
            return xy
        k1, k2, p1, p2 = self.distortion
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.column_stack((xd, yd))

    def _theta_d(self, theta: np.ndarray) -> np.ndarray:
        k1, k2, k3, k4 = self.distortion
        t2 = theta * theta
        return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def _theta(self, theta_d: np.ndarray) -> np.ndarray:
        """The incidence angle of a distorted angle (Newton on theta_d(theta); exact when k = 0)."""
        theta = theta_d.copy()
        if any(self.distortion):
            k1, k2, k3, k4 = self.distortion
            for _ in range(8):
                t2 = theta * theta
                slope = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
                theta = theta - (self._theta_d(theta) - theta_d) / slope
        return theta

    def project(self, X_C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) of camera-frame points (N, 3) and a mask of points in front of the camera."""
        if self.fisheye:
            return self._project_fisheye(X_C)
        z = X_C[:, 2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        xy = X_C[:, :2] / zs[:, None]
        xy = self.distort_normalized(xy)
        uv = np.column_stack((self.fx * xy[:, 0] + self.cx, self.fy * xy[:, 1] + self.cy))
        return uv, front

    def _project_fisheye(self, X_C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = np.hypot(X_C[:, 0], X_C[:, 1])
        theta = np.arctan2(r, X_C[:, 2])
        k = self._theta_d(theta) / np.where(r > 1e-12, r, 1.0)
        uv = np.column_stack((self.fx * k * X_C[:, 0] + self.cx, self.fy * k * X_C[:, 1] + self.cy))
        return uv, X_C[:, 2] > 1e-6

    def _fisheye_angles(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta, cos phi, sin phi) of pixels: incidence angle and azimuth about the optical axis."""
        mx, my = (uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy
        theta_d = np.hypot(mx, my)
        safe = np.where(theta_d > 1e-12, theta_d, 1.0)
        return self._theta(theta_d), np.where(theta_d > 1e-12, mx / safe, 1.0), my / safe

    def normalized(self, uv: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (N, 2) of pixels (N, 2) (fisheye: of rays within 90 deg)."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        if self.fisheye:
            theta, c, s = self._fisheye_angles(uv)
            r = np.tan(np.minimum(theta, 0.5 * np.pi - 1e-6))
            return np.column_stack((r * c, r * s))
        if not self.distorted:
            return np.column_stack(((uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy))
        out = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, np.array(self.distortion))
        return out.reshape(-1, 2)

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit bearing vectors (N, 3) in the camera frame."""
        if self.fisheye:
            theta, c, s = self._fisheye_angles(np.asarray(uv, np.float64).reshape(-1, 2))
            st = np.sin(theta)
            return np.column_stack((st * c, st * s, np.cos(theta)))
        xy = self.normalized(uv)
        r = np.column_stack((xy, np.ones(len(xy))))
        return r / np.linalg.norm(r, axis=1, keepdims=True)

    def inside(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Mask of pixels at least margin_px inside the image."""
        return ((uv[:, 0] >= margin_px) & (uv[:, 0] <= self.width - 1 - margin_px)
                & (uv[:, 1] >= margin_px) & (uv[:, 1] <= self.height - 1 - margin_px))

    def pycolmap_camera(self, camera_id: int = 1) -> pycolmap.Camera:
        """The same camera for pycolmap (PINHOLE, OPENCV with distortion, OPENCV_FISHEYE), COLMAP pixel convention."""
        cx, cy = self.cx + COLMAP_PIXEL_SHIFT, self.cy + COLMAP_PIXEL_SHIFT
        if self.fisheye:
            return pycolmap.Camera(model="OPENCV_FISHEYE", width=self.width, height=self.height,
                                   params=[self.fx, self.fy, cx, cy, *self.distortion], camera_id=camera_id)
        if self.distorted:
            params = [self.fx, self.fy, cx, cy, *self.distortion]
            return pycolmap.Camera(model="OPENCV", width=self.width, height=self.height, params=params,
                                   camera_id=camera_id)
        return pycolmap.Camera(model="PINHOLE", width=self.width, height=self.height,
                               params=[self.fx, self.fy, cx, cy], camera_id=camera_id)


def to_colmap(uv: np.ndarray) -> np.ndarray:
    """OpenCV pixel coordinates to COLMAP's (pixel centres at +0.5), float64."""
    return np.asarray(uv, np.float64) + COLMAP_PIXEL_SHIFT


def from_colmap(uv: np.ndarray) -> np.ndarray:
    return np.asarray(uv, np.float64) - COLMAP_PIXEL_SHIFT
