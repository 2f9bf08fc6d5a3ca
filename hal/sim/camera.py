"""Downward global-shutter camera rendered from the ground plane: a pinhole by one homography, a fisheye
ray by ray (`hal.sim.lens`).

Pixel coordinates follow OpenCV (pixel centre (0, 0) at coordinate 0), so cx = (w - 1) / 2. `SimCamera` is the
simulator's camera: frames are queued at capture and rendered from that instant's pose only when
someone looks, over the ground with the mission's fault regions painted in.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from hal.frames import R_IH
from hal.sim.faults import FaultSchedule
from hal.sim.ground import GroundTexture, ground_texture
from hal.sim.imaging import AutoExposure, SensorImage
from hal.sim.lens import MAX_THETA_RAD, fisheye_project, fisheye_raster, fisheye_rays
from hal.sim.scene import Scene, SceneRays, draw_scene, pinhole_rays, scene_for
from hal.sim.sensors import body_rates
from hal.simparams import REGION_KINDS, CameraParams, FaultSpec
from hal.types import CameraCalibration, CameraFrame
from hal.world import GroundRegion, GroundSpec, World


@dataclass(frozen=True)
class Exposure:
    """Everything about one capture other than the pose: brightness, occlusion, blackout, noise offset."""

    gain: float
    occluded_fraction: float
    blackout: bool
    noise_dx: int
    noise_dy: int
    analog_gain: float = 1.0
    blur_px: tuple[float, float] = (0.0, 0.0)  # the image's motion at its centre during the exposure


class CameraRenderer:
    """Renders 8-bit frames of the ground for a camera pose; cost ~1 ms a frame."""

    NOISE_MARGIN = 64

    def __init__(self, params: CameraParams, ground: GroundTexture, seed: int, scene: Scene | None = None) -> None:
        self.params = params
        self.ground = ground
        self.calibration = params.calibration()
        self.K = self.calibration.K
        self.fisheye = fisheye_raster(self.calibration) if self.calibration.distortion_model == "equidistant" else None
        self.scene = scene if scene else None
        self.scene_rays = scene_rays(self.calibration) if self.scene is not None else None
        rng = np.random.default_rng([seed, 0xCA3])
        shape = (params.height + self.NOISE_MARGIN, params.width + self.NOISE_MARGIN)
        noise = rng.normal(0.0, params.noise_std, shape)
        self._noise_pos = np.clip(noise, 0, 255).astype(np.uint8)
        self._noise_neg = np.clip(-noise, 0, 255).astype(np.uint8)
        self.sensor = SensorImage(params, rng.standard_normal(shape, np.float32)) if params.formed else None

    def homography(self, R_CI: np.ndarray, p_C_I: np.ndarray, level: int) -> np.ndarray:
        """Image-from-texture homography for a camera at p_C_I (inertial) with rotation R_CI."""
        H_img_world = self.K @ np.column_stack((R_CI[:, 0], R_CI[:, 1], -R_CI @ p_C_I))
        return H_img_world @ self.ground.world_from_texture(level)

    def render(self, R_CI: np.ndarray, p_C_I: np.ndarray, exposure: Exposure) -> np.ndarray:
        """One grayscale frame (height x width, uint8)."""
        p = self.params
        if exposure.blackout:
            image = np.zeros((p.height, p.width), np.uint8)
        elif self.fisheye is not None:
            image = self._render_fisheye(R_CI, p_C_I)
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
        if self.scene is not None and not exposure.blackout:
            draw_scene(image, self.scene, self.scene_rays, R_CI, p_C_I)
        window = (slice(exposure.noise_dy, exposure.noise_dy + p.height),
                  slice(exposure.noise_dx, exposure.noise_dx + p.width))
        if self.sensor is not None:
            if not exposure.blackout:
                _occlude(image, exposure.occluded_fraction)
            return self.sensor.form(image, exposure.gain, exposure.analog_gain, exposure.blur_px, window)
        if not exposure.blackout:
            if exposure.gain != 1.0:
                cv2.convertScaleAbs(image, dst=image, alpha=exposure.gain)
            _occlude(image, exposure.occluded_fraction)
        cv2.add(image, self._noise_pos[window], dst=image)  # in place: one fresh frame buffer, no temporaries
        return cv2.subtract(image, self._noise_neg[window], dst=image)

    def _render_fisheye(self, R_CI: np.ndarray, p_C_I: np.ndarray) -> np.ndarray:
        if p_C_I[2] >= 0.0:
            return np.zeros((self.params.height, self.params.width), np.uint8)
        ray_from_ground = np.column_stack((R_CI[:, 0], R_CI[:, 1], -R_CI @ p_C_I))
        ground_from_ray = np.linalg.inv(ray_from_ground)
        tilt = max(float(R_CI[2, 2]), 0.2)  # the optical axis's cosine to the vertical
        base = self.ground.level_for(-p_C_I[2] / tilt / self.calibration.fx)
        A = [np.linalg.inv(self.ground.world_from_texture(level)) @ ground_from_ray
             for level in range(len(self.ground.levels))]
        return self.fisheye.render(self.ground.levels, base, A)


@functools.lru_cache(maxsize=4)
def scene_rays(cal: CameraCalibration) -> SceneRays:
    """Every pixel's ray of a calibration (the fisheye's unprojection, or the pinhole's K^-1), built once."""
    if cal.distortion_model == "equidistant":
        theta, xy = fisheye_rays(cal)
        rays = np.column_stack((xy, np.ones(len(xy))))
        rays[theta >= MAX_THETA_RAD] = np.nan
        return SceneRays(rays, (cal.height, cal.width), cal.fx, functools.partial(fisheye_project, cal))
    K = cal.K

    def project(X_C: np.ndarray) -> np.ndarray:
        z = np.maximum(X_C[:, 2:3], 1e-9)
        return np.clip(X_C[:, :2] / z, -1e4, 1e4) * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])

    return SceneRays(pinhole_rays(K, cal.width, cal.height), (cal.height, cal.width), cal.fx, project)


