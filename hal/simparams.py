"""What a simulated world is made of, as mission parameters: physics, IMU, camera, wind, faults.

The sim backend's `backend.params` and the emulators' `emulator.sim` (the AscTec pty device and
the MAVLink vehicle fly the simulator's physics) are these dataclasses. They live outside
`hal/sim/` so that a protocol backend's parameters can be read, checked and defaulted on real
hardware without loading the simulator.

Faults follow ArduPilot's SIM_* habit of named simulator parameters. Timed faults act in
[start_s, start_s + duration_s); region faults paint the ground, for the whole flight or, given a
start or a duration, only in their time window (a tarp laid down, a glare patch: the texture goes
and comes back under a vehicle that has mapped it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from hal.frames import so3_exp
from hal.ranges import above, between, check_range, check_ranges, closed
from hal.types import CameraCalibration

TIMED_KINDS = ("camera_blackout", "occlusion", "brightness", "imu_bias_step", "link_drop", "gusts")
REGION_KINDS = ("textureless_region", "checker_region")
FAULT_KINDS = TIMED_KINDS + REGION_KINDS


@dataclass(frozen=True)
class FaultSpec:
    """One fault. Fields that a kind does not use are ignored; the ones it needs are checked."""

    kind: str
    start_s: float = 0.0
    duration_s: float = math.inf
    fraction: float = 0.5  # occlusion: share of the image covered (from the left edge)
    gain: float = 0.5  # brightness: multiplier on the exposure
    accel_bias_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)  # imu_bias_step
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # imu_bias_step
    gust_std_m_s: float = 1.0  # gusts: gust strength while active
    region_m: tuple[float, float, float, float] | None = None  # x_min, y_min, x_max, y_max
    cell_m: float = 0.1  # checker_region cell size

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"kind: unknown fault {self.kind!r}; known: {', '.join(FAULT_KINDS)}")
        check_ranges(self, FAULT_RANGES)
        if not (math.isinf(self.duration_s) and self.duration_s > 0):  # left out: the whole flight
            check_range("duration_s", self.duration_s, FAULT_DURATION_S)
        if self.kind in REGION_KINDS:
            if self.region_m is None:
                raise ValueError(f"region_m: {self.kind} needs [x_min, y_min, x_max, y_max]")
            x0, y0, x1, y1 = self.region_m
            if not (x1 > x0 and y1 > y0):
                raise ValueError(f"region_m: needs x_max > x_min and y_max > y_min, got {list(self.region_m)}")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s

    @property
    def permanent(self) -> bool:
        """In force for the whole flight (no start time, no duration)."""
        return self.start_s == 0.0 and math.isinf(self.duration_s)


FAULT_RANGES = {
    "start_s": closed(0.0, 86400.0),
    "fraction": between(0.0, 1.0),
    "gain": above(0.0, 100.0),
    "accel_bias_m_s2": closed(-10.0, 10.0),
    "gyro_bias_rad_s": closed(-1.0, 1.0),
    "gust_std_m_s": closed(0.0, 10.0),
    "region_m": closed(-1000.0, 1000.0),
    "cell_m": closed(0.01, 100.0),
}
FAULT_DURATION_S = above(0.0, 86400.0)


R_HC_DOWN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Camera axes in the body frame: image x along body +y, image y along body -x, optical axis down."""


CAMERA_PROFILES: dict[str, dict[str, object]] = {
    "realistic": {"lens": "fisheye", "time_offset_s": 0.003, "time_offset_calibrated_s": 0.0027,
                  "mount_error_rad": (0.003, -0.002, 0.004),
                  "exposure_s": 0.004, "auto_exposure_tau_s": 0.3, "vignetting": 0.3, "full_well_e": 6000.0,
                  "sees_clutter": True},
    "ideal": {"lens": "pinhole", "time_offset_s": 0.0, "time_offset_calibrated_s": 0.0,
              "mount_error_rad": (0.0, 0.0, 0.0),
              "exposure_s": 0.0, "auto_exposure_tau_s": 0.0, "vignetting": 0.0, "full_well_e": 0.0,
              "sees_clutter": False},
}
LENSES = {"pinhole": 100.0, "fisheye": 150.0}  # each lens and its horizontal field of view when left out (deg)
LENS_MAX_FOV_DEG = {"pinhole": 170.0, "fisheye": 200.0}


