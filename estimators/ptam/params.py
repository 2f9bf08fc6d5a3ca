"""Parameters of the PTAM estimator, as named in a mission's `estimator.params` (SI units in names)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hal.ranges import above, check_ranges, closed

MAPPING_MODES = ("auto", "deterministic", "deterministic_process", "process")


@dataclass(frozen=True)
class PtamParams:
    """Everything defaulted; the defaults are the simulation's (known start) and suit a live flight."""

    map_path: str = field(default="", metadata={"file": True, "builtin": ("",)})
    """Stored map to take off from: its directory or its `map.json` (relative to the mission file)."""
    save_map_path: str = ""  # write the map here on close (directory), "" to not save
    start_xy_m: tuple[float, float] = (0.0, 0.0)  # where the vehicle starts, in I
    start_yaw_rad: float = 0.0
    start_height_m: float = 0.08  # body origin above the ground at the start (on the landing gear)
    known_height_m: float = 0.0  # without an IMU: camera height at the first bootstrap frame (0: unknown)
    use_imu: bool = True
    onboard_tilt_tau_s: float = 2.0  # the strapdown's tilt follows the autopilot's at this time constant (0: gyro only)
    ground_check: bool = True  # the bootstrap's points must lie on the ground the vehicle started from
    process_every_n_frames: int = 1  # 1: every camera frame (30 Hz in simulation)
    max_tracked_points: int = 200
    mapping_mode: str = "auto"
    """"deterministic" (jobs inline at defined frames: a seed reproduces a flight), "deterministic_process"
    (the same jobs and frames, computed in a mapper process: the same flight, on a second core), "process"
    (a mapper process: never delays a frame, not reproducible), or "auto": process on a live (wall-clock)
    backend, deterministic in simulation."""
    mapping_latency_frames: int = 3
    keyframe_min_coverage: float = 0.75  # no keyframe while projected map points cover this share of the view
    keyframe_min_distance_ratio: float = 0.12  # distance to the nearest keyframe over the scene depth
    keyframe_depth_ratio: float = 1.3  # ... or this change of scene depth against the nearest keyframe
    keyframe_min_gap_frames: int = 4
    keyframe_min_texture: float = 0.9  # share of the image textured (occlusion guard)
    max_keyframes: int = 300
    bootstrap_attempts: int = 10
    min_tracking_height_m: float = 0.12  # camera height below which poses are not trusted (IMU-anchored)
    height_known_std_m: float = 0.1  # ... said by the EKF only while its height std is under this (lost: it drifts)
    max_prediction_error_m: float = 0.15  # visual pose this far from the inertial prediction: not GOOD
    max_prediction_error_deg: float = 5.0
    initial_scale_std: float = 0.02  # of the bootstrap's metric scale (the ground under the INS height, or a stored map)
    metric_scale_std: float = 0.05  # "no_metric_scale" while the scale std is above this
    scale_ekf: bool = True
    scale_excitation: bool = True  # ask the executive to bob the first hover and measure the scale from it
    realign_window_s: float = 1.5
    max_realign_deg: float = 4.0
    relocalise_every_n_frames: int = 1

    def validate(self) -> None:
        if self.mapping_mode not in MAPPING_MODES:
            raise ValueError(f"mapping_mode: must be one of {', '.join(MAPPING_MODES)}, got {self.mapping_mode!r}")
        check_ranges(self, PTAM_RANGES)


PTAM_RANGES = {
    "start_xy_m": closed(-1000.0, 1000.0), "start_yaw_rad": closed(-2 * math.pi, 2 * math.pi),
    "start_height_m": closed(0.0, 100.0), "known_height_m": closed(0.0, 100.0),
    "onboard_tilt_tau_s": closed(0.0, 1000.0),
    "process_every_n_frames": closed(1, 100), "max_tracked_points": closed(1, 10_000),
    "mapping_latency_frames": closed(1, 100), "keyframe_min_gap_frames": closed(1, 1000),
    "max_keyframes": closed(1, 100_000), "bootstrap_attempts": closed(1, 1000), "relocalise_every_n_frames": closed(1, 1000),
    "keyframe_min_coverage": closed(0.0, 1.0), "keyframe_min_texture": closed(0.0, 1.0),
    "keyframe_min_distance_ratio": above(0.0, 10.0), "keyframe_depth_ratio": above(1.0, 10.0),
    "min_tracking_height_m": closed(0.0, 10.0), "height_known_std_m": above(0.0, 10.0),
    "max_prediction_error_m": above(0.0, 10.0),
    "max_prediction_error_deg": above(0.0, 180.0), "initial_scale_std": closed(0.0, 1.0),
    "metric_scale_std": above(0.0, 1.0), "realign_window_s": above(0.0, 60.0), "max_realign_deg": above(0.0, 90.0),
}
