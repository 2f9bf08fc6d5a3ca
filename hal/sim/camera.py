"""Downward global-shutter pinhole camera rendered from the ground plane with one homography.

Pixel coordinates follow OpenCV (pixel centre (0, 0) at coordinate 0), so cx = (w - 1) / 2.
The lens is an ideal pinhole (no distortion) with a wide field of view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hal.sim.ground import GroundTexture
from hal.types import CameraCalibration

R_HC_DOWN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Camera axes in the body frame: image x along body +y, image y along body -x, optical axis down."""


@dataclass(frozen=True)
class CameraParams:
    """Simulated camera: 752 x 480 global shutter, ~100 deg horizontal field of view (paper: 752 x 480)."""

    rate_hz: float = 30.0
    width: int = 752
    height: int = 480
    hfov_deg: float = 100.0
    noise_std: float = 2.0  # gray levels
    mount_offset_H_m: tuple[float, float, float] = (0.0, 0.0, 0.05)  # camera below the body origin
    illumination_amplitude: float = 0.08  # slow brightness change, fraction of gain
    illumination_period_s: float = 23.0

    def calibration(self) -> CameraCalibration:
        fx = (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        return CameraCalibration(
            width=self.width, height=self.height, fx=fx, fy=fx,
            cx=(self.width - 1) / 2.0, cy=(self.height - 1) / 2.0,
            R_HC=tuple(tuple(float(v) for v in row) for row in R_HC_DOWN),
            t_H_cam_m=tuple(float(v) for v in self.mount_offset_H_m),
        )


@dataclass(frozen=True)
class Exposure:
    """Everything about one capture other than the pose: brightness, occlusion, blackout, noise offset."""

    gain: float
    occluded_fraction: float
    blackout: bool
    noise_dx: int
    noise_dy: int


class CameraRenderer:
    """Renders 8-bit frames of the ground for a camera pose; cost ~1 ms a frame."""

    NOISE_MARGIN = 64

    def __init__(self, params: CameraParams, ground: GroundTexture, seed: int) -> None:
        self.params = params
        self.ground = ground
        self.calibration = params.calibration()
        self.K = self.calibration.K
        rng = np.random.default_rng([seed, 0xCA3])
        shape = (params.height + self.NOISE_MARGIN, params.width + self.NOISE_MARGIN)
        noise = rng.normal(0.0, params.noise_std, shape)
        self._noise_pos = np.clip(noise, 0, 255).astype(np.uint8)
        self._noise_neg = np.clip(-noise, 0, 255).astype(np.uint8)

    def homography(self, R_CI: np.ndarray, p_C_I: np.ndarray, level: int) -> np.ndarray:
        """Image-from-texture homography for a camera at p_C_I (inertial) with rotation R_CI."""
        H_img_world = self.K @ np.column_stack((R_CI[:, 0], R_CI[:, 1], -R_CI @ p_C_I))
        return H_img_world @ self.ground.world_from_texture(level)

    def render(self, R_CI: np.ndarray, p_C_I: np.ndarray, exposure: Exposure) -> np.ndarray:
        """One grayscale frame (height x width, uint8)."""
        p = self.params
        if exposure.blackout:
            image = np.zeros((p.height, p.width), np.uint8)
        else:
            axis_I = R_CI[2, :]  # optical axis in I
            if axis_I[2] <= 1e-3 or p_C_I[2] >= 0.0:
                image = np.zeros((p.height, p.width), np.uint8)
            else:
                distance = -p_C_I[2] / axis_I[2]
                level = self.ground.level_for(distance / self.calibration.fx)
                H = self.homography(R_CI, p_C_I, level)
                image = cv2.warpPerspective(self.ground.levels[level], H, (p.width, p.height),
                                            flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                            borderValue=0)
            if exposure.gain != 1.0:
                cv2.convertScaleAbs(image, dst=image, alpha=exposure.gain)
            if exposure.occluded_fraction > 0.0:
                cols = int(round(exposure.occluded_fraction * p.width))
                image[:, :cols] = 12
        window = (slice(exposure.noise_dy, exposure.noise_dy + p.height),
                  slice(exposure.noise_dx, exposure.noise_dx + p.width))
        cv2.add(image, self._noise_pos[window], dst=image)  # in place: one fresh frame buffer, no temporaries
        return cv2.subtract(image, self._noise_neg[window], dst=image)
