"""The tick: one place that wires one step of the executive on the backend's clock.

HAL read -> estimator update -> health checks -> failsafe policy -> operator commands -> the active
phase (executive.phases) -> HAL write. Observers receive an immutable StepRecord of each step; they
cannot change what the executive does. No wall-clock time is read here.
"""

from __future__ import annotations

import logging
import math
from typing import Iterable

from estimators.base import Estimator, PoseEstimate
from executive.context import MissionContext
from executive.controller import PositionController
from executive.failsafe import Action, FailsafePolicy
from executive.health import BatteryFilter, check_health
from executive.machine import FAILSAFE_TRIGGERS, TRANSITIONS, build_machine
from executive.operator import OperatorInbox
from executive.params import ExecutiveParams, WaypointTarget
from executive.phases import SHIPPED, Phase, groups_of
from executive.records import Observer, StepRecord, Transition
from executive.sensing import update_sensing
from executive.vocabulary import FINAL_STATES, OperatorCommand, State, Trigger
from hal.backend import HalError, VehicleBackend
from hal.types import AttitudeCommand, LinkHealth, SensorBatch
from hal.vehicle import VehicleParams

log = logging.getLogger("executive")
logging.getLogger("transitions").setLevel(logging.ERROR)


class _Model:
    """What pytransitions attaches `state` and the trigger methods to."""

    state: str


