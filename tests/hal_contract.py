"""The HAL contract: one test class every backend must pass.

A backend's test module subclasses `HalContract` and implements `make_backend()`; the
vehicle must start disarmed and resting on the ground (or on a bench, for hardware emulators).
A protocol backend's module subclasses `LinkContract` and gives its firmware variants as the
`variant` fixture's params: the whole contract then runs once per (backend setting, emulated firmware)
pair, and the truth checks below catch a backend that reads a variant the wrong way round.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.backend import Clock, HalError, NotSupported, VehicleBackend
from hal.types import AttitudeCommand, CameraCalibration, CommandLimits, SensorBatch


def advance(backend: VehicleBackend, dt_s: float) -> None:
    """Let dt_s pass on the backend's clock."""
    clock = backend.clock()
    clock.sleep_until(clock.now() + dt_s)


def fly(backend: VehicleBackend, thrust_n: float, seconds: float, dt_s: float = 0.05) -> None:
    """Write a level command every tick, as the executive does."""
    for _ in range(round(seconds / dt_s)):
        backend.write(AttitudeCommand(0.0, 0.0, 0.0, thrust_n))
        advance(backend, dt_s)


def tilted_flight_against_truth(backend, roll_rad: float = 0.12, pitch_rad: float = -0.08,
                                yaw_rate_rad_s: float = 0.4) -> dict[str, float]:
    """Arm, climb, then hold a tilt and a yaw rate with the thrust tilt-compensated as the executive does;
    the differences between what the backend reports and the emulated truth (rad, rad/s integrated)."""
    truth, hover = backend.evaluation_channel(), backend.vehicle.hover_thrust_n
    backend.arm()
    fly(backend, 1.15 * hover, 1.0)
    backend.read()
    t0 = backend.clock().now()
    thrust = hover / (math.cos(roll_rad) * math.cos(pitch_rad))
    imu, attitudes = [], []
    for _ in range(20):
        backend.write(AttitudeCommand(roll_rad, pitch_rad, yaw_rate_rad_s, thrust))
        advance(backend, 0.05)
        batch = backend.read()
        imu.extend(batch.imu)
        attitudes.extend([batch.attitude] if batch.attitude is not None else [])
    late = [a for a in attitudes if a.t_s > t0 + 0.5]
    angle_error = max(max(abs(a.roll_rad - truth.at(a.t_s).euler_rad[0]), abs(a.pitch_rad - truth.at(a.t_s).euler_rad[1]))
                      for a in late)
    start, end = truth.at(imu[0].t_s).euler_rad, truth.at(imu[-1].t_s).euler_rad
    integrated = np.sum([_euler_rates(s.gyro_H, truth.at(s.t_s).euler_rad) * (s.t_s - r.t_s)
                         for r, s in zip(imu, imu[1:])], axis=0)
    change = np.array([end[0] - start[0], end[1] - start[1], math.remainder(end[2] - start[2], 2 * math.pi)])
    yaw_reported = math.remainder(attitudes[-1].yaw_rad - attitudes[0].yaw_rad, 2 * math.pi)
    yaw_truth = math.remainder(truth.at(attitudes[-1].t_s).euler_rad[2] - truth.at(attitudes[0].t_s).euler_rad[2],
                               2 * math.pi)
    rate_error = np.abs(integrated - change)
    return {"angle": angle_error, "roll_rate": rate_error[0], "pitch_rate": rate_error[1],
            "yaw_rate": rate_error[2], "yaw": abs(yaw_reported - yaw_truth)}


def _euler_rates(gyro_H, euler) -> np.ndarray:
    """ZYX Euler angle rates of body rates (p, q, r) at the attitude (roll, pitch, yaw)."""
    p, q, r = gyro_H
    c, s, t = math.cos(euler[0]), math.sin(euler[0]), math.tan(euler[1])
    return np.array([p + (q * s + r * c) * t, q * c - r * s, (q * s + r * c) / math.cos(euler[1])])


def vertical_acceleration_change_in_a_tilt(backend, tilt_rad: float = math.radians(30.0)) -> float:
    """Truth vertical acceleration (m/s^2, up) while rolled by `tilt_rad` at thrust m g / cos(tilt), minus
    the same at level hover thrust m g: about zero when the thrust is tilt-compensated exactly once."""
    truth, hover = backend.evaluation_channel(), backend.vehicle.hover_thrust_n
    backend.arm()
    fly(backend, 1.15 * hover, 1.0)
    rates = []
    for roll, thrust in ((0.0, hover), (tilt_rad, hover / math.cos(tilt_rad))):
        for _ in range(6):  # the attitude loop settles
            backend.write(AttitudeCommand(roll, 0.0, 0.0, thrust))
            advance(backend, 0.05)
        v0, t0 = truth.latest().v_I[2], backend.clock().now()
        for _ in range(6):
            backend.write(AttitudeCommand(roll, 0.0, 0.0, thrust))
            advance(backend, 0.05)
        rates.append(-(truth.latest().v_I[2] - v0) / (backend.clock().now() - t0))
    return rates[1] - rates[0]


