"""Image formation after the lens: auto-exposure with lag, motion blur, vignetting, shot and read noise, JPEG.

The realistic sensor profile turns these on; the ideal one leaves the rendered ground as it is (times a gain,
plus 2 gray levels of read noise). Exposure is the camera's own loop: exposure time first, analog gain once
the time is at its ceiling, chasing the scene's brightness with a first-order lag in log brightness, so a
brightness step is seen whole and then corrected over `auto_exposure_tau_s`, a blackout leaves the next frames
overexposed, and a dark scene costs longer exposures (more blur) and gain (more noise).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from hal.simparams import CameraParams

MIN_SCENE = 0.01  # the darkest scene the exposure loop meters (a blackout)


class AutoExposure:
    """(exposure time, analog gain) of each frame from the scene's brightness (1 = the nominal scene)."""

    def __init__(self, params: CameraParams) -> None:
        self.params = params
        self.nominal_s = params.exposure_s or 0.0
        self.tau_s = params.auto_exposure_tau_s or 0.0
        self._log_boost = 0.0  # log of (exposure / nominal) * gain the loop has settled on

    @property
    def active(self) -> bool:
        return self.tau_s > 0.0 and self.nominal_s > 0.0

    def step(self, scene: float, dt_s: float) -> tuple[float, float, float]:
        """(exposure_s, analog_gain, boost) for this frame; boost = (exposure / nominal) * gain."""
        if not self.active:
            return self.nominal_s, 1.0, 1.0
        p = self.params
        target = -math.log(max(scene, MIN_SCENE))
        self._log_boost += (1.0 - math.exp(-dt_s / self.tau_s)) * (target - self._log_boost)
        wanted = math.exp(self._log_boost)
        exposure = min(max(self.nominal_s * wanted, p.exposure_min_s), p.exposure_max_s)
        gain = min(max(wanted * self.nominal_s / exposure, 1.0), p.gain_max)
        return exposure, gain, exposure / self.nominal_s * gain


def blur_kernel(blur_px: tuple[float, float]) -> np.ndarray | None:
    """A normalised line kernel along the image motion during the exposure, None under half a pixel."""
    du, dv = blur_px
    length = math.hypot(du, dv)
    if length < 0.5:
        return None
    length = min(length, 30.0)
    half = int(math.ceil(length / 2.0))
    kernel = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    taps = max(2, int(math.ceil(2.0 * length)) + 1)
    ux, uy = du / math.hypot(du, dv), dv / math.hypot(du, dv)
    for s in np.linspace(-0.5 * length, 0.5 * length, taps):
        x, y = half + s * ux, half + s * uy
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        for xx, yy, w in ((x0, y0, (1 - fx) * (1 - fy)), (x0 + 1, y0, fx * (1 - fy)),
                          (x0, y0 + 1, (1 - fx) * fy), (x0 + 1, y0 + 1, fx * fy)):
            if 0 <= xx <= 2 * half and 0 <= yy <= 2 * half:
                kernel[yy, xx] += w
    return kernel / kernel.sum()


def vignette_map(params: CameraParams) -> np.ndarray:
    """Relative illumination of each pixel: 1 at the centre, 1 - vignetting at the horizontal edge, quadratic."""
    h, w = params.height, params.width
    u, v = np.meshgrid(np.arange(w, dtype=np.float32) - (w - 1) / 2.0, np.arange(h, dtype=np.float32) - (h - 1) / 2.0)
    r2 = (u * u + v * v) / (0.5 * w) ** 2
    return np.clip(1.0 - (params.vignetting or 0.0) * r2, 0.1, 1.0).astype(np.float32)


class SensorImage:
    """The realistic sensor's pipeline from the rendered radiance (uint8) to the frame it delivers."""

    def __init__(self, params: CameraParams, normal_table: np.ndarray) -> None:
        self.params = params
        self.vignette = vignette_map(params)
        self._normal = normal_table  # N(0, 1) float32, larger than a frame: windows of it are each frame's noise

    def form(self, radiance: np.ndarray, gain: float, analog_gain: float, blur_px: tuple[float, float],
             window: tuple[slice, slice]) -> np.ndarray:
        p = self.params
        kernel = blur_kernel(blur_px)
        if kernel is not None:
            radiance = cv2.filter2D(radiance, -1, kernel, borderType=cv2.BORDER_REPLICATE)
        signal = radiance.astype(np.float32)
        signal *= self.vignette * np.float32(gain)
        np.minimum(signal, 255.0, out=signal)  # the pixel saturates before the noise
        noise_var = np.float32((p.noise_std * analog_gain) ** 2)
        if p.full_well_e:
            noise_var = noise_var + signal * np.float32(255.0 * analog_gain / p.full_well_e)
        signal += np.sqrt(noise_var) * self._normal[window]
        image = np.clip(signal, 0.0, 255.0).astype(np.uint8)
        if p.jpeg_quality:
            ok, data = cv2.imencode(".jpg", image, (cv2.IMWRITE_JPEG_QUALITY, int(p.jpeg_quality)))
            image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if ok else image
        return image
