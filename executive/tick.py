"""The tick: one place that wires one step of the executive on the backend's clock.

HAL read -> estimator update -> health checks -> failsafe policy -> state machine phase ->
controller -> HAL write. Observers receive an immutable StepRecord of each step; they
cannot change what the executive does. No wall-clock time is read here.
"""

from __future__ import annotations

import logging
import math
import queue
from collections import deque
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from estimators.base import Estimator, EstimatorSnapshot, PoseEstimate, RealignResult, TrackingQuality
from executive.descent import BlindDescent, TouchdownDetector
from executive.failsafe import Action, FailsafePolicy
from executive.health import BatteryFilter, Geofence, HealthFlags, check_health
from executive.machine import AIRBORNE_STATES, FINAL_STATES, TRACKED, build_machine
from executive.params import (FailsafeParams, HoverParams, LandParams, RealignParams, SafeThrustParams,
                              TakeoffParams)
from hal.backend import HalError, VehicleBackend
from hal.types import AttitudeCommand, SensorBatch
from hal.vehicle import VehicleParams

log = logging.getLogger("executive")
logging.getLogger("transitions").setLevel(logging.ERROR)


class PositionController(Protocol):
    """What the executive needs of a controller plugin (see executive.control.plugin)."""

    dt_s: float

    def reset(self, r_I: np.ndarray, yaw_rad: float) -> None: ...

    def step(self, r_I_meas: np.ndarray | None, yaw_meas: float | None, r_I_ref: np.ndarray,
             yaw_ref: float) -> AttitudeCommand: ...

    def shift(self, delta_r_I: np.ndarray) -> None: ...


@dataclass(frozen=True)
class Transition:
    """A state change with the trigger and the reason that caused it."""

    t_s: float
    source: str
    dest: str
    trigger: str
    reason: str


@dataclass(frozen=True)
class StepRecord:
    """Everything one step saw and decided (no ground truth: that stays on the evaluation channel)."""

    t_s: float
    state: str
    transitions: tuple[Transition, ...]
    flags: tuple[str, ...]
    action: str
    pose: PoseEstimate | None  # the newest pose received in this step, if any
    poses: tuple[PoseEstimate, ...]  # every estimate delivered in this step
    setpoint_r_I: tuple[float, float, float] | None
    command: AttitudeCommand | None
    forces_I: tuple[float, float, float] | None
    battery_v: float | None
    imu_count: int
    frame_count: int
    realign_count: int
    batch: SensorBatch  # what the HAL returned this step (the flight log and replay need it whole)
    realign: RealignResult | None = None  # the estimator's answer when this step realigned
    estimator_error: str | None = None  # the exception the estimator raised this step, if any
    snapshot: EstimatorSnapshot | None = None  # estimator internals, when an observer asked for them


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


@dataclass(frozen=True)
class WaypointTarget:
    r_I: np.ndarray
    acceptance_rms_m: float
    dwell_s: float
    timeout_s: float


Observer = Callable[[StepRecord], None]