class HalContract:
    """Behaviour every VehicleBackend guarantees, in SI units."""

    def make_backend(self) -> VehicleBackend:
        raise NotImplementedError

    @pytest.fixture
    def backend(self):
        b = self.make_backend()
        yield b
        b.close()

    advance = staticmethod(advance)

    def test_clock_advances_when_slept(self, backend):
        clock = backend.clock()
        assert isinstance(clock, Clock)
        t0 = clock.now()
        clock.sleep_until(t0 + 0.1)
        assert clock.now() >= t0 + 0.1 - 1e-6

    def test_read_returns_only_data_since_the_previous_read(self, backend):
        first = backend.read()
        self.advance(backend, 0.2)
        second = backend.read()
        assert isinstance(second, SensorBatch)
        assert second.t_s >= first.t_s
        assert second.imu, "an armed or resting vehicle streams IMU samples"
        for sample in second.imu:
            assert first.t_s < sample.t_s <= second.t_s + 1e-9
        for frame in second.frames:
            assert first.t_s < frame.t_capture_s <= second.t_s + 1e-9
        assert backend.read().imu == ()  # nothing new without time passing

    def test_imu_timestamps_strictly_increase(self, backend):
        self.advance(backend, 0.3)
        stamps = [s.t_s for s in backend.read().imu]
        assert len(stamps) >= 2
        assert all(b > a for a, b in zip(stamps, stamps[1:]))

    def test_resting_accelerometer_reads_minus_g_in_si_units(self, backend):
        self.advance(backend, 0.5)
        batch = backend.read()
        accel = np.array([s.accel_H for s in batch.imu])
        assert np.linalg.norm(accel.mean(axis=0)) == pytest.approx(9.81, abs=0.3)
        assert accel.mean(axis=0)[2] < -9.0  # z of H points down: specific force points up
        gyro = np.array([s.gyro_H for s in batch.imu])
        assert np.all(np.abs(gyro.mean(axis=0)) < 0.05)

    def test_battery_voltage_and_link_health_are_reported(self, backend):
        self.advance(backend, 0.1)
        batch = backend.read()
        assert batch.battery_v is not None and 3.0 < batch.battery_v < 60.0
        assert batch.link.connected
        assert batch.link.last_rx_s <= batch.t_s + 1e-9

    def test_attitude_estimate_is_in_radians(self, backend):
        self.advance(backend, 0.1)
        att = backend.read().attitude
        assert att is not None
        for angle in (att.roll_rad, att.pitch_rad, att.yaw_rad):
            assert -math.pi <= angle <= math.pi

    def test_arm_and_disarm_are_reported_and_disarm_is_idempotent(self, backend):
        assert not backend.read().armed
        backend.arm()
        assert backend.read().armed
        backend.disarm()
        backend.disarm()
        assert not backend.read().armed

    def test_commands_are_clamped_to_the_limits(self, backend):
        limits = backend.limits()
        assert isinstance(limits, CommandLimits)
        wild = AttitudeCommand(roll_rad=3.0, pitch_rad=-3.0, yaw_rate_rad_s=100.0, thrust_n=1e4)
        clamped = backend.clamp(wild)
        assert abs(clamped.roll_rad) <= limits.max_tilt_rad
        assert abs(clamped.pitch_rad) <= limits.max_tilt_rad
        assert abs(clamped.yaw_rate_rad_s) <= limits.max_yaw_rate_rad_s
        assert 0.0 <= clamped.thrust_n <= limits.max_thrust_n
        backend.write(wild)  # accepted (clamped), never an exception

    def test_non_finite_commands_cannot_be_built(self):
        with pytest.raises(ValueError):
            AttitudeCommand(float("nan"), 0.0, 0.0, 0.0)
        with pytest.raises(ValueError):
            AttitudeCommand(0.0, 0.0, 0.0, float("inf"))

    def test_a_disarmed_vehicle_stays_on_the_ground_whatever_is_written(self, backend):
        backend.write(AttitudeCommand(0.0, 0.0, 0.0, backend.limits().max_thrust_n))
        self.advance(backend, 0.5)
        accel = np.array([s.accel_H for s in backend.read().imu])
        assert accel.mean(axis=0)[2] == pytest.approx(-9.81, abs=0.3)

    def test_optional_capabilities_have_safe_defaults(self, backend):
        calibration = backend.camera_calibration()
        assert calibration is None or isinstance(calibration, CameraCalibration)
        if not backend.supports_faults():
            with pytest.raises(NotSupported):
                backend.inject_fault("link_drop", duration_s=1.0)
        try:
            backend.evaluation_channel()
        except NotSupported:
            pass

    def test_close_is_idempotent_and_final(self, backend):
        backend.close()
        backend.close()
        with pytest.raises(HalError):
            backend.read()


