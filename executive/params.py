"""Executive parameters (mission sections `takeoff`, `hover`, `realign`, `land`, `safe_thrust`, `failsafe`).

Defaults are the paper's values where it gives one (Sections 7-9).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from executive.health import Geofence, HealthParams
from hal.ranges import Interval, above, between, check_ranges, closed
from hal.world import World


@dataclass(frozen=True)
class TakeoffParams:
    """Blind takeoff: level attitude, thrust ramped open loop until lift-off, then a climb on the vertical
    filter to a blind hover just above where the camera can track, until the estimator tracks."""

    preflight_s: float = 0.5  # listen to the sensors on the ground before arming
    start_thrust_ratio: float = 0.6  # of m g
    ramp_ratio_per_s: float = 0.25  # of m g per second, until lift-off
    max_thrust_ratio: float = 1.25  # never ramp beyond this
    liftoff_height_m: float = 0.05  # climbed this far (vertical filter): airborne, the ramp stops
    blind_hover_height_m: float = 0.5  # climb no higher without a pose (paper: tracking from ~0.15 m)
    climb_rate_m_s: float = 0.3
    timeout_s: float = 8.0
    acquire_timeout_s: float = 10.0  # map acquire: wait this long for a metric map...
    acquire_retries: int = 2  # ...this many times (asking the estimator to re-bootstrap between)

    def validate(self) -> None:
        check_ranges(self, {"preflight_s": above(0.0, 60.0), "start_thrust_ratio": between(0.0, 1.0),
                            "ramp_ratio_per_s": above(0.0, 10.0), "max_thrust_ratio": Interval(1.0, 3.0, lo_open=True),
                            "liftoff_height_m": above(0.0, 1.0), "blind_hover_height_m": above(0.0, 5.0),
                            "climb_rate_m_s": above(0.0, 2.0), "timeout_s": above(0.0, 600.0),
                            "acquire_timeout_s": above(0.0, 600.0), "acquire_retries": closed(0, 100)})


@dataclass(frozen=True)
class HoverParams:
    """Hover convergence: RMS of the last `window` position errors below `converged_rms_m` (paper)."""

    window: int = 30  # ~1.5 s at 20 Hz
    converged_rms_m: float = 0.06
    excitation_max_s: float = 20.0  # a flight bobs for the estimator's scale this long at most (0: never)
    excitation_min_height_m: float = 0.5  # the bob's lowest point stays above this height

    def validate(self) -> None:
        check_ranges(self, {"window": closed(1, 1000), "converged_rms_m": above(0.0, 10.0),
                            "excitation_max_s": closed(0.0, 600.0), "excitation_min_height_m": closed(0.0, 100.0)})


@dataclass(frozen=True)
class RealignParams:
    """Realign the map to gravity after every `distance_m` travelled, when hovering level (paper: 0.4 m)."""

    enabled: bool = True
    distance_m: float = 0.4
    timeout_s: float = 6.0  # not level this long: hover and try again...
    retries: int = 2  # ...this many times, then land: the mission does not go on with a map off gravity

    def validate(self) -> None:
        check_ranges(self, {"distance_m": above(0.0, 1000.0), "timeout_s": above(0.0, 600.0),
                            "retries": closed(0, 100)})


@dataclass(frozen=True)
class LandParams:
    """Descent at a set rate on the pose, then blind near the ground; touchdown proven by the IMU."""

    descent_rate_m_s: float = 0.3
    blind_below_m: float = 0.3  # below this height the camera is expected to lose the map
    touchdown_window_s: float = 0.5  # of fresh IMU data with low thrust, no motion and no acceleration
    touchdown_accel_tol_g: float = 0.05  # |downward acceleration| below this fraction of g
    touchdown_thrust_ratio: float = 0.88  # thrust at most this share of hover (in the air: >= 0.12 g down)
    wall_margin_m: float = 0.15  # a landing on the pose first moves this far beyond the vehicle's radius off walls

    def validate(self) -> None:
        check_ranges(self, {"descent_rate_m_s": above(0.0, 5.0), "blind_below_m": above(0.0, 10.0),
                            "wall_margin_m": closed(0.0, 5.0),
                            "touchdown_window_s": above(0.0, 10.0), "touchdown_accel_tol_g": above(0.0, 0.5),
                            "touchdown_thrust_ratio": between(0.5, 0.95)})
        if not self.touchdown_accel_tol_g < 1.0 - self.touchdown_thrust_ratio:
            raise ValueError("touchdown_accel_tol_g: must be below 1 - touchdown_thrust_ratio, or the air would "
                             "pass for the ground")


@dataclass(frozen=True)
class SafeThrustParams:
    """Safe thrust, Eq. (7): the mean hover thrust (never more without a barometer) with the attitude of the last
    hover, the velocity known at the loss braked; a blind landing after `timeout_s`."""

    timeout_s: float = 3.0
    blind_descent_rate_m_s: float = 0.3
    descent_gain: float = 0.5  # thrust fraction per m/s of vertical speed error, blind flight
    brake_time_constant_s: float = 0.8  # the velocity at the loss decays this fast
    brake_max_tilt_rad: float = 0.14  # about 8 deg
    ceiling_drop_per_s: float = 0.05  # blind descent: thrust ceiling fall while not descending
    floor_thrust_ratio: float = 0.7
    baro_hold_max_ratio: float = 1.05  # with a barometer the height hold may push this far over hover to stop a sink
    max_losses_per_leg: int = 2  # tracking lost this often on one leg: the leg cannot be flown, land on recovery

    def validate(self) -> None:
        check_ranges(self, {"timeout_s": above(0.0, 600.0), "blind_descent_rate_m_s": above(0.0, 5.0),
                            "max_losses_per_leg": closed(1, 100),
                            "baro_hold_max_ratio": closed(1.0, 1.2),
                            "descent_gain": above(0.0, 10.0), "brake_time_constant_s": above(0.0, 10.0),
                            "brake_max_tilt_rad": above(0.0, 0.5), "ceiling_drop_per_s": above(0.0, 1.0),
                            "floor_thrust_ratio": Interval(0.5, 0.95, hi_open=True)})


@dataclass(frozen=True)
class FailsafeParams:
    """Health-check thresholds and the policy's hysteresis and escalation."""

    clear_s: float = 0.5  # a fault must stay clear this long before the action relaxes
    hold_timeout_s: float = 10.0  # a hold (poor tracking) lasting longer becomes a landing on the pose
    health: HealthParams = field(default_factory=HealthParams)

    def validate(self) -> None:
        check_ranges(self, {"clear_s": closed(0.0, 60.0), "hold_timeout_s": above(0.0, 3600.0)})
        try:
            self.health.validate()
        except ValueError as exc:
            raise ValueError(f"health.{exc}") from None


@dataclass(frozen=True)
class ExecutiveParams:
    """Everything the executive's phases read, from the mission file."""

    takeoff_height_m: float
    takeoff: TakeoffParams
    hover: HoverParams
    realign: RealignParams
    land: LandParams
    safe_thrust: SafeThrustParams
    failsafe: FailsafeParams
    geofence: Geofence
    land_at_end: bool = True
    cruise_speed_m_s: float = 0.5  # setpoint speed along a leg; 0 jumps to the waypoint (paper's steps)
    world: World = field(default_factory=World)  # walls a landing keeps clear of
    vehicle_radius_m: float = 0.30  # the vehicle's sphere against walls


@dataclass(frozen=True)
class WaypointTarget:
    """A waypoint as the phases fly it: position in I and when it counts as reached."""

    r_I: np.ndarray
    acceptance_rms_m: float
    dwell_s: float
    timeout_s: float
