"""What the phases share: the plugins, the newest inputs, the setpoint and the mission's progress.

The tick fills the inputs (time, batch, health flags, failsafe action, poses) before the active
phase steps; phases and the table's guards and effects (`executive.rules`) read and change the rest.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from estimators.base import Estimator, PoseFlag, RealignResult
from executive.controller import PositionController
from executive.coast import InertialCoast
from executive.descent import BlindDescent, DescentLimits, TouchdownDetector
from executive.failsafe import Action
from executive.health import HealthFlags
from executive.hover_thrust import HoverThrust
from executive.ins import HorizontalIns
from executive.liftoff_tilt import LiftoffTilt
from executive.params import ExecutiveParams, WaypointTarget
from executive.poses import PoseFeed
from executive.setpoint import ErrorWindow, Setpoint
from executive.vertical import VerticalEstimator
from executive.vocabulary import Trigger
from hal.backend import VehicleBackend
from hal.types import AttitudeCommand, SensorBatch
from hal.vehicle import VehicleParams

FRESH_IMU_S = 0.1  # an IMU sample younger than this makes the vertical speed a measurement, not a stale value

PAD_RECKONING_AFTER_TIMEOUT_S = 8.0  # the pad's dead reckoning carries a blind landing after the takeoff's timeout
log = logging.getLogger("executive")


@dataclass
class Progress:
    """How far the mission has got and what it has learnt on the way."""

    waypoint_index: int = 0
    realign_count: int = 0
    acquire_attempts: int = 0
    realign_attempts: int = 0  # realigns timed out since the last one that was done
    leg_losses: int = 0  # tracking losses (safe thrust) since the last waypoint was reached
    degraded: bool = False  # a failsafe or a timeout changed the plan
    paused: bool = False  # the operator asked to hold position
    refusal: str = ""  # why the vehicle may not take off, if it may not
    controller_failed: bool = False  # the controller raised or gave a non-finite command: never used again
    executive_failed: bool = False  # a phase raised: only the blind landing is trusted from here on
    excitation_s: float = 0.0  # the hover's scale bob flown so far (its budget: hover.excitation_max_s)


class MissionContext:
    """Shared by the phases of one flight: plugins, inputs, setpoint, progress, and the machine's `fire` and `state`."""

    def __init__(self, backend: VehicleBackend, estimator: Estimator, controller: PositionController,
                 vehicle: VehicleParams, params: ExecutiveParams, waypoints: list[WaypointTarget],
                 fire: Callable[[Trigger, str], bool], state: Callable[[], str]) -> None:
        self.backend, self.estimator, self.controller = backend, estimator, controller
        self.vehicle, self.params, self.waypoints = vehicle, params, waypoints
        self.fire = fire  # ask the machine for a transition; True if the state changed
        self.state = state  # the machine's state now
        self.dt_s = controller.dt_s
        self.now_s = 0.0
        self.batch: SensorBatch | None = None
        self.flags = HealthFlags()
        self.action = Action.NONE
        self.poses = PoseFeed()
        self.setpoint = Setpoint(params.cruise_speed_m_s, self.dt_s)
        self.errors = ErrorWindow(params.hover.window)
        self.thrust = HoverThrust(vehicle.hover_thrust_n, self.dt_s)
        self.progress = Progress()
        self.g_cal = vehicle.g_m_s2  # resting accelerometer magnitude, from preflight
        self.vertical = VerticalEstimator(vehicle.g_m_s2)
        self.liftoff_tilt = LiftoffTilt()  # what "level" flies at, until a hover has taught the trim
        self.ins = HorizontalIns(vehicle.g_m_s2)  # horizontal dead reckoning for the blind phases
        self.coast: InertialCoast | None = None  # attitude of the blind phases (brake, then trim)
        self.link_down = False  # the HAL link is lost: commands do not reach the vehicle
        self.preflight_imu: list[tuple[float, float, float]] = []
        self.phase_started_s = 0.0
        self.dwell_since: float | None = None
        self.descent: BlindDescent | None = None
        self.touchdown: TouchdownDetector | None = None
        self.pad_yaw_rad = 0.0  # the vehicle's yaw in I at takeoff, for the pad's dead reckoning
        self.realign_result: RealignResult | None = None  # the estimator's answer, in the step it realigned

    # -- what the guards and phases ask ------------------------------------------------------------
    def pose_good(self) -> bool:
        return self.poses.is_good(self.now_s, self.params.failsafe.health.pose_stale_s)

    def map_metric(self) -> bool:
        return self.pose_good() and PoseFlag.NO_METRIC_SCALE not in self.poses.latest.flags

    def estimated_height_m(self) -> float:
        return self.poses.height_m()

    # -- what the phases do ------------------------------------------------------------------------
    def hold_here(self) -> None:
        """Setpoint and target at the current pose."""
        if self.poses.good is not None:
            self.setpoint.hold(self.poses.good.r_I)

    def hold_here_keeping_target(self) -> None:
        """The setpoint at the current pose; where it was heading stays (a leg goes on from here)."""
        if self.poses.good is not None:
            target = self.setpoint.target_r_I
            self.setpoint.r_I = self.poses.good.r_I.copy()
            self.setpoint.target_r_I = target

    def control(self) -> AttitudeCommand:
        """Closed-loop position control towards the setpoint; records the error window. A controller that
        raises or answers a non-finite command is failed for good: the blind attitude flies this step."""
        pose = self.poses.good
        fresh = self.poses.fresh and pose is not None
        if self.progress.controller_failed:
            return self.blind_attitude(self.thrust.mean_n())
        try:
            command = self.controller.step(pose.r_I if fresh else None, pose.yaw_rad if fresh else None,
                                           self.setpoint.reference_I, self.setpoint.yaw_rad)
        except (ArithmeticError, ValueError, RuntimeError, TypeError) as exc:
            log.error("t=%.2f controller failed (%s: %s): blind from here on", self.now_s, type(exc).__name__, exc)
            self.progress.controller_failed = True
            return self.blind_attitude(self.thrust.mean_n())
        if fresh:
            self.errors.add(float(np.linalg.norm(pose.r_I - self.setpoint.reference_I)))
        self.thrust.add_recent(command.thrust_n)
        return command

    @staticmethod
    def level(thrust_n: float) -> AttitudeCommand:
        return AttitudeCommand(0.0, 0.0, 0.0, thrust_n)

    def blind_level(self, thrust_n: float) -> AttitudeCommand:
        """Level in truth as far as it is known: the trim a hover taught, else the tilt seen since lift-off."""
        roll, pitch = self.blind_trim_rad()
        return AttitudeCommand(roll, pitch, 0.0, thrust_n)

    def blind_trim_rad(self) -> tuple[float, float]:
        """(roll, pitch) to command for no acceleration without a pose."""
        if self.thrust.has_trim:
            return self.thrust.trim_rad()
        tilt = self.liftoff_tilt.tilt_rad(self.now_s)
        return (0.0, 0.0) if tilt is None else (-tilt[0], -tilt[1])

    def start_coasting(self) -> None:
        """At a pose loss: brake the velocity of the last poses over the attitude of the last hover."""
        if self.coast is not None:
            return
        if self.poses.good is None and self.start_pad_hold():
            return  # no pose since the takeoff: the pad's dead reckoning holds
        st = self.params.safe_thrust
        yaw = self.poses.good.yaw_rad if self.poses.good is not None else 0.0
        sample = self.poses.velocity_sample(self.now_s)
        v_I = sample[1] if sample is not None else np.zeros(3)
        ins = None
        if self.ins.ready and self.poses.good is not None:
            good = self.poses.good
            self.ins.start(good.r_I[:2], v_I[:2], good.t_capture_s, sample[0] if sample else None, self.now_s)
            ins = self.ins
        self.coast = InertialCoast(v_I, self.blind_trim_rad(), yaw, self.vehicle, st.brake_time_constant_s,
                                   st.brake_max_tilt_rad, self.safe_place_xy, ins)

    def start_pad_reckoning(self, at_rest_t_s: float) -> None:
        """Just before lift-off (at rest on the pad until `at_rest_t_s`): dead-reckon from the pad (its place and
        yaw from the backend, else the origin of I at the onboard yaw), so a takeoff that does not track yet can
        hold its place against the wind."""
        tilt = self.liftoff_tilt
        offset = tilt.pad_offset_rad()
        if offset is None or tilt.rest_yaw_rad is None:
            return
        pad = self.backend.start_pose()
        xy, yaw = (np.zeros(2), tilt.rest_yaw_rad) if pad is None else (np.asarray(pad[0], float), pad[1])
        self.pad_yaw_rad = float(yaw)
        self.ins.start_at_rest(xy, offset, yaw - tilt.rest_yaw_rad, at_rest_t_s,
                               self.params.takeoff.timeout_s + PAD_RECKONING_AFTER_TIMEOUT_S)

    def start_pad_hold(self) -> bool:
        """Hold on the pad's dead reckoning (a coast that started at rest), when it runs; False when it does not."""
        if self.coast is None and self.ins.dead_reckoning:
            st = self.params.safe_thrust
            self.coast = InertialCoast(self.ins.v_xy, self.blind_trim_rad(), self.pad_yaw_rad, self.vehicle,
                                       st.brake_time_constant_s, st.brake_max_tilt_rad, self.safe_place_xy, self.ins)
        return self.coast is not None and self.ins.dead_reckoning

    def safe_place_xy(self, x: float, y: float, extra_m: float = 0.0) -> tuple[float, float]:
        """The nearest (x, y) inside the geofence where the vehicle's sphere, with the landing's margin (and
        `extra_m`), keeps clear of every wall all the way down (a hold or a landing beside a wall drifts or
        descends into it; one that the wind took out of the fence comes back in first)."""
        margin = self.params.vehicle_radius_m + self.params.land.wall_margin_m + extra_m
        fence = self.params.geofence
        for lo, hi, value, axis in ((*fence.x_m, x, 0), (*fence.y_m, y, 1)):
            inside = min(max(value, lo + margin), hi - margin) if hi - lo > 2 * margin else 0.5 * (lo + hi)
            x, y = (inside, y) if axis == 0 else (x, inside)
        return self.params.world.landing_xy(x, y, margin)

    def blind_attitude(self, thrust_n: float) -> AttitudeCommand:
        """The attitude of the blind phases: coasting (brake, trim; a slow hold on poses that still come but too
        late for the controller) when it was started, else level."""
        if self.coast is None:
            return self.blind_level(thrust_n)
        return self.coast.command(self.now_s, thrust_n, self._late_pose())

    def _late_pose(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(position, velocity, capture time) from poses of the last second, when the pose is late rather than
        lost."""
        pose = self.poses.latest
        if not (self.flags.pose_late and pose is not None and pose.has_pose and self.now_s - pose.t_capture_s < 1.0):
            return None
        return pose.r_I, self.poses.velocity_I(self.now_s), pose.t_capture_s

    def hold_height_thrust(self) -> float:
        """Thrust that holds the height on the vertical filter: never above the hover estimate (Eq. 7) on an
        integrated speed; with a barometer up to `baro_hold_max_ratio` of it, as a hover estimate 1 % low sank
        the vehicle 0.5 m in 3 s (into a window's rim, or out of the geofence on the way down)."""
        hover = self.thrust.mean_n()
        st = self.params.safe_thrust
        ratio = 1.0 + st.descent_gain * self.vertical.v_down_m_s
        ceiling = st.baro_hold_max_ratio if self.vertical.has_baro else 1.0  # a measured speed, not an integral
        return hover * min(ceiling, max(st.floor_thrust_ratio, ratio))

    def blind_descent(self, rate_m_s: float) -> AttitudeCommand | None:
        """Level (coasting) descent on the vertical filter that cannot climb, until the ground proves touchdown."""
        batch, hover = self.batch, self.thrust.mean_n()
        land, st = self.params.land, self.params.safe_thrust
        if self.descent is None:
            self.descent = BlindDescent(hover, rate_m_s, st.descent_gain,
                                        DescentLimits(ceiling_drop_per_s=st.ceiling_drop_per_s,
                                                      floor_ratio=st.floor_thrust_ratio),
                                        height_m=max(self.vertical.height_m, self.estimated_height_m()))
            self.touchdown = TouchdownDetector(land.touchdown_window_s, land.touchdown_accel_tol_g,
                                               land.touchdown_thrust_ratio, self.g_cal,
                                               floor_ratio=st.floor_thrust_ratio)
        last = self.vertical.last_sample_t
        fresh = last is not None and self.now_s - last <= FRESH_IMU_S
        thrust = self.descent.update(self.now_s, self.vertical.v_down_m_s, fresh)
        accels = [(s.t_s, self.vertical.vertical_accel(s, batch.attitude)) for s in batch.imu]
        if self.touchdown.update(self.now_s, accels, thrust / self.descent.hover_thrust_n,
                                 self.vertical.v_down_m_s):
            self.fire(Trigger.TOUCHDOWN, f"on the ground: no motion and no acceleration at "
                                         f"{thrust / self.descent.hover_thrust_n:.2f} of hover thrust")
            return None
        return self.blind_attitude(thrust)
