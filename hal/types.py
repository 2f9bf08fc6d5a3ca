"""Messages that cross the vehicle boundary, in SI units and explicit frames.

Frames follow the paper's notation section: I is the inertial frame with z pointing
down (towards gravity), H the helicopter body frame (x forward, y right, z down),
C the camera frame (x right, y down in the image, z along the optical axis).
Angles are Tait-Bryan ZYX: R_IH = Rz(yaw) Ry(pitch) Rx(roll).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class ImuSample:
    """One IMU sample: specific force and angular rate in the body frame H."""

    t_s: float
    accel_H: tuple[float, float, float]  # specific force, m/s^2 (reads (0, 0, -g) at hover)
    gyro_H: tuple[float, float, float]  # body rates p, q, r in rad/s


@dataclass(frozen=True)
class BaroSample:
    """One barometer reading as pressure altitude: metres up above an arbitrary reference (the autopilot's
    own zero), so only its changes mean something; it drifts with the weather and the ground effect."""

    t_s: float
    altitude_m: float


@dataclass(frozen=True)
class AttitudeEstimate:
    """The onboard attitude estimate the autopilot reports (its own filter, not truth)."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


class CameraFrame:
    """A camera image with its capture timestamp.

    The pixels are produced on first access of `image` (and cached), so consumers
    that never look at images cost no rendering.
    """

    __slots__ = ("t_capture_s", "seq", "width", "height", "_render", "_image", "exposure_s")

    def __init__(self, t_capture_s: float, seq: int, width: int, height: int,
                 render: Callable[[], np.ndarray] | None = None,
                 image: np.ndarray | None = None, exposure_s: float = 0.0) -> None:
        if render is None and image is None:
            raise ValueError("CameraFrame needs either an image or a render function")
        self.t_capture_s = t_capture_s
        self.exposure_s = exposure_s  # the driver's exposure time: the image is an average over it
        self.seq = seq
        self.width = width
        self.height = height
        self._render = render
        self._image = image

    @property
    def image(self) -> np.ndarray:
        """Grayscale uint8 image of shape (height, width)."""
        if self._image is None:
            self._image = self._render()
            self._render = None
        return self._image

    @property
    def rendered(self) -> bool:
        """True once the pixels exist (for tests and benchmarks of lazy rendering)."""
        return self._image is not None

    def __repr__(self) -> str:
        return f"CameraFrame(t_capture_s={self.t_capture_s:.4f}, seq={self.seq}, {self.width}x{self.height})"


@dataclass(frozen=True)
class LinkHealth:
    """State of the command/telemetry link to the vehicle."""

    connected: bool
    last_rx_s: float  # time of the newest data received from the vehicle
    rx_errors: int = 0  # corrupted or rejected frames since start


@dataclass(frozen=True)
class SensorBatch:
    """Everything the vehicle produced since the previous read, oldest first."""

    t_s: float  # the backend clock when the batch was read
    imu: tuple[ImuSample, ...]
    frames: tuple[CameraFrame, ...]
    attitude: AttitudeEstimate | None  # newest onboard attitude estimate, if any arrived
    battery_v: float | None
    link: LinkHealth
    armed: bool
    baro: tuple[BaroSample, ...] = ()  # barometer readings, oldest first (none on backends without one)


@dataclass(frozen=True)
class AttitudeCommand:
    """One command for the onboard attitude controller (the paper's starred references)."""

    roll_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float
    thrust_n: float

    def __post_init__(self) -> None:
        for name in ("roll_rad", "pitch_rad", "yaw_rate_rad_s", "thrust_n"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"AttitudeCommand.{name} must be finite, got {value!r}")

    @staticmethod
    def idle() -> "AttitudeCommand":
        """Level attitude, no yaw rate, no thrust."""
        return AttitudeCommand(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class CommandLimits:
    """What the backend accepts; commands outside are clamped at the HAL edge."""

    max_tilt_rad: float
    max_yaw_rate_rad_s: float
    max_thrust_n: float


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics, lens distortion and the mount R_HC, t_H, in the EuRoC / Kalibr terms: a pinhole projection with
    `radial-tangential` distortion (k1, k2, p1, p2) or an `equidistant` fisheye (k1..k4: r = f theta_d, as OpenCV's
    fisheye and COLMAP's OPENCV_FISHEYE)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    R_HC: tuple[tuple[float, float, float], ...] = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    t_H_cam_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # camera centre in H
    distortion_model: str = "radial-tangential"  # or "equidistant"
    time_offset_s: float = 0.0  # camera-IMU: a frame's image is of (stamp - time_offset_s - exposure_s / 2)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class TruthState:
    """Ground truth of the simulated vehicle: only on the evaluation channel, never in SensorBatch."""

    t_s: float
    r_I: np.ndarray  # position, m (z down)
    v_I: np.ndarray  # velocity, m/s
    euler_rad: np.ndarray  # roll, pitch, yaw
    thrust_n: float  # the thrust actually produced
    on_ground: bool
    crashed: bool
    events: tuple[str, ...] = field(default_factory=tuple)

    @property
    def height_m(self) -> float:
        """Height above the ground plane z_I = 0."""
        return -float(self.r_I[2])