class Executive:
    """The mission executive: the state machine's model, its guards and effects, and the tick."""

    def __init__(self, backend: VehicleBackend, estimator: Estimator, controller: PositionController,
                 vehicle: VehicleParams, params: ExecutiveParams, waypoints: list[WaypointTarget],
                 observers: list[Observer] | None = None, snapshots: bool = False) -> None:
        self.backend = backend
        self.snapshots = snapshots  # put the estimator's read-only snapshot into each record
        self.estimator = estimator
        self.controller = controller
        self.vehicle = vehicle
        self.params = params
        self.waypoints = waypoints
        self.observers = list(observers or [])
        self.clock = backend.clock()
        self.dt_s = controller.dt_s
        self.policy = FailsafePolicy(params.failsafe.clear_s)
        self.battery = BatteryFilter(params.failsafe.health.battery_filter_s)
        self.machine = build_machine(self)
        self.now_s = self._t0 = self.clock.now()
        self._tick_index = 0
        self.batch: SensorBatch | None = None
        self.pose: PoseEstimate | None = None  # newest estimate of any quality
        self.good_pose: PoseEstimate | None = None  # newest estimate with a pose
        self.fresh_pose = False  # a pose arrived in this step
        self.estimator_failed = False
        self.flags = HealthFlags()
        self.action = Action.NONE
        self.setpoint_r_I: np.ndarray | None = None
        self.target_r_I: np.ndarray | None = None  # where the setpoint is heading at the cruise speed
        self.yaw_ref = 0.0
        self.waypoint_index = 0
        self.errors: deque[float] = deque(maxlen=params.hover.window)
        self.distance_since_realign = 0.0
        self.realign_count = 0
        self.degraded = False
        self.hover_thrusts: list[float] = []  # Eq. (7): thrust while hovering converged
        self.recent_thrusts: deque[float] = deque(maxlen=int(2.0 / self.dt_s))
        self.g_cal = vehicle.g_m_s2
        self.phase_started_s = self.now_s
        self.acquire_attempts = 0
        self.dwell_since: float | None = None
        self.command: AttitudeCommand | None = None
        self.descent: BlindDescent | None = None
        self.touchdown_detector: TouchdownDetector | None = None
        self._pending: list[tuple[str, str]] = []  # (trigger, reason) fired during this step
        self._transitions: list[Transition] = []
        self._reason = ""
        self._last_source = self._last_trigger = ""
        self._realign_result: RealignResult | None = None
        self._estimator_error: str | None = None
        self.refusal = ""
        self._heights: deque[tuple[float, float]] = deque(maxlen=40)  # (t, z) of recent poses
        self.paused = False  # the operator asked to hold position
        self._operator_inbox: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
        self._preflight_imu: list[tuple[float, float, float]] = []

    # -- running ----------------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        return self.state in FINAL_STATES

    def run(self, max_time_s: float) -> None:
        """Tick until a final state, with the mission time limit enforced."""
        t_end = self.now_s + max_time_s
        while not self.finished:
            self.step(t_end)

    def step(self, t_end_s: float) -> StepRecord:
        """One tick under the time limit: past it, a blind landing; a minute later, motors off."""
        if self.now_s >= t_end_s + 60.0:
            self.fire("fs_disarm", "no touchdown 60 s after the mission time limit")
        elif self.now_s >= t_end_s and self.state != "blindland":
            self.fire("fs_blindland", f"mission time limit reached at {self.now_s:.1f} s")
        return self.tick()

    def fire(self, trigger: str, reason: str) -> bool:
        """Fire a trigger with the reason to log; True if it changed the state."""
        before = self.state
        self._reason, self._last_source, self._last_trigger = reason, before, trigger
        getattr(self, trigger)()
        return self.state != before

    def on_state_change(self) -> None:
        """Called by the machine after every transition: log it and start the new phase."""
        self._transitions.append(Transition(self.now_s, self._last_source, self.state, self._last_trigger,
                                            self._reason))
        log.info("t=%.2f %s -> %s (%s: %s)", self.now_s, self._last_source, self.state,
                 self._last_trigger, self._reason)
        self.phase_started_s = self.now_s
        self.errors.clear()
        self.dwell_since = None

    def tick(self) -> StepRecord:
        """One step of the executive."""
        self.now_s = self.clock.now()
        batch = self.batch = self.backend.read()
        poses = self._update_estimator(batch)
        self.flags = check_health(self.now_s, batch, self.pose, self.good_pose, self.estimator_failed,
                                  self._expect_tracking(), self.params.failsafe.health, self.params.geofence,
                                  battery_v=self.battery.update(self.now_s, batch.battery_v))
        decision = self.policy.update(self.now_s, self.flags)
        self.action = decision.action
        self._apply_failsafe(decision.action, decision.reasons)
        self._apply_operator()
        command = self._phase_step(batch)
        self._write(command)
        record = StepRecord(
            t_s=self.now_s, state=self.state, transitions=tuple(self._transitions), flags=self.flags.raised(),
            action=self.action.name, pose=poses[-1] if poses else None, poses=tuple(poses),
            setpoint_r_I=None if self.setpoint_r_I is None else tuple(float(v) for v in self.setpoint_r_I),
            command=command, forces_I=self._forces(), battery_v=batch.battery_v, imu_count=len(batch.imu),
            frame_count=len(batch.frames), realign_count=self.realign_count, batch=batch,
            realign=self._realign_result, estimator_error=self._estimator_error,
            snapshot=self.estimator.snapshot() if self.snapshots else None)
        self._realign_result = self._estimator_error = None
        self._transitions = []
        for observer in self.observers:
            observer(record)
        # Next deadline on the dt grid; ticks missed while something blocked are skipped, not run back to back.
        behind = math.floor((self.clock.now() - self._t0) / self.dt_s + 1e-9)
        self._tick_index = max(self._tick_index + 1, behind + 1)
        self.clock.sleep_until(self._t0 + self._tick_index * self.dt_s)
        return record

    def _forces(self) -> tuple[float, float, float] | None:
        forces = getattr(self.controller, "last_forces_I", None)
        return None if forces is None else tuple(float(v) for v in forces)

    def _update_estimator(self, batch: SensorBatch) -> list[PoseEstimate]:
        try:
            poses = self.estimator.update(batch)
        except Exception as exc:  # an estimator fault is a health flag, never a crash
            self._estimator_error = f"{type(exc).__name__}: {exc}"
            if not self.estimator_failed:
                log.error("t=%.2f estimator raised %s: %s", self.now_s, type(exc).__name__, exc)
            self.estimator_failed = True
            return []
        self.estimator_failed = False
        self.fresh_pose = False
        for pose in poses:
            self.pose = pose
            if pose.has_pose:
                if self.good_pose is not None and self.state in AIRBORNE_STATES:
                    self.distance_since_realign += float(np.linalg.norm(pose.r_I - self.good_pose.r_I))
                self.good_pose = pose
                self.fresh_pose = True
                self._heights.append((pose.t_capture_s, float(pose.r_I[2])))
        return poses

    def _expect_tracking(self) -> bool:
        if self.state in TRACKED or self.state == "safethrust":
            return True
        if self.state == "land":
            return self.estimated_height_m() > self.params.land.blind_below_m
        return False

    def estimated_height_m(self) -> float:
        return -float(self.good_pose.r_I[2]) if self.good_pose is not None else 0.0

    def _apply_failsafe(self, action: Action, reasons: tuple[str, ...]) -> None:
        reason = "failsafe: " + ", ".join(reasons) if reasons else "failsafe"
        trigger = {Action.DISARM: "fs_disarm", Action.BLIND_LAND: "fs_blindland", Action.SAFE_THRUST:
                   "fs_safethrust", Action.LAND: "fs_land", Action.HOLD: "fs_hold"}.get(action)
        if trigger is not None:
            self.fire(trigger, reason)
        elif self.state == "safethrust" and self.pose_good():
            self.fire("recovered", "tracking is back")

    def operator(self, command: str, source: str = "operator") -> None:
        """Queue a ground-station command (abort, pause, resume); applied at the next tick. Thread-safe."""
        if command not in ("abort", "pause", "resume"):
            raise ValueError(f"unknown operator command {command!r} (abort, pause, resume)")
        self._operator_inbox.put((command, source))

    def _apply_operator(self) -> None:
        while not self._operator_inbox.empty():
            command, source = self._operator_inbox.get_nowait()
            log.warning("t=%.2f operator command %s from %s", self.now_s, command, source)
            if command == "abort":
                self.fire("op_abort", f"operator abort from {source}")
            elif command == "pause":
                self.paused = True
                self.fire("op_pause", f"operator pause from {source}")
            else:
                self.paused = False

    # -- guards -------------------------------------------------------------------------------------
    def preflight_ok(self) -> bool:
        batch = self.batch
        problems = []
        if batch is None or not batch.link.connected:
            problems.append("no link to the vehicle")
        elif batch.battery_v is not None and batch.battery_v < self.params.failsafe.health.battery_low_v:
            problems.append(f"battery {batch.battery_v:.2f} V below {self.params.failsafe.health.battery_low_v} V")
        if self.estimator_failed:
            problems.append("the estimator failed to start")
        self.refusal = "; ".join(problems)
        return not problems


    def pose_good(self) -> bool:
        p = self.pose
        return (p is not None and p.has_pose and p.quality is TrackingQuality.GOOD
                and self.now_s - p.t_capture_s <= self.params.failsafe.health.pose_stale_s)

    def map_metric(self) -> bool:
        return self.pose_good() and "no_metric_scale" not in self.pose.flags

    def acquire_retry_left(self) -> bool:
        return self.acquire_attempts < self.params.takeoff.acquire_retries

    def realign_due(self) -> bool:
        return self.params.realign.enabled and self.distance_since_realign >= self.params.realign.distance_m

    def waypoints_left(self) -> bool:
        return self.waypoint_index < len(self.waypoints)

    def more_waypoints(self) -> bool:
        return self.waypoint_index + 1 < len(self.waypoints)

    def plan_lands(self) -> bool:
        return self.params.land_at_end and not self.waypoints_left()

    # -- effects ------------------------------------------------------------------------------------
    def begin_takeoff(self) -> None:
        """Calibrate g from the resting accelerometer (touchdown detection needs it), then arm."""
        if self._preflight_imu:
            self.g_cal = float(np.linalg.norm(np.mean(np.array(self._preflight_imu), axis=0)))
        try:
            self.backend.arm()
        except HalError as exc:
            self.refusal = f"the vehicle refused to arm: {exc}"
            log.error("t=%.2f %s", self.now_s, self.refusal)

    def refuse_takeoff(self) -> None:
        log.error("t=%.2f takeoff refused: %s", self.now_s, self.refusal)

    def engage_controller(self) -> None:
        """Hand over to closed-loop control at the current pose, holding position there."""
        pose = self.good_pose
        self.controller.reset(pose.r_I, pose.yaw_rad)
        self.yaw_ref = pose.yaw_rad
        self.hold_here()

    def hover_at_takeoff(self) -> None:
        """Climb (at the cruise speed) to the takeoff height above where tracking began."""
        pose = self.good_pose
        self.target_r_I = np.array([pose.r_I[0], pose.r_I[1], -self.params.takeoff_height_m])

    def retry_acquire(self) -> None:
        self.acquire_attempts += 1
        restart = getattr(self.estimator, "restart_bootstrap", None)
        if callable(restart):
            restart()

    def fly_to_waypoint(self) -> None:
        """Start a leg: the setpoint travels from where it is to the waypoint at the cruise speed."""
        self.target_r_I = self.waypoints[self.waypoint_index].r_I.copy()

    def _advance_setpoint(self) -> bool:
        """Move the setpoint towards the target by at most cruise speed x dt; True once it is there."""
        if self.target_r_I is None:
            return True
        gap = self.target_r_I - self.setpoint_r_I
        distance = float(np.linalg.norm(gap))
        step = self.params.cruise_speed_m_s * self.dt_s
        if self.params.cruise_speed_m_s <= 0 or distance <= step:
            self.setpoint_r_I = self.target_r_I.copy()
            return True
        self.setpoint_r_I = self.setpoint_r_I + gap * (step / distance)
        return False

    def waypoint_done(self) -> None:
        self.waypoint_index += 1

    def hold_here(self) -> None:
        """Setpoint and target at the current pose."""
        if self.good_pose is not None:
            self.setpoint_r_I = self.good_pose.r_I.copy()
            self.target_r_I = self.setpoint_r_I.copy()

    def begin_safe_thrust(self) -> None:
        """Eq. (7) needs nothing set up: the mean hover thrust is kept all along."""
        log.warning("t=%.2f safe thrust at %.2f N", self.now_s, self.mean_hover_thrust_n())

    def note_degraded(self) -> None:
        self.degraded = True

    def begin_land(self) -> None:
        """Descend from where the vehicle is; the landing moves the setpoint down itself."""
        self.hold_here()
        self.target_r_I = None
        self.descent = None
        self.touchdown_detector = None

    def cut_motors(self) -> None:
        self.backend.disarm()

    # -- phases -------------------------------------------------------------------------------------
    def mean_hover_thrust_n(self) -> float:
        """Eq. (7): the mean thrust of past hover periods (else of the last 2 s, else m g)."""
        if self.hover_thrusts:
            return float(np.mean(self.hover_thrusts[-2000:]))
        if self.recent_thrusts:
            return float(np.mean(self.recent_thrusts))
        return self.vehicle.hover_thrust_n

    def _phase_step(self, batch: SensorBatch) -> AttitudeCommand | None:
        state = self.state
        elapsed = self.now_s - self.phase_started_s + 1e-9  # ticks land on multiples of dt
        if state == "preflight":
            self._preflight_imu.extend(s.accel_H for s in batch.imu)
            if elapsed >= self.params.takeoff.preflight_s:
                self.fire("start", f"preflight done after {elapsed:.2f} s")
            return None
        if state in FINAL_STATES:
            return None
        if state == "takeoff":
            return self._takeoff(elapsed)
        if state == "safethrust":
            if elapsed > self.params.safe_thrust.timeout_s:
                self.fire("timeout", f"no tracking for {self.params.safe_thrust.timeout_s:.1f} s")
                return self._blind_descent(batch, self.params.safe_thrust.blind_descent_rate_m_s)
            return self._level(self.mean_hover_thrust_n())
        if state == "blindland":
            return self._blind_descent(batch, self.params.safe_thrust.blind_descent_rate_m_s)
        if state == "land":
            return self._land(batch, elapsed)
        if state == "acquire":
            return self._acquire(elapsed)
        return self._tracked_flight(state, elapsed)

    def _level(self, thrust_n: float) -> AttitudeCommand:
        return AttitudeCommand(0.0, 0.0, 0.0, thrust_n)

    def _takeoff(self, elapsed: float) -> AttitudeCommand | None:
        p = self.params.takeoff
        if self.refusal:
            self.fire("refused", self.refusal)
            return None
        if self.pose_good() and self.estimated_height_m() > 0.0:
            self.fire("tracking", "the estimator tracks the takeoff patch")
            return self._control()
        if elapsed > p.timeout_s:
            self.fire("timeout", f"no tracking {p.timeout_s:.1f} s into the blind takeoff")
            return self._blind_descent(self.batch, self.params.safe_thrust.blind_descent_rate_m_s)
        ratio = min(p.max_thrust_ratio, p.start_thrust_ratio + p.ramp_ratio_per_s * elapsed)
        return self._level(ratio * self.vehicle.hover_thrust_n)

    def _acquire(self, elapsed: float) -> AttitudeCommand:
        if self.map_metric():
            self.fire("map_ready", "the map has metric scale")
            return self._control()
        if elapsed > self.params.takeoff.acquire_timeout_s:
            self.fire("timeout", f"no metric map after {self.params.takeoff.acquire_timeout_s:.1f} s "
                                 f"(attempt {self.acquire_attempts + 1})")
            if self.state == "blindland":
                return self._blind_descent(self.batch, self.params.safe_thrust.blind_descent_rate_m_s)
        if self.pose_good():
            return self._control()
        return self._level(self.mean_hover_thrust_n())

    def _tracked_flight(self, state: str, elapsed: float) -> AttitudeCommand:
        arrived = self._advance_setpoint()
        command = self._control()
        rms = self._error_rms()
        full = len(self.errors) == self.errors.maxlen
        if state == "flight_hover":
            converged = arrived and full and rms < self.params.hover.converged_rms_m
            if converged:
                self.hover_thrusts.append(command.thrust_n)
            if converged and self.action is Action.NONE and not self.paused:
                self.fire("converged", f"hover RMS {rms:.3f} m over {len(self.errors)} errors")
        elif state == "flight_waypoint":
            target = self.waypoints[self.waypoint_index]
            if arrived and full and rms < target.acceptance_rms_m and self.action is Action.NONE:
                if self.dwell_since is None:
                    self.dwell_since = self.now_s
                if self.now_s - self.dwell_since >= target.dwell_s:
                    self.fire("reached", f"waypoint {self.waypoint_index} RMS {rms:.3f} m")
            elif elapsed > target.timeout_s:
                self.fire("timeout", f"waypoint {self.waypoint_index} not reached in {target.timeout_s:.0f} s")
        elif state == "flight_realign":
            if full and rms < self.params.hover.converged_rms_m:
                self._realign()
            elif elapsed > self.params.realign.timeout_s:
                self.fire("realigned", f"realign skipped: not level within {self.params.realign.timeout_s:.0f} s")
        return command

    def _realign(self) -> None:
        result = self._realign_result = self.estimator.realign()
        delta = np.asarray(result.delta_r_I, float)
        if result.applied:
            self.controller.shift(delta)
            self.setpoint_r_I = self.setpoint_r_I + delta
            if self.target_r_I is not None:
                self.target_r_I = self.target_r_I + delta
            self.realign_count += 1
        self.distance_since_realign = 0.0
        self.fire("realigned", f"map realigned to gravity: {math.degrees(result.rotation_rad):.2f} deg removed"
                  if result.applied else f"realign not applied: {result.reason}")

    def _control(self) -> AttitudeCommand:
        """Closed-loop position control towards the setpoint; records the error window."""
        pose = self.good_pose
        fresh = self.fresh_pose and pose is not None
        command = self.controller.step(pose.r_I if fresh else None, pose.yaw_rad if fresh else None,
                                       self.setpoint_r_I, self.yaw_ref)
        if fresh:
            self.errors.append(float(np.linalg.norm(pose.r_I - self.setpoint_r_I)))
        self.recent_thrusts.append(command.thrust_n)
        return command

    def _error_rms(self) -> float:
        if not self.errors:
            return math.inf
        return math.sqrt(sum(e * e for e in self.errors) / len(self.errors))

    def _land(self, batch: SensorBatch, elapsed: float) -> AttitudeCommand:
        p = self.params.land
        if self.descent is None and self.estimated_height_m() > p.blind_below_m:
            if self.flags.pose_stale:
                self.fire("lost", f"no pose at {self.estimated_height_m():.2f} m during the landing")
                return self._blind_descent(batch, self.params.safe_thrust.blind_descent_rate_m_s)
            self.setpoint_r_I = self.setpoint_r_I + np.array([0.0, 0.0, p.descent_rate_m_s * self.dt_s])
            return self._control()
        return self._blind_descent(batch, p.descent_rate_m_s, hold_ratio=p.final_thrust_ratio)

    def _blind_descent(self, batch: SensorBatch, rate_m_s: float, hold_ratio: float | None = None
                       ) -> AttitudeCommand | None:
        """Level, open-loop descent (IMU vertical speed, or a fixed thrust ratio) until touchdown."""
        hover = self.mean_hover_thrust_n()
        if self.descent is None:
            self.descent = BlindDescent(self.g_cal, hover, rate_m_s, self.params.safe_thrust.descent_gain,
                                        v_down_m_s=self._pose_descent_rate_m_s(), hold_ratio=hold_ratio)
            self.touchdown_detector = TouchdownDetector(self.g_cal, self.params.land.touchdown_window_s,
                                               self.params.land.touchdown_accel_tol)
        thrust = self.descent.update(batch.imu, batch.attitude)
        if self.touchdown_detector.update(self.now_s, batch.imu, thrust / hover, self.descent.v_down_m_s):
            self.fire("touchdown", "specific force at g with thrust below hover: on the ground")
            return None
        if self.now_s - self.phase_started_s > self.params.land.max_descent_s:
            self.fire("touchdown", f"descent longer than {self.params.land.max_descent_s:.0f} s: motors cut")
            return None
        return self._level(thrust)

    def _pose_descent_rate_m_s(self) -> float:
        """Downward speed from the poses of the last half second (0 without a recent pose)."""
        recent = [(t, z) for t, z in self._heights if t >= self.now_s - 0.6]
        if len(recent) < 2 or recent[-1][0] - recent[0][0] < 0.2:
            return 0.0
        (t0, z0), (t1, z1) = recent[0], recent[-1]
        return (z1 - z0) / (t1 - t0)

    def _write(self, command: AttitudeCommand | None) -> None:
        self.command = command
        if command is None:
            return
        try:
            self.backend.write(command)
        except HalError as exc:
            log.error("t=%.2f command not sent: %s", self.now_s, exc)
