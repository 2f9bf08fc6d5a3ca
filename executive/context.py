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
from executive.descent import BlindDescent, TouchdownDetector
from executive.failsafe import Action
from executive.health import HealthFlags
from executive.hover_thrust import HoverThrust
from executive.params import ExecutiveParams, WaypointTarget
from executive.poses import PoseFeed
from executive.setpoint import ErrorWindow, Setpoint
from executive.vocabulary import Trigger
from hal.backend import VehicleBackend
from hal.types import AttitudeCommand, SensorBatch
from hal.vehicle import VehicleParams

log = logging.getLogger("executive")


@dataclass
class Progress:
    """How far the mission has got and what it has learnt on the way."""

    waypoint_index: int = 0
    realign_count: int = 0
    acquire_attempts: int = 0
    degraded: bool = False  # a failsafe or a timeout changed the plan
    paused: bool = False  # the operator asked to hold position
    refusal: str = ""  # why the vehicle may not take off, if it may not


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
        self.preflight_imu: list[tuple[float, float, float]] = []
        self.phase_started_s = 0.0
        self.dwell_since: float | None = None
        self.descent: BlindDescent | None = None
        self.touchdown: TouchdownDetector | None = None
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

    def control(self) -> AttitudeCommand:
        """Closed-loop position control towards the setpoint; records the error window."""
        pose = self.poses.good
        fresh = self.poses.fresh and pose is not None
        command = self.controller.step(pose.r_I if fresh else None, pose.yaw_rad if fresh else None,
                                       self.setpoint.r_I, self.setpoint.yaw_rad)
        if fresh:
            self.errors.add(float(np.linalg.norm(pose.r_I - self.setpoint.r_I)))
        self.thrust.add_recent(command.thrust_n)
        return command

    @staticmethod
    def level(thrust_n: float) -> AttitudeCommand:
        return AttitudeCommand(0.0, 0.0, 0.0, thrust_n)

    def blind_descent(self, rate_m_s: float, hold_ratio: float | None = None) -> AttitudeCommand | None:
        """Level, open-loop descent (IMU vertical speed, or a fixed thrust ratio) until touchdown."""
        batch, hover = self.batch, self.thrust.mean_n()
        land = self.params.land
        if self.descent is None:
            self.descent = BlindDescent(self.g_cal, hover, rate_m_s, self.params.safe_thrust.descent_gain,
                                        v_down_m_s=self.poses.descent_rate_m_s(self.now_s), hold_ratio=hold_ratio)
            self.touchdown = TouchdownDetector(self.g_cal, land.touchdown_window_s, land.touchdown_accel_tol)
        thrust = self.descent.update(batch.imu, batch.attitude)
        if self.touchdown.update(self.now_s, batch.imu, thrust / hover, self.descent.v_down_m_s):
            self.fire(Trigger.TOUCHDOWN, "specific force at g with thrust below hover: on the ground")
            return None
        if self.now_s - self.phase_started_s > land.max_descent_s:
            self.fire(Trigger.TOUCHDOWN, f"descent longer than {land.max_descent_s:.0f} s: motors cut")
            return None
        return self.level(thrust)
