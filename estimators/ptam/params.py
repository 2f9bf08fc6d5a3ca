"""Parameters of the PTAM estimator, as named in a mission's `estimator.params` (SI units in names)."""

from __future__ import annotations

from dataclasses import dataclass, field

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
    max_prediction_error_m: float = 0.15  # visual pose this far from the inertial prediction: not GOOD
    max_prediction_error_deg: float = 5.0
    initial_scale_std: float = 0.02  # of the bootstrap's metric scale (INS baseline or stored map)
    metric_scale_std: float = 0.05  # "no_metric_scale" while the scale std is above this
    scale_ekf: bool = True
    realign_window_s: float = 1.5
    max_realign_deg: float = 4.0
    relocalise_every_n_frames: int = 1

    def validate(self) -> None:
        if self.mapping_mode not in MAPPING_MODES:
            raise ValueError(f"mapping_mode: must be one of {', '.join(MAPPING_MODES)}, got {self.mapping_mode!r}")
        for name in ("process_every_n_frames", "max_tracked_points", "mapping_latency_frames",
                     "keyframe_min_gap_frames", "max_keyframes", "bootstrap_attempts", "relocalise_every_n_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        for name in ("start_height_m", "known_height_m", "min_tracking_height_m", "initial_scale_std"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("keyframe_min_coverage", "keyframe_min_texture"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must be in [0, 1], got {getattr(self, name)}")
        for name in ("keyframe_min_distance_ratio", "metric_scale_std", "realign_window_s", "max_realign_deg",
                     "max_prediction_error_m", "max_prediction_error_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if not self.keyframe_depth_ratio > 1.0:
            raise ValueError(f"keyframe_depth_ratio: must be > 1, got {self.keyframe_depth_ratio}")
