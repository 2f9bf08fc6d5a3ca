"""Health checks: each looks at one input and only sets a flag; the failsafe policy decides what to do."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from estimators.base import PoseEstimate, TrackingQuality
from hal.ranges import above, check_ranges, closed
from hal.types import AttitudeEstimate, SensorBatch


@dataclass(frozen=True)
class HealthFlags:
    """One boolean per fault the executive can see. All False is a healthy vehicle."""

    estimator_lost: bool = False  # tracking lost (outside the expected blind phases)
    estimator_poor: bool = False  # tracking poor: pose usable, but no new mission steps
    pose_stale: bool = False  # no pose newer than the staleness limit
    pose_late: bool = False  # the newest pose came later after its capture than the controller can take
    estimator_exception: bool = False  # the estimator raised: no pose source at all
    link_lost: bool = False  # the HAL link to the vehicle is down
    battery_low: bool = False
    battery_critical: bool = False
    geofence_breach: bool = False
    attitude_excessive: bool = False  # the onboard attitude estimate says the vehicle is tumbling
    controller_fault: bool = False  # the controller raised or answered a non-finite command (latched)
    executive_fault: bool = False  # a phase of the executive raised (latched)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def raised(self) -> tuple[str, ...]:
        return tuple(name for name in self.names() if getattr(self, name))


@dataclass(frozen=True)
class HealthParams:
    """Thresholds of the health checks (mission `failsafe` section)."""

    pose_stale_s: float = 0.45  # no pose captured in this long is stale (a late pose, 0.3 s, plus a gap)
    max_pose_latency_s: float = 0.15  # capture to delivery: the loop is designed for 0.1 s; at 0.225 s it holds a hover
                                      # (5 cm) but rings at 0.8 rad of pitch on a leg (campaign case 78 hit the window)
    link_timeout_s: float = 0.3  # no data from the vehicle for this long is a lost link
    battery_low_v: float = 10.8  # 3S LiPo under load
    battery_critical_v: float = 10.2
    max_tilt_rad: float = 1.0
    battery_filter_s: float = 2.0  # time constant of the voltage low-pass the battery checks use

    def validate(self) -> None:
        check_ranges(self, {"pose_stale_s": above(0.0, 10.0), "max_pose_latency_s": above(0.0, 10.0),
                            "link_timeout_s": above(0.0, 10.0),
                            "battery_low_v": above(0.0, 100.0), "battery_critical_v": above(0.0, 100.0),
                            "max_tilt_rad": above(0.0, math.pi), "battery_filter_s": above(0.0, 600.0)})
        if self.battery_critical_v >= self.battery_low_v:
            raise ValueError("battery_critical_v: must be below battery_low_v")


@dataclass(frozen=True)
class Geofence:
    """An axis-aligned box the vehicle must stay in (mission `geofence` section); heights above ground."""

    x_m: tuple[float, float] = (-50.0, 50.0)
    y_m: tuple[float, float] = (-50.0, 50.0)
    max_height_m: float = 10.0

    def validate(self) -> None:
        check_ranges(self, {"x_m": closed(-1000.0, 1000.0), "y_m": closed(-1000.0, 1000.0),
                            "max_height_m": above(0.0, 1000.0)})
        if not (self.x_m[0] < self.x_m[1] and self.y_m[0] < self.y_m[1]):
            raise ValueError("x_m: the geofence needs min < max on x and y")

    def contains(self, r_I) -> bool:
        x, y, z = (float(v) for v in r_I)
        return self.x_m[0] <= x <= self.x_m[1] and self.y_m[0] <= y <= self.y_m[1] and -z <= self.max_height_m


class BatteryFilter:
    """Low-pass of the pack voltage: a thrust peak sags it for a moment, which is not an empty battery."""

    def __init__(self, time_constant_s: float) -> None:
        self.time_constant_s = time_constant_s
        self.voltage_v: float | None = None
        self._t: float | None = None

    def update(self, t_s: float, voltage_v: float | None) -> float | None:
        if voltage_v is None:
            return self.voltage_v
        if self.voltage_v is None:
            self.voltage_v = voltage_v
        else:
            alpha = 1.0 - math.exp(-max(0.0, t_s - self._t) / self.time_constant_s)
            self.voltage_v += alpha * (voltage_v - self.voltage_v)
        self._t = t_s
        return self.voltage_v


def attitude_tilt(attitude: AttitudeEstimate | None) -> float | None:
    """The tilt from level of the onboard attitude; None without a usable one. A non-finite roll or pitch
    (a backend that let one through: the MAVLink edge drops and counts them) is no attitude this step, never
    level and never excessive: the latter would cut the motors on a bad number."""
    if attitude is None or not (math.isfinite(attitude.roll_rad) and math.isfinite(attitude.pitch_rad)):
        return None
    return math.acos(max(-1.0, min(1.0, math.cos(attitude.roll_rad) * math.cos(attitude.pitch_rad))))


def check_health(now_s: float, batch: SensorBatch, latest: PoseEstimate | None, last_good: PoseEstimate | None,
                 estimator_failed: bool, expect_tracking: bool, params: HealthParams, fence: Geofence,
                 battery_v: float | None = None, controller_failed: bool = False,
                 executive_failed: bool = False) -> HealthFlags:
    """Flags from the newest inputs: `latest` estimate of any quality, `last_good` the newest with a pose,
    `battery_v` the filtered pack voltage (the batch's raw reading when not given); the executive's own
    component failures are latched by the caller."""
    lost = expect_tracking and (latest is None or latest.quality is TrackingQuality.LOST)
    stale = expect_tracking and (last_good is None or now_s - last_good.t_capture_s > params.pose_stale_s)
    late = (expect_tracking and last_good is not None and last_good is latest
            and last_good.t_available_s - last_good.t_capture_s > params.max_pose_latency_s)
    volts = batch.battery_v if battery_v is None else battery_v
    tilt = attitude_tilt(batch.attitude)
    return HealthFlags(
        estimator_lost=lost,
        estimator_poor=expect_tracking and latest is not None and latest.quality is TrackingQuality.POOR,
        pose_stale=stale,
        pose_late=late,
        estimator_exception=estimator_failed,
        link_lost=(not batch.link.connected) or now_s - batch.link.last_rx_s > params.link_timeout_s,
        battery_low=volts is not None and volts < params.battery_low_v,
        battery_critical=volts is not None and volts < params.battery_critical_v,
        geofence_breach=last_good is not None and not fence.contains(last_good.r_I),
        attitude_excessive=tilt is not None and tilt > params.max_tilt_rad,
        controller_fault=controller_failed,
        executive_fault=executive_failed,
    )
