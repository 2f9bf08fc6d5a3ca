"""Scripted test doubles for the executive: a backend, an estimator and a controller a test steers by hand."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators.base import Estimator, PoseEstimate, RealignResult, ScaleExcitation, TrackingQuality
from executive.health import Geofence
from executive.params import (FailsafeParams, HoverParams, LandParams, RealignParams, SafeThrustParams,
                              TakeoffParams)
from executive.controller import PositionController
from executive.params import ExecutiveParams, WaypointTarget
from executive.phases import SHIPPED
from executive.tick import Executive
from hal.backend import Clock, VehicleBackend
from hal.types import (AttitudeCommand, AttitudeEstimate, BaroSample, CommandLimits, ImuSample, LinkHealth,
                       SensorBatch)
from hal.vehicle import VehicleParams


class ManualClock(Clock):
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t_s: float) -> None:
        self.t = max(self.t, t_s)


@dataclass
class VerticalWorld:
    """A vertical point mass for the blind phases: the thrust that last got through the link against gravity
    (no drag), the ground at height 0. The IMU reads thrust / m in the air and g on the ground, plus a bias;
    the barometer reads the height plus an offset and noise."""

    height_m: float = 0.0
    v_up_m_s: float = 0.0
    thrust_n: float = 0.0  # applied: the last command that arrived
    mass_kg: float = 1.2
    g: float = 9.81
    accel_bias_m_s2: float = 0.0  # added to the accelerometer's z (body down)
    baro: bool = True
    baro_offset_m: float = 120.0
    baro_noise_m: float = 0.05
    max_height_m: float = 0.0
    max_impact_m_s: float = 0.0
    left_ground_after_landing: bool = False
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(1))
    _landed_once: bool = False

    @property
    def on_ground(self) -> bool:
        return self.height_m <= 0.0 and self.v_up_m_s <= 0.0

    def step(self, dt: float, armed: bool) -> float:
        """Advance dt; returns the specific force along body z (negative up)."""
        thrust = self.thrust_n if armed else 0.0
        if self.on_ground and thrust <= self.mass_kg * self.g:
            self.height_m, self.v_up_m_s = 0.0, 0.0
            return -self.g + self.accel_bias_m_s2
        if self._landed_once and self.height_m <= 0.0:
            self.left_ground_after_landing = True
        self.v_up_m_s += (thrust / self.mass_kg - self.g) * dt
        self.height_m += self.v_up_m_s * dt
        if self.height_m <= 0.0:
            self.max_impact_m_s = max(self.max_impact_m_s, -self.v_up_m_s)
            self.height_m, self.v_up_m_s = 0.0, 0.0
            self._landed_once = True
        self.max_height_m = max(self.max_height_m, self.height_m)
        return -thrust / self.mass_kg + self.accel_bias_m_s2

    def altitude_m(self) -> float:
        return self.height_m + self.baro_offset_m + self.baro_noise_m * float(self.rng.standard_normal())


class ScriptedBackend(VehicleBackend):
    """IMU at 200 Hz reading `specific_force_H` (or, with a `world`, what the world's motion makes it read);
    link, battery and attitude as the test sets them. Commands written while the link is down are lost."""

    description = "test double"

    def __init__(self, world: VerticalWorld | None = None) -> None:
        self._clock = ManualClock()
        self.connected = True
        self.battery_v = 12.0
        self.specific_force_H = (0.0, 0.0, -9.81)
        self.roll_rad = 0.0
        self.armed = False
        self.writes: list[AttitudeCommand] = []
        self.emergency = False  # the motors were stopped by the emergency path
        self.world = world
        self._last_read = 0.0

    def clock(self) -> Clock:
        return self._clock

    def read(self) -> SensorBatch:
        t = self._clock.t
        n = int(round((t - self._last_read) * 200))
        imu, baro = [], []
        for i in range(n):
            t_i = self._last_read + (i + 1) / 200
            force = self.specific_force_H
            if self.world is not None:
                force = (0.0, 0.0, self.world.step(1 / 200, self.armed))
                if self.world.baro and i % 4 == 3:
                    baro.append(BaroSample(t_i, self.world.altitude_m()))
            imu.append(ImuSample(t_i, force, (0.0, 0.0, 0.0)))
        self._last_read = t
        if not self.connected:
            imu, baro = [], []
        return SensorBatch(t_s=t, imu=tuple(imu), frames=(), attitude=AttitudeEstimate(t, self.roll_rad, 0.0, 0.0),
                           battery_v=self.battery_v,
                           link=LinkHealth(self.connected, t if self.connected else 0.0), armed=self.armed,
                           baro=tuple(baro))

    def write(self, cmd: AttitudeCommand) -> None:
        self.writes.append(cmd)
        if self.world is not None and self.connected:
            self.world.thrust_n = cmd.thrust_n

    def arm(self) -> None:
        self.armed = True

    def disarm(self) -> None:
        self.armed = False

    def emergency_disarm(self) -> None:
        self.emergency = True
        self.armed = False

    def limits(self) -> CommandLimits:
        return CommandLimits(0.5, 3.0, 30.0)

    def close(self) -> None:
        pass


class ScriptedEstimator(Estimator):
    """Delivers one pose per update at the position and quality the test sets (no delay)."""

    def __init__(self) -> None:
        self.r_I: np.ndarray | None = None
        self.quality = TrackingQuality.LOST
        self.flags: frozenset[str] = frozenset()
        self.realign_delta = np.zeros(3)
        self.realign_calls = 0
        self.bootstrap_restarts = 0
        self.raises = False
        self.latency_s = 0.0  # capture to delivery
        self.excitation: ScaleExcitation | None = None  # what scale_excitation answers

    def update(self, batch: SensorBatch) -> list[PoseEstimate]:
        if self.raises:
            raise RuntimeError("estimator exploded")
        if self.r_I is None or self.quality is TrackingQuality.LOST:
            return [PoseEstimate(batch.t_s, batch.t_s, TrackingQuality.LOST, flags=self.flags)]
        return [PoseEstimate(batch.t_s - self.latency_s, batch.t_s, self.quality, r_I=self.r_I.copy(),
                             R_IH=np.eye(3), flags=self.flags)]

    def realign(self) -> RealignResult:
        self.realign_calls += 1
        return RealignResult(True, 0.01, self.realign_delta.copy())

    def restart_bootstrap(self) -> bool:
        self.bootstrap_restarts += 1
        return True

    def scale_excitation(self) -> ScaleExcitation | None:
        return self.excitation


@dataclass
class RecordingController(PositionController):
    """Commands a fixed thrust and attitude; remembers resets, shifts and the references it was given."""

    thrust_n: float = 11.77
    period_s: float = 0.05
    attitude_rad: tuple[float, float] = (0.0, 0.0)  # (roll, pitch) it commands
    resets: list = field(default_factory=list)
    shifts: list = field(default_factory=list)
    refs: list = field(default_factory=list)
    holds: list = field(default_factory=list)
    measurements: list = field(default_factory=list)
    resyncs: list = field(default_factory=list)
    last_forces_I: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def dt_s(self) -> float:
        return self.period_s

    def reset(self, r_I, yaw_rad) -> None:
        self.resets.append((np.array(r_I), yaw_rad))

    def step(self, r_I_meas, yaw_meas, r_I_ref, yaw_ref) -> AttitudeCommand:
        self.refs.append(np.array(r_I_ref))
        if r_I_meas is not None:
            self.measurements.append(np.array(r_I_meas))
        return AttitudeCommand(self.attitude_rad[0], self.attitude_rad[1], 0.0, self.thrust_n)

    def shift(self, delta_r_I) -> None:
        self.shifts.append(np.array(delta_r_I))

    def hold(self, hold: bool) -> None:
        self.holds.append(hold)

    def resync(self, r_I, yaw_rad) -> None:
        self.resyncs.append((np.array(r_I), yaw_rad))


def default_params(**overrides) -> ExecutiveParams:
    params = dict(takeoff_height_m=1.0, takeoff=TakeoffParams(), hover=HoverParams(), realign=RealignParams(),
                  land=LandParams(), safe_thrust=SafeThrustParams(), failsafe=FailsafeParams(),
                  geofence=Geofence(), land_at_end=True, cruise_speed_m_s=0.0)
    params.update(overrides)
    return ExecutiveParams(**params)


def waypoints(*xyz: tuple[float, float, float], dwell_s: float = 0.0) -> list[WaypointTarget]:
    return [WaypointTarget(np.array(p, float), 0.10, dwell_s, 30.0) for p in xyz]


class Harness:
    """An Executive wired to the doubles, with helpers to put it in a state and tick."""

    def __init__(self, wps: list[WaypointTarget] | None = None, phases=SHIPPED, world: VerticalWorld | None = None,
                 **params) -> None:
        self.backend = ScriptedBackend(world)
        self.estimator = ScriptedEstimator()
        self.controller = RecordingController()
        self.vehicle = VehicleParams()
        self.ex = Executive(self.backend, self.estimator, self.controller, self.vehicle, default_params(**params),
                            wps if wps is not None else [], phases=phases)
        self.visited: list[str] = []

    def tick(self, n: int = 1):
        record = None
        for _ in range(n):
            record = self.ex.tick()
            self.visited.extend(t.dest for t in record.transitions)
        return record

    def run_for(self, seconds: float):
        return self.tick(int(round(seconds / self.ex.dt_s)))

    def track(self, r_I=(0.0, 0.0, -1.0), quality=TrackingQuality.GOOD) -> None:
        self.estimator.r_I = np.array(r_I, float)
        self.estimator.quality = quality

    def lose(self) -> None:
        self.estimator.quality = TrackingQuality.LOST

    def put(self, state: str, setpoint=(0.0, 0.0, -1.0)) -> None:
        """Jump to a state as if its entry effects had run: tracked, controller engaged, setpoint set."""
        self.backend.armed = True
        self.ctx.setpoint.hold(np.array(setpoint, float))
        self.ex.machine.set_state(state)
        self.ctx.phase_started_s = self.ex.now_s
        self.ctx.errors.clear()

    @property
    def ctx(self):
        return self.ex.ctx

    @property
    def state(self) -> str:
        return self.ex.state