class LinkContract(HalContract):
    """What every protocol backend on its emulator guarantees besides the HAL contract (hal/linkbackend.py),
    for each firmware variant the subclass's `variant` fixture names (make_backend(variant))."""

    @pytest.fixture
    def variant(self):
        return None

    @pytest.fixture
    def backend(self, variant):
        b = self.make_backend(variant)
        yield b
        b.close()

    def make_backend(self, variant=None) -> VehicleBackend:
        raise NotImplementedError

    def test_reported_attitude_and_rates_agree_with_the_emulated_truth(self, backend):
        """A variant read the wrong way round (mirrored roll, pitch or yaw) must fail here, not fly mirrored."""
        errors = tilted_flight_against_truth(backend)
        assert errors["angle"] < 0.04, errors
        assert max(errors["roll_rate"], errors["pitch_rate"], errors["yaw_rate"]) < 0.04, errors
        assert errors["yaw"] < 0.06, errors

    def test_the_thrust_is_tilt_compensated_exactly_once(self, backend):
        """At 30 deg of roll and m g / cos(30 deg) the vehicle neither climbs nor sinks (ArduPilot's boost)."""
        assert abs(vertical_acceleration_change_in_a_tilt(backend)) < 0.35

    def test_the_barometer_reports_pressure_altitude_in_metres_up(self, backend):
        """SensorBatch.baro: the climb shows in metres, up, whatever the altitude's zero."""
        self.advance(backend, 0.3)
        ground = [s.altitude_m for s in backend.read().baro]
        truth = backend.evaluation_channel()
        h0 = truth.latest().height_m
        backend.arm()
        fly(backend, 1.2 * backend.vehicle.hover_thrust_n, 1.5)
        for _ in range(4):
            backend.write(AttitudeCommand(0.0, 0.0, 0.0, backend.vehicle.hover_thrust_n))
            self.advance(backend, 0.05)
        batch = backend.read()
        assert len(ground) >= 3 and batch.baro, "the barometer streams"
        stamps = [s.t_s for s in batch.baro]
        assert all(b > a for a, b in zip(stamps, stamps[1:])) and stamps[-1] <= batch.t_s + 1e-9
        climbed = np.mean([s.altitude_m - (truth.at(s.t_s).height_m - h0) for s in batch.baro[-5:]])
        assert truth.latest().height_m - h0 > 1.0 and climbed == pytest.approx(np.mean(ground), abs=0.15)

    @pytest.mark.parametrize("fault", ["kill", "link_drop"])
    def test_a_dead_link_is_detected_within_half_a_second(self, backend, fault):
        name = backend.kill_fault if fault == "kill" else fault
        backend.arm()
        fly(backend, 1.1 * backend.vehicle.hover_thrust_n, 1.0)
        t_fault = backend.clock().now()
        backend.inject_fault(name, duration_s=1.0)
        while backend.read().link.connected:
            backend.write(AttitudeCommand(0.0, 0.0, 0.0, backend.vehicle.hover_thrust_n))
            self.advance(backend, 0.01)
        assert backend.clock().now() - t_fault <= 0.5
        self.advance(backend, 1.5)
        batch = backend.read()
        if fault == "link_drop":
            assert batch.link.connected and batch.battery_v is not None  # the radio came back
        else:
            assert not batch.link.connected and batch.battery_v is None and batch.imu == ()

    @pytest.mark.parametrize("timeout_s", [0.05, 0.2001, 1e-4])
    def test_waiting_on_the_link_ends_at_the_timeout_even_between_physics_steps(self, backend, timeout_s):
        """Lockstep time moves in physics steps; a wait whose end falls between two still ends (at the nearer)."""
        half_step_s = 0.5 / backend.emulated.sim.params.physics_rate_hz
        t0 = backend.clock().now()
        assert backend._wait_until(lambda: False, timeout_s) is False
        assert abs(backend.clock().now() - (t0 + timeout_s)) <= half_step_s + 1e-9

    def test_an_unknown_fault_is_a_value_error_naming_it(self, backend):
        assert backend.supports_faults()
        with pytest.raises(ValueError, match="unknown fault 'meteor'"):
            backend.inject_fault("meteor")

    def test_the_emulator_s_world_provides_the_camera_and_ground_truth(self, backend):
        assert backend.camera_calibration() == backend.emulated.sim.camera_calibration()
        assert backend.evaluation_channel() is backend.emulated.sim.truth