@dataclass(frozen=True)
class CameraParams:
    """Simulated camera: 752 x 480 global shutter (the paper's uEye) behind a pinhole lens or an equidistant
    fisheye (the paper's 150-190 deg lenses; r = f theta_d with `fisheye_k` = k1..k4, as OpenCV's fisheye).

    The calibration the estimator gets is the nominal mount; the true one is off by `mount_error_rad` (roll,
    pitch, yaw about the camera's axes). A frame's stamp is `time_offset_s` after the end of its exposure
    (the driver reports the exposure time); the calibration says `time_offset_calibrated_s`. A figure
    left out is the sensor profile's (`CAMERA_PROFILES`); the field of view left out is the lens's (`LENSES`).
    """

    rate_hz: float = 30.0
    width: int = 752
    height: int = 480
    lens: str | None = None
    hfov_deg: float | None = None
    fisheye_k: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    noise_std: float = 2.0  # gray levels
    mount_offset_H_m: tuple[float, float, float] = (0.0, 0.0, 0.05)  # camera below the body origin
    illumination_amplitude: float = 0.08  # slow brightness change, fraction of gain
    illumination_period_s: float = 23.0
    time_offset_s: float | None = None
    time_offset_calibrated_s: float | None = None
    mount_error_rad: tuple[float, float, float] | None = None
    exposure_s: float | None = None  # at the nominal scene brightness; 0 is an instant (no motion blur)
    auto_exposure_tau_s: float | None = None  # lag of the exposure loop; 0 is no loop (fixed exposure)
    exposure_min_s: float = 0.0001
    exposure_max_s: float = 0.012  # the loop's exposure ceiling; darker scenes then take analog gain
    gain_max: float = 4.0
    vignetting: float | None = None  # brightness lost at the horizontal image edge (quadratic in radius)
    full_well_e: float | None = None  # electrons at gray 255: shot noise; 0 is none
    jpeg_quality: int = 0  # 1..100 compresses every frame; 0 is raw
    sees_clutter: bool | None = None  # the walls' faces and the boxes are in the images (`hal.sim.scene`), not just the ground

    def validate(self) -> None:
        check_ranges(self, CAMERA_RANGES)
        if self.exposure_min_s > self.exposure_max_s:
            raise ValueError("exposure_min_s: must be <= exposure_max_s")
        if self.lens is not None and self.lens not in LENSES:
            raise ValueError(f"lens: must be one of {', '.join(LENSES)}, got {self.lens!r}")
        lens = self.lens or "pinhole"
        if self.hfov_deg is not None and not 0.0 < self.hfov_deg < LENS_MAX_FOV_DEG[lens]:
            raise ValueError(f"hfov_deg: must be in (0, {LENS_MAX_FOV_DEG[lens]:g}) for a {lens} lens, "
                             f"got {self.hfov_deg:g}")

    def resolved(self, profile: str) -> "CameraParams":
        """These parameters with every figure left out taken from the sensor profile (and the lens)."""
        figures = {k: v for k, v in CAMERA_PROFILES[profile].items() if getattr(self, k) is None}
        resolved = replace(self, **figures)
        if resolved.hfov_deg is None:
            resolved = replace(resolved, hfov_deg=LENSES[resolved.lens or "pinhole"])
        return resolved

    def calibration(self) -> CameraCalibration:
        """What the estimator is told: the lens's intrinsics and the nominal mount (needs resolved parameters)."""
        half = math.radians(self.hfov_deg or LENSES["pinhole"]) / 2.0
        common = dict(width=self.width, height=self.height, cx=(self.width - 1) / 2.0, cy=(self.height - 1) / 2.0,
                      R_HC=tuple(tuple(float(v) for v in row) for row in R_HC_DOWN),
                      t_H_cam_m=tuple(float(v) for v in self.mount_offset_H_m),
                      time_offset_s=float(self.time_offset_calibrated_s or 0.0))
        if self.lens == "fisheye":
            k1, k2, k3, k4 = self.fisheye_k
            t2 = half * half
            fx = (self.width / 2.0) / (half * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))))
            return CameraCalibration(fx=fx, fy=fx, distortion=tuple(self.fisheye_k), distortion_model="equidistant",
                                     **common)
        fx = (self.width / 2.0) / math.tan(half)
        return CameraCalibration(fx=fx, fy=fx, **common)

    @property
    def formed(self) -> bool:
        """Whether frames go through the realistic image formation (`hal.sim.imaging`)."""
        return bool(self.exposure_s or self.vignetting or self.full_well_e or self.jpeg_quality)

    def true_R_HC(self) -> np.ndarray:
        """The mount as built: the nominal R_HC turned by the mount error about the camera's own axes."""
        roll, pitch, yaw = self.mount_error_rad or (0.0, 0.0, 0.0)
        return R_HC_DOWN @ so3_exp(np.array([roll, pitch, yaw]))


