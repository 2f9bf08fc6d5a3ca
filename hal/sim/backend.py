"""The simulated vehicle and world behind the HAL: a backend below the estimator.

It turns the flight-dynamics state into raw sensor readings (IMU, attitude estimate,
camera frames, battery, link) and keeps ground truth on a separate evaluation channel.
Time advances only when the executive's clock is told to sleep, so runs repeat exactly
for a seed and go much faster than real time (optional real-time pacing).
"""

from __future__ import annotations

import numpy as np

from hal.backend import Clock, HalError, VehicleBackend
from hal.lockstep import RealtimePacer
from hal.sim.autopilot import SimAutopilot
from hal.sim.camera import SimCamera
from hal.sim.dynamics import Battery, PointMassVehicle, ground_impact
from hal.sim.faults import FaultSchedule
from hal.sim.ground import GroundTexture
from hal.sim.sensors import Barometer, Gusts, ImuModel, OnboardAttitude, SampleSchedule, specific_force_H
from hal.simparams import TIMED_KINDS, FaultSpec, SimParams
from hal.types import (AttitudeCommand, AttitudeEstimate, CameraCalibration, CameraFrame, CommandLimits,
                       BaroSample, ImuSample, LinkHealth, SensorBatch, TruthState)
from hal.vehicle import VehicleParams
from hal.world import World


class SimClock(Clock):
    """Simulated time: sleeping integrates the world; optionally paced to the wall clock."""

    def __init__(self, sim: "SimBackend") -> None:
        self._sim = sim
        self._pacer = RealtimePacer() if sim.params.realtime else None

    def now(self) -> float:
        return self._sim.time_s

    def sleep_until(self, t_s: float) -> None:
        self._sim.advance_to(t_s)
        if self._pacer is not None:
            self._pacer.pace(self._sim.time_s)


class SimTruth:
    """The evaluation channel: ground truth and world events, never part of SensorBatch."""

    def __init__(self, sim: "SimBackend", history_steps: int) -> None:
        self._sim = sim
        self._ring: list[tuple | None] = [None] * history_steps
        self._n = history_steps
        self.events: list[tuple[float, str]] = []

    def record(self, k: int, entry: tuple) -> None:
        self._ring[k % self._n] = entry

    def latest(self) -> TruthState:
        return self._sim.truth_state()

    def at(self, t_s: float) -> TruthState:
        """Truth at the physics step nearest t_s (within the retained history)."""
        k = int(round(t_s * self._sim.params.physics_rate_hz))
        k_now = self._sim.step_index
        if k > k_now or k < k_now - self._n + 1 or k < 0:
            raise ValueError(f"truth at t={t_s:.4f} s is outside the retained history "
                             f"(now {self._sim.time_s:.4f} s, {self._n} steps kept)")
        entry = self._ring[k % self._n]
        return _truth_from_entry(entry)

    def camera_pose(self, truth: TruthState) -> tuple[np.ndarray, np.ndarray]:
        """(R_IC, p_C_I) of the camera for a truth state."""
        return self._sim.camera_pose(truth.euler_rad, truth.r_I)


def _truth_from_entry(entry: tuple) -> TruthState:
    t, s, thrust, on_ground, crashed = entry
    return TruthState(t_s=t, r_I=np.array(s[0:3]), v_I=np.array(s[3:6]),
                      euler_rad=np.array((s[6], s[8], s[10])), thrust_n=thrust,
                      on_ground=on_ground, crashed=crashed)