class SimCamera:
    """The simulator's downward camera: capture schedule state, exposure faults, lazily rendered frames."""

    def __init__(self, params: CameraParams, world: World, faults: tuple[FaultSpec, ...],
                 rng: np.random.Generator, seed: int) -> None:
        self.params = params
        self.scene = scene_for(world) if params.sees_clutter else None  # walls and boxes, or the ground alone
        ground = world.ground
        self.seed = seed
        self.calibration: CameraCalibration = params.calibration()
        self._R_HC = params.true_R_HC()
        regions = [f for f in faults if f.kind in REGION_KINDS]
        self._ground_spec = _with_fault_regions(ground, [f for f in regions if f.permanent])
        self._timed_regions = tuple(f for f in regions if not f.permanent)
        self._ground: GroundTexture | None = None
        self._renderers: dict[tuple[int, ...], CameraRenderer] = {}  # by the timed regions painted in
        self._rng = rng
        self._seq = 0
        self._auto_exposure = AutoExposure(params)

    def ground(self) -> GroundTexture:
        """The ground raster (built on first use: only rendering needs it)."""
        if self._ground is None:
            self._ground = ground_texture(self._ground_spec)
        return self._ground

    def pose(self, euler: np.ndarray, r_I: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_IC, p_C_I) of the camera for a body attitude and position."""
        R = R_IH(float(euler[0]), float(euler[1]), float(euler[2]))
        return R @ self._R_HC, np.asarray(r_I, float) + R @ np.asarray(self.params.mount_offset_H_m)

    def capture(self, t: float, s: list[float], yaw_rate: float, faults: FaultSchedule) -> CameraFrame:
        """A frame stamped t of body state s (yawing at yaw_rate); its pixels are rendered only if someone looks,
        from the state mid-exposure, `time_offset_s` before the stamp, extrapolated at s's rates."""
        cam = self.params
        gain = 1.0 + cam.illumination_amplitude * math.sin(2.0 * math.pi * t / cam.illumination_period_s)
        for f in faults.active("brightness", t):
            gain *= f.gain
        occluded = max((f.fraction for f in faults.active("occlusion", t)), default=0.0)
        margin = CameraRenderer.NOISE_MARGIN
        dx, dy = (int(v) for v in self._rng.integers(0, margin, 2))
        blackout = faults.any_active("camera_blackout", t)
        scene = 0.0 if blackout else gain * (1.0 - occluded) + 0.1 * occluded
        exposure_s, analog_gain, boost = self._auto_exposure.step(scene, 1.0 / cam.rate_hz)
        back = -((cam.time_offset_s or 0.0) + 0.5 * exposure_s)  # the stamp is late; the image is mid-exposure's
        pose = (s[6] + back * s[7], s[8] + back * s[9], s[10] + back * yaw_rate,
                s[0] + back * s[3], s[1] + back * s[4], s[2] + back * s[5])
        blur = self._blur_px(pose, s, yaw_rate, exposure_s) if exposure_s > 0.0 else (0.0, 0.0)
        exposure = Exposure(gain=gain * boost, occluded_fraction=occluded, blackout=blackout, noise_dx=dx,
                            noise_dy=dy, analog_gain=analog_gain, blur_px=blur)
        painted = tuple(i for i, f in enumerate(self._timed_regions) if f.active(t))
        frame = CameraFrame(t, self._seq, cam.width, cam.height, render=lambda: self._render(pose, exposure, painted),
                            exposure_s=exposure_s)
        self._seq += 1
        return frame

    def _blur_px(self, pose: tuple[float, ...], s: list[float], yaw_rate: float, exposure_s: float
                 ) -> tuple[float, float]:
        """How far the image centre moves in the exposure (pixels): -v/Z - w_y, -v_y/Z + w_x in the camera frame."""
        R_IC, p_C = self.pose(np.array(pose[0:3]), np.array(pose[3:6]))
        if p_C[2] >= 0.0 or R_IC[2, 2] <= 0.05:
            return 0.0, 0.0
        depth = -p_C[2] / R_IC[2, 2]
        v_C = R_IC.T @ np.array(s[3:6])
        w_C = self._R_HC.T @ np.array(body_rates(pose[0], pose[1], s[7], s[9], yaw_rate))
        f = self.calibration.fx * exposure_s
        return f * (-v_C[0] / depth - w_C[1]), f * (-v_C[1] / depth + w_C[0])

    def _render(self, pose: tuple[float, ...], exposure: Exposure, painted: tuple[int, ...] = ()) -> np.ndarray:
        renderer = self._renderers.get(painted)
        if renderer is None:
            ground = self.ground()
            if painted:
                extra = [self._timed_regions[i] for i in painted]
                ground = ground_texture(_with_fault_regions(self._ground_spec, extra))
            renderer = self._renderers[painted] = CameraRenderer(self.params, ground, self.seed, self.scene)
        R_IC, p_C = self.pose(np.array(pose[0:3]), np.array(pose[3:6]))
        return renderer.render(R_IC.T.copy(), p_C, exposure)


def _occlude(image: np.ndarray, fraction: float) -> None:
    """Cover the image's left `fraction` with a dark object (in place)."""
    if fraction > 0.0:
        image[:, :int(round(fraction * image.shape[1]))] = 12


def _with_fault_regions(ground: GroundSpec, faults: list[FaultSpec]) -> GroundSpec:
    regions = list(ground.regions)
    for f in faults:
        x0, y0, x1, y1 = f.region_m
        regions.append(GroundRegion(f.kind.removesuffix("_region"), x0, y0, x1, y1, f.cell_m))
    return replace(ground, regions=tuple(regions))