CAMERA_RANGES = {
    "rate_hz": above(0.0, 240.0),
    "width": closed(64, 4096),
    "height": closed(64, 4096),
    "fisheye_k": closed(-1.0, 1.0),
    "noise_std": closed(0.0, 100.0),
    "mount_offset_H_m": closed(-1.0, 1.0),
    "illumination_amplitude": closed(0.0, 0.9),
    "illumination_period_s": above(0.0, 3600.0),
    "time_offset_s": closed(0.0, 0.1),
    "time_offset_calibrated_s": closed(0.0, 0.1),
    "mount_error_rad": closed(-0.1, 0.1),
    "exposure_s": closed(0.0, 0.1),
    "auto_exposure_tau_s": closed(0.0, 10.0),
    "exposure_min_s": above(0.0, 0.1),
    "exposure_max_s": above(0.0, 0.1),
    "gain_max": closed(1.0, 64.0),
    "vignetting": closed(0.0, 0.9),
    "full_well_e": closed(0.0, 1e6),
    "jpeg_quality": closed(0, 100),
}


@dataclass(frozen=True)
class PhysicsParams:
    """Simulator truths that the controller does not model."""

    drag_n_s_m: float = 0.30  # linear drag coefficient, N per m/s of airspeed
    tilt_trim_error_rad: tuple[float, float] = (0.010, -0.008)  # onboard level calibration error (roll, pitch)
    gear_height_m: float = 0.08  # body origin above ground when resting on the landing gear
    crash_speed_m_s: float = 1.0  # touchdown faster than this is a crash
    crash_tilt_rad: float = 0.6  # touchdown more tilted than this is a crash
    collision_radius_m: float = 0.30  # vehicle sphere for wall collisions
    battery_cells: int = 3
    battery_capacity_wh: float = 66.0
    battery_soc_initial: float = 0.8
    battery_internal_ohm: float = 0.03
    power_per_thrust15_w: float = 4.2  # electrical power = k * T^1.5 (about 170 W at hover)
    thrust_voltage_exponent: float = 2.0  # thrust ~ rpm^2 ~ V^2 at a fixed command
    thrust_calibration_v: float = 11.7  # the voltage at which T = T* exactly

    def validate(self) -> None:
        check_ranges(self, PHYSICS_RANGES)


PHYSICS_RANGES = {
    "drag_n_s_m": closed(0.0, 10.0),
    "tilt_trim_error_rad": closed(-0.2, 0.2),
    "gear_height_m": closed(0.0, 1.0),
    "crash_speed_m_s": above(0.0, 20.0),
    "crash_tilt_rad": above(0.0, 1.5),
    "collision_radius_m": closed(0.05, 5.0),
    "battery_cells": closed(1, 12),
    "battery_capacity_wh": above(0.0, 1000.0),
    "battery_soc_initial": above(0.0, 1.0),
    "battery_internal_ohm": closed(0.0, 1.0),
    "power_per_thrust15_w": closed(0.0, 100.0),
    "thrust_voltage_exponent": closed(0.0, 4.0),
    "thrust_calibration_v": above(0.0, 100.0),
}