class SimBackend(VehicleBackend):
    """Point-mass quadrotor with attitude loop, battery, wind, walls and a rendered downward camera."""

    description = "Simulated quadrotor and world (Eq. 1 + attitude loop, IMU, rendered downward camera)"
    Params = SimParams

    def __init__(self, params: SimParams | None = None, vehicle: VehicleParams | None = None,
                 world: World | None = None, seed: int = 0) -> None:
        self.params = params = (params or SimParams()).resolved()
        self.vehicle = vehicle = vehicle or VehicleParams()
        vehicle.validate()
        self.world = world or World()
        self.seed = seed
        self.dt_s = 1.0 / params.physics_rate_hz
        self.step_index = 0
        self.body = PointMassVehicle(vehicle, params.physics, self.dt_s)
        self.body.state[0], self.body.state[1] = params.start_xy_m
        self.body.state[10] = params.start_yaw_rad
        if params.start_height_m > params.physics.gear_height_m:
            self.body.state[2] = -params.start_height_m
        self.battery = Battery(params.physics)
        self.faults = FaultSchedule(params.faults)
        ss = np.random.SeedSequence(seed)
        rng_wind, rng_imu, rng_att, rng_cam, rng_baro = (np.random.default_rng(s) for s in ss.spawn(5))
        self.gusts = Gusts(params.wind, self.dt_s, rng_wind)
        self.imu = ImuModel(params.imu, rng_imu)
        self.attitude = OnboardAttitude(params.imu, params.physics.tilt_trim_error_rad, rng_att)
        self.baro = Barometer(params.baro, rng_baro)
        self.camera = SimCamera(params.camera, self.world, params.faults, rng_cam, seed)
        self._clock = SimClock(self)
        history = max(2, int(params.truth_history_s * params.physics_rate_hz))
        self.truth = SimTruth(self, history)
        self._armed = False
        self._closed = False
        self.on_ground = self.body.state[2] >= -params.physics.gear_height_m
        self.crashed = False
        self._cmd = AttitudeCommand.idle()
        self._cmd_time_s = 0.0
        self._thrust_n = 0.0
        self._impact_dv_I: tuple[float, float, float] | None = None
        self._imu_buf: list[ImuSample] = []
        self._frame_buf: list[CameraFrame] = []
        self._att_latest: AttitudeEstimate | None = None
        self._baro_buf: list[BaroSample] = []
        self._last_rx_s = 0.0
        self._schedule = SampleSchedule(params.physics_rate_hz, (params.imu.rate_hz, params.imu.attitude_rate_hz,
                                                                 params.camera.rate_hz, params.baro.rate_hz))
        self._samplers = (self._sample_imu, self._sample_attitude, self._capture_frame, self._sample_baro)
        self._baro_buf.append(self.baro.sample(0.0, -self.body.state[2]))  # a board reports a height from power-on
        self.autopilot = SimAutopilot(params.autopilot, self.truth.events)
        self._record_truth()

    # -- HAL contract -------------------------------------------------------------------------
    def clock(self) -> Clock:
        return self._clock

    def read(self) -> SensorBatch:
        self._check_open()
        t = self.time_s
        link_up = not self.faults.any_active("link_drop", t)
        if link_up:
            imu, frames, att, baro = tuple(self._imu_buf), tuple(self._frame_buf), self._att_latest, \
                tuple(self._baro_buf)
            if imu or frames or att is not None:
                self._last_rx_s = t
        else:
            imu, frames, att, baro = (), (), None, ()
        self._imu_buf, self._frame_buf, self._att_latest, self._baro_buf = [], [], None, []
        return SensorBatch(t_s=t, imu=imu, frames=frames, attitude=att,
                           battery_v=self.battery.voltage_v if link_up else None,
                           link=LinkHealth(connected=link_up, last_rx_s=self._last_rx_s),
                           armed=self._armed, baro=baro)

    def write(self, cmd: AttitudeCommand) -> None:
        self._check_open()
        if self.faults.any_active("link_drop", self.time_s):
            return  # lost on the link: the vehicle keeps the last command it received
        self._cmd = self.clamp(cmd)
        self._cmd_time_s = self.time_s

    def arm(self) -> None:
        self._check_open()
        if self.crashed:
            raise HalError("cannot arm: the vehicle has crashed")
        self._armed = True
        self._cmd_time_s = self.time_s  # the autopilot's offboard-loss clock starts at arming
        self._cmd = AttitudeCommand.idle()

    def disarm(self) -> None:
        self._armed = False

    def limits(self) -> CommandLimits:
        v = self.vehicle
        return CommandLimits(max_tilt_rad=v.max_tilt_rad, max_yaw_rate_rad_s=v.max_yaw_rate_rad_s,
                             max_thrust_n=v.max_thrust_n)

    def close(self) -> None:
        self._closed = True

    def camera_calibration(self) -> CameraCalibration:
        return self.camera.calibration

    def evaluation_channel(self) -> SimTruth:
        return self.truth

    def start_pose(self) -> tuple[tuple[float, float], float]:
        return tuple(self.params.start_xy_m), self.params.start_yaw_rad

    def supports_faults(self) -> bool:
        return True

    def inject_fault(self, name: str, **params: float) -> None:
        """Start a timed fault now (region faults must be given before the flight, in the mission)."""
        spec = FaultSpec(kind=name, start_s=self.time_s, **params)
        if spec.kind not in TIMED_KINDS:
            raise ValueError(f"{name} is a ground region; set it in the mission's faults, not in flight")
        self.faults.add(spec)

    # -- simulation -----------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.step_index * self.dt_s

    @property
    def armed(self) -> bool:
        return self._armed

    def advance_to(self, t_s: float) -> None:
        """Integrate physics steps until the simulated time reaches t_s."""
        target = int(round(t_s * self.params.physics_rate_hz))
        while self.step_index < target:
            self._step()

    def ground(self) -> GroundTexture:
        """The ground raster the camera sees (built on first use)."""
        return self.camera.ground()

    def camera_pose(self, euler: np.ndarray, r_I: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_IC, p_C_I) of the camera for a body attitude and position."""
        return self.camera.pose(euler, r_I)

    def truth_state(self) -> TruthState:
        s = self.body.state
        return TruthState(t_s=self.time_s, r_I=np.array(s[0:3]), v_I=np.array(s[3:6]),
                          euler_rad=np.array((s[6], s[8], s[10])), thrust_n=self._thrust_n,
                          on_ground=self.on_ground, crashed=self.crashed,
                          events=tuple(e for _, e in self.truth.events))

    def _step(self) -> None:
        body, p = self.body, self.params
        t_next = (self.step_index + 1) * self.dt_s
        gust_std = p.wind.gust_std_m_s
        for f in self.faults.active("gusts", t_next):
            gust_std = f.gust_std_m_s
        wind = self.gusts.step(gust_std)
        cmd = self._autopilot_command(t_next)
        thrust = max(0.0, cmd.thrust_n * self.battery.thrust_gain()) if self._armed else 0.0
        if self.crashed:
            thrust = 0.0
        self._thrust_n = thrust
        if not self.crashed:
            trim = p.physics.tilt_trim_error_rad
            r_prev = body.state[0:3]
            if self.on_ground and thrust > self.vehicle.hover_thrust_n:
                self.on_ground = False
                self.truth.events.append((t_next, "liftoff"))
            if not self.on_ground:
                body.step(cmd.roll_rad + trim[0], cmd.pitch_rad + trim[1], cmd.yaw_rate_rad_s, thrust, wind)
                self._contact_and_collisions(r_prev, t_next)
            else:
                body.rest_on_ground(self.world.floor_m(body.state[0], body.state[1]))
        self.battery.step(thrust, self.dt_s)
        self.step_index += 1
        self._record_truth()
        self._sample_sensors()

    def _autopilot_command(self, t: float) -> AttitudeCommand:
        """The command in force: the offboard one while fresh, else the onboard autopilot's (SimAutopilot)."""
        if not self._armed:
            self.autopilot.offboard_lost = False
            return self._cmd
        hover = self.vehicle.hover_thrust_n / max(self.battery.thrust_gain(), 1e-6)
        cmd, disarm = self.autopilot.command(t, self._cmd, self._cmd_time_s, self.on_ground, self.body.state[5], hover)
        if disarm:
            self._armed = False
        self._cmd = cmd
        return cmd

    def _contact_and_collisions(self, r_prev: list[float], t: float) -> None:
        s, phys = self.body.state, self.params.physics
        if s[2] >= -(floor := self.world.floor_m(s[0], s[1])) - phys.gear_height_m:  # the ground, or a box's top
            crash = ground_impact(s, phys)
            if crash:
                self._crash(t, crash)
            else:
                self.on_ground = True
                # The ground stops the vehicle within one step: the accelerometer feels that impulse.
                self._impact_dv_I = tuple(-v for v in s[3:6])
                self.body.rest_on_ground(floor)
                self.truth.events.append((t, "touchdown"))
            return
        hit, passed = self.world.sweep(r_prev, s[0:3], phys.collision_radius_m)
        if hit is not None:
            self._crash(t, f"crash: hit {self.world.obstacle_name(hit)}")
        for w_index, opening in passed:
            self.truth.events.append((t, f"passed opening {opening} of wall {w_index}"))

    def _crash(self, t: float, reason: str) -> None:
        self.crashed = True
        self._armed = False
        self.body.wreck(self.world.floor_m(self.body.state[0], self.body.state[1]))
        self.truth.events.append((t, reason))

    def _record_truth(self) -> None:
        self.truth.record(self.step_index, (self.time_s, tuple(self.body.state), self._thrust_n,
                                            self.on_ground, self.crashed))

    def _sample_sensors(self) -> None:
        for i in self._schedule.due(self.step_index):
            self._samplers[i]()

    def _sample_imu(self) -> None:
        s, t, g = self.body.state, self.time_s, self.vehicle.g_m_s2
        if self.on_ground or self.crashed:
            a_I, rates = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
            if self._impact_dv_I is not None:
                a_I = tuple(dv * self.params.imu.rate_hz for dv in self._impact_dv_I)
                self._impact_dv_I = None
        else:
            a_I, rates = self.body.motion(self._cmd, self.params.physics.tilt_trim_error_rad, self._thrust_n,
                                          self.gusts.wind())
        f_H = specific_force_H(s[6], s[8], s[10], (a_I[0], a_I[1], a_I[2] - g))
        extra_a, extra_g = self.faults.imu_bias(t)
        accel, gyro = self.imu.sample(f_H, rates, extra_a, extra_g, self._thrust_n / self.vehicle.hover_thrust_n
                                      if self._armed and not self.crashed else 0.0)
        self._imu_buf.append(ImuSample(t_s=t, accel_H=accel, gyro_H=gyro))

    def _sample_baro(self) -> None:
        self._baro_buf.append(self.baro.sample(self.time_s, -self.body.state[2]))

    def _sample_attitude(self) -> None:
        self._att_latest = self.attitude.estimate(self.time_s, self.body.state)

    def _capture_frame(self) -> None:
        yaw_rate = self._cmd.yaw_rate_rad_s * (not (self.on_ground or self.crashed))
        self._frame_buf.append(self.camera.capture(self.time_s, self.body.state, yaw_rate, self.faults))

    def _check_open(self) -> None:
        if self._closed:
            raise HalError("the sim backend is closed")