class Executive:
    """The mission executive: the machine, the phases and the tick that runs them."""

    def __init__(self, backend: VehicleBackend, estimator: Estimator, controller: PositionController,
                 vehicle: VehicleParams, params: ExecutiveParams, waypoints: list[WaypointTarget],
                 observers: list[Observer] | None = None, snapshots: bool = False,
                 phases: Iterable[type[Phase]] = SHIPPED) -> None:
        self.backend, self.estimator, self.controller = backend, estimator, controller
        self.params = params
        self.observers = list(observers or [])
        self.snapshots = snapshots  # put the estimator's read-only snapshot into each record
        self.clock = backend.clock()
        self.dt_s = controller.dt_s
        self.policy = FailsafePolicy(params.failsafe.clear_s, params.failsafe.hold_timeout_s)
        self.battery = BatteryFilter(params.failsafe.health.battery_filter_s)
        self.inbox = OperatorInbox()
        self._model = _Model()
        self.ctx = MissionContext(backend, estimator, controller, vehicle, params, waypoints, self.fire,
                                  lambda: self._model.state)
        phases = tuple(phases)
        self.phases = {p.state: p() for p in phases}
        rows = TRANSITIONS + tuple(row for p in phases for row in p.rows)
        self.machine = build_machine(self._model, self.ctx, self.phases, rows, groups_of(phases),
                                     self._on_state_change)
        self.now_s = self._t0 = self.ctx.now_s = self.ctx.phase_started_s = self.clock.now()
        self._tick_index = 0
        self._transitions: list[Transition] = []
        self._reason, self._last_source, self._last_trigger = "", "", ""
        self._estimator_error: str | None = None

    # -- running ----------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        return self._model.state

    @property
    def phase(self) -> Phase:
        """The phase of the current state."""
        return self.phases[self.state]

    @property
    def finished(self) -> bool:
        return self.state in FINAL_STATES

    def run(self, max_time_s: float) -> None:
        """Tick until a final state, with the mission time limit enforced (see `step`)."""
        t_end = self.now_s + max_time_s
        while not self.finished and self.now_s < t_end + self.RUN_GRACE_S:
            self.step(t_end)
        if not self.finished:
            log.error("t=%.2f the run ends %.0f s after the mission time limit in %s: the vehicle was never seen to "
                      "land", self.now_s, self.RUN_GRACE_S, self.state)

    RUN_GRACE_S = 120.0  # after the time limit, how long a landing may take before the run (not the motors) stops

    def step(self, t_end_s: float) -> StepRecord:
        """One tick under the time limit: past it, land (on the pose if there is one, else blind). The motors
        are never cut in the air for the clock; the blind landing cannot climb and ends on the ground."""
        if self.now_s >= t_end_s and self.state not in (State.LAND, State.BLINDLAND):
            reason = f"mission time limit reached at {self.now_s:.1f} s"
            if not (self.ctx.map_metric() and self.fire(Trigger.FS_LAND, reason)):
                self.fire(Trigger.FS_BLINDLAND, reason)
        return self.tick()

    def fire(self, trigger: str, reason: str) -> bool:
        """Fire a trigger with the reason to log; True if it changed the state."""
        before = self.state
        self._reason, self._last_source, self._last_trigger = reason, before, str(trigger)
        self._model.trigger(str(trigger))
        return self.state != before

    def operator(self, command: str, source: str = "operator") -> None:
        """Queue a ground-station command (abort, pause, resume); applied at the next tick. Thread-safe."""
        self.inbox.put(command, source)

    def _on_state_change(self) -> None:
        """After every transition: leave the old phase, start the new one, log it."""
        ctx = self.ctx
        self.phases[self._last_source].exit(ctx)
        ctx.phase_started_s = self.now_s
        ctx.errors.clear()
        ctx.dwell_since = None
        self.phase.enter(ctx)
        self._transitions.append(Transition(self.now_s, self._last_source, self.state, self._last_trigger,
                                            self._reason))
        log.info("t=%.2f %s -> %s (%s: %s)", self.now_s, self._last_source, self.state, self._last_trigger,
                 self._reason)

    # -- the tick ---------------------------------------------------------------------------------
    def tick(self) -> StepRecord:
        """One step of the executive."""
        ctx = self.ctx
        self.now_s = ctx.now_s = self.clock.now()
        batch = ctx.batch = self._read()
        poses = self._update_estimator(batch)
        update_sensing(ctx, batch, poses, at_rest=self.state == State.PREFLIGHT)
        ctx.flags = check_health(self.now_s, batch, ctx.poses.latest, ctx.poses.good, ctx.poses.failed,
                                 self.phase.expects_tracking(ctx), self.params.failsafe.health,
                                 self.params.geofence, battery_v=self.battery.update(self.now_s, batch.battery_v),
                                 controller_failed=ctx.progress.controller_failed,
                                 executive_failed=ctx.progress.executive_failed)
        self._watch_link(ctx.flags.link_lost)
        decision = self.policy.update(self.now_s, ctx.flags)
        ctx.action = decision.action
        self._apply_failsafe(decision.action, decision.reasons)
        self._apply_operator()
        command = self._phase_step(batch)
        self._write(command)
        self._forward_vision_pose(poses)
        record = self._record(batch, poses, command)
        ctx.realign_result = self._estimator_error = None
        self._transitions = []
        self._notify(record)
        # Next deadline on the dt grid; ticks missed while something blocked are skipped, not run back to back.
        behind = math.floor((self.clock.now() - self._t0) / self.dt_s + 1e-9)
        self._tick_index = max(self._tick_index + 1, behind + 1)
        self.clock.sleep_until(self._t0 + self._tick_index * self.dt_s)
        return record

    def _watch_link(self, lost: bool) -> None:
        """While the link is down the commands go nowhere: the controller must not integrate what the vehicle
        never did. When it is back, controller and setpoint start again from where the vehicle is."""
        ctx = self.ctx
        if lost and not ctx.link_down:
            ctx.link_down = True
            self.controller.hold(True)
            log.warning("t=%.2f link to the vehicle down: controller held", self.now_s)
        elif not lost and ctx.link_down:
            ctx.link_down = False
            self.controller.hold(False)
            pose = ctx.poses.good
            if pose is not None:
                self.controller.resync(pose.r_I, pose.yaw_rad)
                ctx.hold_here_keeping_target()
            log.warning("t=%.2f link to the vehicle back: controller and setpoint resynced", self.now_s)

    def _read(self) -> SensorBatch:
        """The HAL's batch; a backend that raises is a link that is down for this step."""
        try:
            return self.backend.read()
        except Exception as exc:  # a fault of the link is a health flag, never a crash
            log.error("t=%.2f the backend could not be read (%s: %s)", self.now_s, type(exc).__name__, exc)
            last = self.ctx.batch
            return SensorBatch(self.now_s, (), (), None, None,
                               LinkHealth(False, last.link.last_rx_s if last is not None else 0.0),
                               last.armed if last is not None else False)

    def _phase_step(self, batch: SensorBatch) -> AttitudeCommand | None:
        """The active phase's command; a phase that raises fails the executive over to the blind landing."""
        elapsed = self.now_s - self.ctx.phase_started_s + 1e-9  # ticks land on multiples of dt
        try:
            return self.phase.step(self.ctx, batch, elapsed)
        except Exception as exc:  # never out of the loop with the vehicle in the air
            if not self.ctx.progress.executive_failed:
                log.error("t=%.2f phase %s raised %s: %s; blind landing", self.now_s, self.state,
                          type(exc).__name__, exc)
            self.ctx.progress.executive_failed = True
            if self.state == State.BLINDLAND:  # the last resort failed too: the autopilot's own landing flies
                log.error("t=%.2f no command from the blind landing: the autopilot's loss-of-offboard landing "
                          "takes over", self.now_s)
                return None
            if self.state in FINAL_STATES or self.state == State.PREFLIGHT:
                return None
            return self.ctx.level(self.ctx.thrust.mean_n())  # Eq. (7) for this step; blind landing from the next

    def _notify(self, record: StepRecord) -> None:
        """Hand the record to every observer; one that raises is dropped with a log line, the flight goes on."""
        for observer in list(self.observers):
            try:
                observer(record)
            except Exception as exc:
                log.error("t=%.2f observer %s raised %s: %s; dropped", self.now_s, type(observer).__name__,
                          type(exc).__name__, exc)
                self.observers.remove(observer)

    def _update_estimator(self, batch: SensorBatch) -> list[PoseEstimate]:
        try:
            poses = self.estimator.update(batch)
        except Exception as exc:  # an estimator fault is a health flag, never a crash
            self._estimator_error = f"{type(exc).__name__}: {exc}"
            if not self.ctx.poses.failed:
                log.error("t=%.2f estimator raised %s: %s", self.now_s, type(exc).__name__, exc)
            self.ctx.poses.failed = True
            return []
        self.ctx.poses.take(poses, airborne=self.phase.airborne)
        return poses

    def _apply_failsafe(self, action: Action, reasons: tuple[str, ...]) -> None:
        trigger = FAILSAFE_TRIGGERS.get(action)
        if trigger is not None:
            self.fire(trigger, "failsafe: " + ", ".join(reasons) if reasons else "failsafe")
        else:
            self.phase.all_clear(self.ctx)

    def _apply_operator(self) -> None:
        for command, source in self.inbox.drain():
            log.warning("t=%.2f operator command %s from %s", self.now_s, command, source)
            if command is OperatorCommand.ABORT:
                self.fire(Trigger.OP_ABORT, f"operator abort from {source}")
            elif command is OperatorCommand.PAUSE:
                self.ctx.progress.paused = True
                self.fire(Trigger.OP_PAUSE, f"operator pause from {source}")
            else:
                self.ctx.progress.paused = False

    def _write(self, command: AttitudeCommand | None) -> None:
        if command is None:
            return
        try:
            self.backend.write(command)
        except HalError as exc:
            log.error("t=%.2f command not sent: %s", self.now_s, exc)

    def _forward_vision_pose(self, poses: list[PoseEstimate]) -> None:
        """The newest pose to the autopilot, for backends that take external vision (a no-op elsewhere)."""
        pose = poses[-1] if poses else None
        if pose is None or not pose.has_pose or pose.R_IH is None:
            return
        realigned = self.ctx.realign_result is not None and self.ctx.realign_result.applied
        try:
            self.backend.send_vision_pose(pose.t_capture_s, pose.r_I, pose.R_IH, reset=realigned)
        except HalError as exc:
            log.error("t=%.2f vision pose not sent: %s", self.now_s, exc)

    def _record(self, batch: SensorBatch, poses: list[PoseEstimate], command: AttitudeCommand | None) -> StepRecord:
        ctx = self.ctx
        setpoint, forces = ctx.setpoint.reference_I, self.controller.last_forces_I
        return StepRecord(
            t_s=self.now_s, state=self.state, transitions=tuple(self._transitions), flags=ctx.flags.raised(),
            action=ctx.action.name, pose=poses[-1] if poses else None, poses=tuple(poses),
            setpoint_r_I=None if setpoint is None else tuple(float(v) for v in setpoint),
            command=command, forces_I=None if forces is None else tuple(float(v) for v in forces),
            battery_v=batch.battery_v, imu_count=len(batch.imu), frame_count=len(batch.frames),
            realign_count=ctx.progress.realign_count, batch=batch, realign=ctx.realign_result,
            estimator_error=self._estimator_error, snapshot=self.estimator.snapshot() if self.snapshots else None,
            safe_thrust_n=ctx.thrust.mean_n())