SENSOR_PROFILES = ("realistic", "ideal")
"""`sensors: realistic` is a real quadrotor's IMU (ADIS16448 figures as in EuRoC/Kalibr, rotor vibration, an
uncalibrated camera-IMU time offset and mount error); `ideal` is the clean sensors the first builds flew."""

IMU_PROFILES: dict[str, dict[str, float]] = {
    "realistic": {"accel_noise_density": 2.0e-3, "gyro_noise_density": 1.7e-4, "accel_bias_walk": 3.0e-3,
                  "gyro_bias_walk": 1.9e-5, "vibration_m_s2": 0.3, "vibration_rad_s": 0.01},
    "ideal": {"accel_noise_density": 3.0e-3, "gyro_noise_density": 3.0e-4, "accel_bias_walk": 1.0e-4,
              "gyro_bias_walk": 2.0e-5, "vibration_m_s2": 0.0, "vibration_rad_s": 0.0},
}


@dataclass(frozen=True)
class ImuParams:
    """MEMS IMU at 200 Hz: white noise densities, bias random walks (continuous-time) and rotor vibration.

    A figure left out is the sensor profile's (`IMU_PROFILES`); `SimParams.resolved` fills it in.
    """

    rate_hz: float = 200.0
    accel_noise_density: float | None = None  # m/s^2/sqrt(Hz)
    gyro_noise_density: float | None = None  # rad/s/sqrt(Hz)
    accel_bias_walk: float | None = None  # m/s^3/sqrt(Hz)
    gyro_bias_walk: float | None = None  # rad/s^2/sqrt(Hz)
    vibration_m_s2: float | None = None  # rotor vibration in the sampled accelerometer, RMS per axis at hover thrust
    vibration_rad_s: float | None = None  # the same in the gyro
    rotor_hz: float = 95.0  # rotor rate at hover thrust (it grows with sqrt(thrust)); sampled at 200 Hz it aliases
    attitude_rate_hz: float = 100.0  # onboard attitude estimate output rate
    attitude_noise_rad: float = 0.003
    yaw_drift_rad_s: float = 0.0005  # the onboard yaw estimate integrates gyro drift

    def validate(self) -> None:
        check_ranges(self, IMU_RANGES)

    def resolved(self, profile: str) -> "ImuParams":
        """These parameters with every figure left out taken from the sensor profile."""
        figures = {k: v for k, v in IMU_PROFILES[profile].items() if getattr(self, k) is None}
        return replace(self, **figures)


IMU_RANGES = {
    "rate_hz": above(0.0, 2000.0),
    "accel_noise_density": closed(0.0, 1.0),
    "gyro_noise_density": closed(0.0, 1.0),
    "accel_bias_walk": closed(0.0, 1.0),
    "gyro_bias_walk": closed(0.0, 1.0),
    "vibration_m_s2": closed(0.0, 20.0),
    "vibration_rad_s": closed(0.0, 2.0),
    "rotor_hz": above(0.0, 1000.0),
    "attitude_rate_hz": above(0.0, 1000.0),
    "attitude_noise_rad": closed(0.0, 0.5),
    "yaw_drift_rad_s": closed(0.0, 0.1),
}


@dataclass(frozen=True)
class WindParams:
    """Constant wind plus first-order Gauss-Markov gusts per axis."""

    mean_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.3
    gust_tau_s: float = 1.5

    def validate(self) -> None:
        check_ranges(self, WIND_RANGES)


WIND_RANGES = {"mean_m_s": closed(-20.0, 20.0), "gust_std_m_s": closed(0.0, 10.0), "gust_tau_s": above(0.0, 600.0)}


@dataclass(frozen=True)
class BaroParams:
    """A MEMS barometer (MS5611 class, as on the Pelican's board) read as pressure altitude."""

    rate_hz: float = 50.0
    noise_m: float = 0.08  # white, per sample
    drift_m_sqrt_s: float = 0.003  # random walk of the reference (weather, temperature)
    reference_altitude_m: float = 430.0  # the altitude it reads at the start (only changes mean something)

    def validate(self) -> None:
        check_ranges(self, {"rate_hz": above(0.0, 1000.0), "noise_m": closed(0.0, 10.0),
                            "drift_m_sqrt_s": closed(0.0, 1.0), "reference_altitude_m": closed(-500.0, 9000.0)})


