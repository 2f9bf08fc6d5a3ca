"""Fault injection as named simulator parameters (ArduPilot's SIM_* habit).

Timed faults act in [start_s, start_s + duration_s); region faults paint the ground, for the
whole flight or, given a start or a duration, only in their time window (a tarp laid down, a glare
patch: the texture goes and comes back under a vehicle that has mapped it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.ranges import above, between, check_range, check_ranges, closed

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


class FaultSchedule:
    """Answers "which timed faults are active now" for the simulator's sensor and link models."""

    def __init__(self, faults: tuple[FaultSpec, ...] = ()) -> None:
        self.faults = [f for f in faults if f.kind in TIMED_KINDS]

    def add(self, fault: FaultSpec) -> None:
        self.faults.append(fault)

    def any_active(self, kind: str, t_s: float) -> bool:
        return any(f.kind == kind and f.active(t_s) for f in self.faults)

    def active(self, kind: str, t_s: float) -> list[FaultSpec]:
        return [f for f in self.faults if f.kind == kind and f.active(t_s)]

    def imu_bias(self, t_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Sum of the accelerometer and gyro bias steps in force at t."""
        ax = ay = az = gx = gy = gz = 0.0
        for f in self.active("imu_bias_step", t_s):
            ax += f.accel_bias_m_s2[0]; ay += f.accel_bias_m_s2[1]; az += f.accel_bias_m_s2[2]
            gx += f.gyro_bias_rad_s[0]; gy += f.gyro_bias_rad_s[1]; gz += f.gyro_bias_rad_s[2]
        return (ax, ay, az), (gx, gy, gz)
