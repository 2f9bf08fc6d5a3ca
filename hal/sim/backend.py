"""The simulated vehicle and world behind the HAL: a backend below the estimator.

It turns the flight-dynamics state into raw sensor readings (IMU, attitude estimate,
camera frames, battery, link) and keeps ground truth on a separate evaluation channel.
Time advances only when the executive's clock is told to sleep, so runs repeat exactly
for a seed and go much faster than real time (optional real-time pacing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from hal.backend import Clock, HalError, VehicleBackend
from hal.lockstep import RealtimePacer
from hal.sim.camera import CameraParams, CameraRenderer, Exposure, R_HC_DOWN
from hal.sim.dynamics import Battery, PhysicsParams, PointMassVehicle
from hal.sim.faults import REGION_KINDS, TIMED_KINDS, FaultSchedule, FaultSpec
from hal.sim.ground import GroundRegion, GroundSpec, GroundTexture, ground_texture
from hal.sim.sensors import Gusts, ImuModel, ImuParams, NormalStream, WindParams, R_IH, body_rates, specific_force_H
from hal.sim.world import World
from hal.types import (AttitudeCommand, AttitudeEstimate, CameraCalibration, CameraFrame, CommandLimits,
                       ImuSample, LinkHealth, SensorBatch, TruthState)
from hal.vehicle import VehicleParams


@dataclass(frozen=True)
class SimParams:
    """Backend parameters of the simulator, as named in a mission's `backend.params`."""

    physics_rate_hz: float = 600.0
    realtime: bool = False
    start_xy_m: tuple[float, float] = (0.0, 0.0)
    start_height_m: float = 0.0  # > 0 starts airborne (tests), 0 on the landing gear
    start_yaw_rad: float = 0.0
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    imu: ImuParams = field(default_factory=ImuParams)
    camera: CameraParams = field(default_factory=CameraParams)
    wind: WindParams = field(default_factory=WindParams)
    faults: tuple[FaultSpec, ...] = ()
    truth_history_s: float = 3.0  # how far back the evaluation channel can answer `at(t)`
    command_timeout_s: float = 0.1  # vehicle watchdog: an older command is replaced by level attitude

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        positive = {
            "physics_rate_hz": self.physics_rate_hz, "imu.rate_hz": self.imu.rate_hz,
            "imu.attitude_rate_hz": self.imu.attitude_rate_hz, "camera.rate_hz": self.camera.rate_hz,
            "camera.width": self.camera.width, "camera.height": self.camera.height,
            "wind.gust_tau_s": self.wind.gust_tau_s, "truth_history_s": self.truth_history_s,
            "command_timeout_s": self.command_timeout_s,
            "physics.battery_capacity_wh": self.physics.battery_capacity_wh,
            "physics.collision_radius_m": self.physics.collision_radius_m,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"{name}: must be > 0, got {value}")
        if self.physics_rate_hz < 500:
            raise ValueError(f"physics_rate_hz: must be >= 500 for RK4 accuracy, got {self.physics_rate_hz}")
        for name in ("imu.rate_hz", "camera.rate_hz", "imu.attitude_rate_hz"):
            if positive[name] > self.physics_rate_hz:
                raise ValueError(f"{name}: {positive[name]} exceeds physics_rate_hz {self.physics_rate_hz}")
        if not 0 < self.camera.hfov_deg < 170:
            raise ValueError(f"camera.hfov_deg: must be in (0, 170), got {self.camera.hfov_deg}")
        if self.start_height_m < 0:
            raise ValueError(f"start_height_m: must be >= 0, got {self.start_height_m}")
        if self.wind.gust_std_m_s < 0 or self.camera.noise_std < 0:
            raise ValueError("wind.gust_std_m_s and camera.noise_std must be >= 0")
        if not 0 < self.physics.battery_soc_initial <= 1:
            raise ValueError(f"physics.battery_soc_initial: must be in (0, 1], got {self.physics.battery_soc_initial}")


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
        self.params = params = params or SimParams()
        self.vehicle = vehicle = vehicle or VehicleParams()
        params.validate()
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
        rng_wind, rng_imu, rng_att, rng_cam = (np.random.default_rng(s) for s in ss.spawn(4))
        self.gusts = Gusts(params.wind, self.dt_s, rng_wind)
        self.imu = ImuModel(params.imu, rng_imu)
        self._att_noise = NormalStream(rng_att, 3)
        self._cam_rng = rng_cam
        regions = [f for f in params.faults if f.kind in REGION_KINDS]
        self._ground_spec = self._with_fault_regions(self.world.ground, [f for f in regions if f.permanent])
        self._timed_regions = tuple(f for f in regions if not f.permanent)
        self._ground: GroundTexture | None = None
        self._renderers: dict[tuple[int, ...], CameraRenderer] = {}  # by the timed regions painted in
        self._calibration = params.camera.calibration()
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
        self._last_rx_s = 0.0
        self._frame_seq = 0
        self._sample_counts = [1, 1, 1]  # imu, attitude, camera: the next sample's number
        self._steps_per_sample = [params.physics_rate_hz / rate for rate in
                                  (params.imu.rate_hz, params.imu.attitude_rate_hz, params.camera.rate_hz)]
        self._samplers = (self._sample_imu, self._sample_attitude, self._capture_frame)
        self._due = [round(n * steps) for n, steps in zip(self._sample_counts, self._steps_per_sample)]
        self._next_due = min(self._due)
        self._record_truth()

    # -- HAL contract -------------------------------------------------------------------------
    def clock(self) -> Clock:
        return self._clock

    def read(self) -> SensorBatch:
        self._check_open()
        t = self.time_s
        link_up = not self.faults.any_active("link_drop", t)
        if link_up:
            imu, frames, att = tuple(self._imu_buf), tuple(self._frame_buf), self._att_latest
            if imu or frames or att is not None:
                self._last_rx_s = t
        else:
            imu, frames, att = (), (), None
        self._imu_buf, self._frame_buf, self._att_latest = [], [], None
        return SensorBatch(t_s=t, imu=imu, frames=frames, attitude=att,
                           battery_v=self.battery.voltage_v if link_up else None,
                           link=LinkHealth(connected=link_up, last_rx_s=self._last_rx_s),
                           armed=self._armed)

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
        return self._calibration

    def evaluation_channel(self) -> SimTruth:
        return self.truth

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
        """The ground raster (built on first use: only camera rendering needs it)."""
        if self._ground is None:
            self._ground = ground_texture(self._ground_spec)
        return self._ground

    def camera_pose(self, euler: np.ndarray, r_I: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_IC, p_C_I) of the camera for a body attitude and position."""
        R = R_IH(float(euler[0]), float(euler[1]), float(euler[2]))
        return R @ R_HC_DOWN, np.asarray(r_I, float) + R @ np.asarray(self.params.camera.mount_offset_H_m)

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
        cmd = self._cmd
        if self._armed and t_next - self._cmd_time_s > p.command_timeout_s and (cmd.roll_rad or cmd.pitch_rad
                                                                                or cmd.yaw_rate_rad_s):
            # The onboard watchdog: a stale command is not applied; level attitude, thrust held.
            cmd = self._cmd = AttitudeCommand(0.0, 0.0, 0.0, cmd.thrust_n)
            self.truth.events.append((t_next, "command watchdog: stale command replaced by level attitude"))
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
                body.rest_on_ground()
        self.battery.step(thrust, self.dt_s)
        self.step_index += 1
        self._record_truth()
        self._sample_sensors()

    def _contact_and_collisions(self, r_prev: list[float], t: float) -> None:
        s, phys = self.body.state, self.params.physics
        if s[2] >= -phys.gear_height_m:
            tilt = math.acos(max(-1.0, min(1.0, math.cos(s[6]) * math.cos(s[8]))))
            speed = math.sqrt(s[3] ** 2 + s[4] ** 2 + s[5] ** 2)
            if s[5] > phys.crash_speed_m_s or speed > 1.5 * phys.crash_speed_m_s or tilt > phys.crash_tilt_rad:
                self._crash(t, f"crash: ground impact at {s[5]:.2f} m/s down, tilt {math.degrees(tilt):.0f} deg")
            else:
                self.on_ground = True
                # The ground stops the vehicle within one step: the accelerometer feels that impulse.
                self._impact_dv_I = tuple(-v for v in s[3:6])
                self.body.rest_on_ground()
                self.truth.events.append((t, "touchdown"))
            return
        if not self.world.walls:
            return
        near = self.world.near_walls(s[0], s[1], phys.collision_radius_m + 0.05)
        if not near:
            return
        r = np.array(s[0:3])
        for w_index in near:
            if self.world.walls[w_index].collides(r, phys.collision_radius_m):
                self._crash(t, f"crash: hit wall {w_index}")
                return
        for w_index in near:
            opening = self.world.walls[w_index].crossing(np.array(r_prev), r)
            if opening is not None:
                self.truth.events.append((t, f"passed opening {opening} of wall {w_index}"))

    def _crash(self, t: float, reason: str) -> None:
        self.crashed = True
        self._armed = False
        s = self.body.state
        for i in (3, 4, 5, 7, 9):
            s[i] = 0.0
        s[2] = max(s[2], -self.params.physics.gear_height_m)  # a wreck does not sink into the ground
        self.truth.events.append((t, reason))

    def _record_truth(self) -> None:
        self.truth.record(self.step_index, (self.time_s, tuple(self.body.state), self._thrust_n,
                                            self.on_ground, self.crashed))

    def _sample_sensors(self) -> None:
        """Sample each sensor at the first physics step at or after its nominal sample time."""
        k = self.step_index
        if k < self._next_due:
            return
        counts, due = self._sample_counts, self._due
        for i, sample in enumerate(self._samplers):
            if k >= due[i]:
                counts[i] += 1
                due[i] = round(counts[i] * self._steps_per_sample[i])
                sample()
        self._next_due = min(due)

    def _sample_imu(self) -> None:
        s, t, g = self.body.state, self.time_s, self.vehicle.g_m_s2
        if self.on_ground or self.crashed:
            a_I = (0.0, 0.0, 0.0)
            rates = (0.0, 0.0, 0.0)
            if self._impact_dv_I is not None:
                a_I = tuple(dv * self.params.imu.rate_hz for dv in self._impact_dv_I)
                self._impact_dv_I = None
        else:
            c, trim = self._cmd, self.params.physics.tilt_trim_error_rad
            ds = self.body.derivative(s, c.roll_rad + trim[0], c.pitch_rad + trim[1], c.yaw_rate_rad_s,
                                      self._thrust_n, *self._wind_now())
            a_I = (ds[3], ds[4], ds[5])
            rates = body_rates(s[6], s[8], s[7], s[9], ds[10])
        f_H = specific_force_H(s[6], s[8], s[10], (a_I[0], a_I[1], a_I[2] - g))
        extra_a, extra_g = self.faults.imu_bias(t)
        accel, gyro = self.imu.sample(f_H, rates, extra_a, extra_g)
        self._imu_buf.append(ImuSample(t_s=t, accel_H=accel, gyro_H=gyro))

    def _wind_now(self) -> tuple[float, float, float]:
        m, g = self.params.wind.mean_m_s, self.gusts.gust
        return (m[0] + g[0], m[1] + g[1], m[2] + g[2])

    def _sample_attitude(self) -> None:
        s, t, p = self.body.state, self.time_s, self.params.imu
        n = self._att_noise.draw()
        trim = self.params.physics.tilt_trim_error_rad
        # The onboard filter believes the trimmed attitude is level: it reports truth minus trim.
        self._att_latest = AttitudeEstimate(
            t_s=t, roll_rad=s[6] - trim[0] + p.attitude_noise_rad * n[0],
            pitch_rad=s[8] - trim[1] + p.attitude_noise_rad * n[1],
            yaw_rad=_wrap(s[10] + p.yaw_drift_rad_s * t + p.attitude_noise_rad * n[2]))

    def _capture_frame(self) -> None:
        """Queue a frame; its pixels are rendered from this instant's state only if someone looks."""
        t, s = self.time_s, self.body.state
        cam = self.params.camera
        gain = 1.0 + cam.illumination_amplitude * math.sin(2.0 * math.pi * t / cam.illumination_period_s)
        for f in self.faults.active("brightness", t):
            gain *= f.gain
        occluded = max((f.fraction for f in self.faults.active("occlusion", t)), default=0.0)
        margin = CameraRenderer.NOISE_MARGIN
        dx, dy = (int(v) for v in self._cam_rng.integers(0, margin, 2))
        exposure = Exposure(gain=gain, occluded_fraction=occluded,
                            blackout=self.faults.any_active("camera_blackout", t), noise_dx=dx, noise_dy=dy)
        pose = (s[6], s[8], s[10], s[0], s[1], s[2])
        painted = tuple(i for i, f in enumerate(self._timed_regions) if f.active(t))
        self._frame_buf.append(CameraFrame(t, self._frame_seq, cam.width, cam.height,
                                           render=lambda: self._render(pose, exposure, painted)))
        self._frame_seq += 1

    def _render(self, pose: tuple[float, ...], exposure: Exposure, painted: tuple[int, ...] = ()) -> np.ndarray:
        renderer = self._renderers.get(painted)
        if renderer is None:
            ground = self.ground()
            if painted:
                extra = [self._timed_regions[i] for i in painted]
                ground = ground_texture(self._with_fault_regions(self._ground_spec, extra))
            renderer = self._renderers[painted] = CameraRenderer(self.params.camera, ground, self.seed)
        R_IC, p_C = self.camera_pose(np.array(pose[0:3]), np.array(pose[3:6]))
        return renderer.render(R_IC.T.copy(), p_C, exposure)

    def _check_open(self) -> None:
        if self._closed:
            raise HalError("the sim backend is closed")

    @staticmethod
    def _with_fault_regions(ground: GroundSpec, faults: list[FaultSpec]) -> GroundSpec:
        regions = list(ground.regions)
        for f in faults:
            x0, y0, x1, y1 = f.region_m
            regions.append(GroundRegion(f.kind.removesuffix("_region"), x0, y0, x1, y1, f.cell_m))
        return replace(ground, regions=tuple(regions))


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