@dataclass(frozen=True)
class AutopilotParams:
    """What the onboard autopilot does when the offboard commands stop: level attitude holding its height on its
    barometric climb rate at once, a descent after `offboard_loss_s` (PX4's COM_OF_LOSS_T default, then its
    land mode without a position), a disarm after the landing."""

    command_timeout_s: float = 0.1  # an older command is replaced by level attitude holding height
    offboard_loss_s: float = 1.0  # no command for this long: the autopilot lands by itself
    loss_descent_m_s: float = 0.4
    auto_disarm_s: float = 1.0  # on the ground this long without commands: motors off

    def validate(self) -> None:
        check_ranges(self, {"command_timeout_s": above(0.0, 10.0), "offboard_loss_s": above(0.0, 600.0),
                            "loss_descent_m_s": above(0.0, 2.0), "auto_disarm_s": above(0.0, 60.0)})
        if self.offboard_loss_s < self.command_timeout_s:
            raise ValueError("offboard_loss_s: must be >= command_timeout_s")


@dataclass(frozen=True)
class SimParams:
    """Backend parameters of the simulator, as named in a mission's `backend.params`."""

    physics_rate_hz: float = 600.0
    sensors: str = "realistic"  # realistic | ideal: the profile every IMU and camera figure left out comes from
    realtime: bool = False
    start_xy_m: tuple[float, float] = (0.0, 0.0)
    start_height_m: float = 0.0  # > 0 starts airborne (tests), 0 on the landing gear
    start_yaw_rad: float = 0.0
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    imu: ImuParams = field(default_factory=ImuParams)
    camera: CameraParams = field(default_factory=CameraParams)
    wind: WindParams = field(default_factory=WindParams)
    faults: tuple[FaultSpec, ...] = ()
    truth_history_s: float = 3.0  # how far back the evaluation channel can answer `at(t)`
    baro: BaroParams = field(default_factory=BaroParams)
    autopilot: AutopilotParams = field(default_factory=AutopilotParams)

    def validate(self) -> None:
        """Raise ValueError naming the first bad field (nested sections prefixed: "imu.rate_hz: ...")."""
        check_ranges(self, SIM_RANGES)
        if self.sensors not in SENSOR_PROFILES:
            raise ValueError(f"sensors: must be one of {', '.join(SENSOR_PROFILES)}, got {self.sensors!r}")
        if len(self.faults) > MAX_FAULTS:
            raise ValueError(f"faults: at most {MAX_FAULTS} faults, got {len(self.faults)}")
        for name in ("physics", "imu", "camera", "wind", "baro", "autopilot"):
            try:
                getattr(self, name).validate()
            except ValueError as exc:
                raise ValueError(f"{name}.{exc}") from None
        rates = {"imu.rate_hz": self.imu.rate_hz, "camera.rate_hz": self.camera.rate_hz,
                 "imu.attitude_rate_hz": self.imu.attitude_rate_hz, "baro.rate_hz": self.baro.rate_hz}
        for name, rate in rates.items():
            if rate > self.physics_rate_hz:
                raise ValueError(f"{name}: {rate:g} exceeds physics_rate_hz {self.physics_rate_hz:g}")

    def resolved(self) -> "SimParams":
        """These parameters with every sensor figure left out taken from the `sensors` profile (validated first)."""
        self.validate()
        return replace(self, imu=self.imu.resolved(self.sensors), camera=self.camera.resolved(self.sensors))


SIM_RANGES = {
    "physics_rate_hz": closed(500.0, 5000.0),  # >= 500 Hz for RK4 accuracy
    "start_xy_m": closed(-1000.0, 1000.0),
    "start_height_m": closed(0.0, 100.0),
    "start_yaw_rad": closed(-2 * math.pi, 2 * math.pi),
    "truth_history_s": above(0.0, 60.0),
}
MAX_FAULTS = 64
