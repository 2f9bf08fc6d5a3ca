"""The simulated vehicle and world: dynamics against closed forms, sensors, contact, walls, faults."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hal.sim.backend import SimBackend
from hal.sim.sensors import ImuModel
from hal.simparams import (IMU_PROFILES, CameraParams, FaultSpec, ImuParams, PhysicsParams, SimParams,
                           WindParams)
from hal.types import AttitudeCommand
from hal.world import GroundSpec, Opening, Wall, World

CALM = WindParams(gust_std_m_s=0.0)
IDEAL = PhysicsParams(drag_n_s_m=0.0, tilt_trim_error_rad=(0.0, 0.0), thrust_voltage_exponent=0.0)


def ideal_sim(**overrides) -> SimBackend:
    """No drag, no trim error, thrust gain exactly 1, no wind: the paper's model, Eq. (1)-(3)."""
    params = SimParams(physics=IDEAL, wind=CALM, start_height_m=2.0)
    return SimBackend(replace(params, **overrides), seed=1)


def fly(sim: SimBackend, cmd: AttitudeCommand, duration_s: float, dt_s: float = 0.05) -> list:
    """Hold a command, return the truth every dt."""
    clock = sim.clock()
    truths = []
    t_end = clock.now() + duration_s
    while clock.now() < t_end - 1e-9:
        sim.write(cmd)
        clock.sleep_until(clock.now() + dt_s)
        truths.append(sim.truth.latest())
    return truths


def test_hover_trim_thrust_is_m_g():
    sim = ideal_sim()
    sim.arm()
    hover = sim.vehicle.hover_thrust_n
    assert hover == pytest.approx(1.2 * 9.81)
    truths = fly(sim, AttitudeCommand(0.0, 0.0, 0.0, hover), 5.0)
    assert np.allclose(truths[-1].v_I, 0.0, atol=1e-9)
    assert truths[-1].r_I[2] == pytest.approx(-2.0, abs=1e-9)


def test_free_fall_follows_half_g_t_squared():
    sim = ideal_sim(start_height_m=20.0)  # disarmed: no thrust
    truths = fly(sim, AttitudeCommand.idle(), 1.5)
    t = truths[-1].t_s
    assert truths[-1].r_I[2] == pytest.approx(-20.0 + 0.5 * 9.81 * t * t, abs=1e-9)
    assert truths[-1].v_I[2] == pytest.approx(9.81 * t, abs=1e-9)


def _second_order_step(t: np.ndarray, w: float, d: float) -> np.ndarray:
    """Unit step response of w^2 / (s^2 + 2 d w s + w^2), overdamped (d > 1), closed form."""
    s1 = -w * (d - math.sqrt(d * d - 1.0))
    s2 = -w * (d + math.sqrt(d * d - 1.0))
    return 1.0 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2)


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_attitude_step_matches_the_identified_second_order_model(axis):
    sim = ideal_sim()
    sim.arm()
    step = 0.1
    cmd = AttitudeCommand(step if axis == "roll" else 0.0, step if axis == "pitch" else 0.0, 0.0,
                          sim.vehicle.hover_thrust_n)
    truths = fly(sim, cmd, 0.6, dt_s=1.0 / 600)
    t = np.array([x.t_s for x in truths])
    angle = np.array([x.euler_rad[0 if axis == "roll" else 1] for x in truths])
    expected = step * _second_order_step(t, 15.92, 1.22)
    assert np.max(np.abs(angle - expected)) < 0.02 * step


def test_yaw_integrates_the_yaw_rate_command():
    sim = ideal_sim()
    sim.arm()
    truths = fly(sim, AttitudeCommand(0.0, 0.0, 0.5, sim.vehicle.hover_thrust_n), 1.0)
    assert truths[-1].euler_rad[2] == pytest.approx(0.5 * truths[-1].t_s, abs=1e-9)


def test_tilt_accelerates_along_eq_1():
    sim = ideal_sim()
    sim.arm()
    pitch = 0.1
    # Eq. (1)/(4): with pitch theta and thrust m g / cos(theta), a_x = -g tan(theta), a_z = 0.
    truths = fly(sim, AttitudeCommand(0.0, pitch, 0.0, sim.vehicle.hover_thrust_n / math.cos(pitch)), 3.0)
    v = truths[-1].v_I
    assert v[0] < 0 and abs(v[1]) < 1e-9
    a_x = (truths[-1].v_I[0] - truths[-21].v_I[0]) / (truths[-1].t_s - truths[-21].t_s)
    assert a_x == pytest.approx(-9.81 * math.tan(pitch), rel=1e-3)


def test_same_seed_same_trajectory_bit_for_bit_and_other_seed_differs():
    def run(seed: int):
        sim = SimBackend(SimParams(), seed=seed)
        sim.arm()
        clock = sim.clock()
        states, imu = [], []
        for k in range(1, 81):
            sim.write(AttitudeCommand(0.02 * math.sin(k / 7), 0.01, 0.0, 12.2))
            clock.sleep_until(k * 0.05)
            batch = sim.read()
            imu.extend(s.accel_H + s.gyro_H for s in batch.imu)
            states.append(tuple(sim.body.state))
        return states, imu

    a, b, c = run(5), run(5), run(6)
    assert a == b
    assert a != c


def test_sensor_rates_and_timestamps():
    sim = SimBackend(SimParams(), seed=2)
    sim.clock().sleep_until(2.0)
    batch = sim.read()
    stamps = np.array([s.t_s for s in batch.imu])
    assert len(stamps) == 400
    assert np.allclose(np.diff(stamps), 1 / 200, atol=1e-12)
    frames = np.array([f.t_capture_s for f in batch.frames])
    assert len(frames) == 60
    assert np.allclose(np.diff(frames), 1 / 30, atol=1 / 600 + 1e-12)
    assert [f.seq for f in batch.frames] == list(range(60))


def test_frames_are_rendered_only_when_asked_for():
    sim = SimBackend(SimParams(start_height_m=1.0), seed=2)
    sim.clock().sleep_until(0.2)
    frames = sim.read().frames
    assert not any(f.rendered for f in frames)
    image = frames[-1].image
    assert frames[-1].rendered and not frames[0].rendered
    assert image.shape == (480, 752) and image.dtype == np.uint8
    assert image.std() > 10  # a textured ground, not a blank image


def test_camera_blackout_and_occlusion_faults_darken_frames():
    faults = (FaultSpec("camera_blackout", start_s=0.5, duration_s=0.2),
              FaultSpec("occlusion", start_s=1.0, duration_s=0.2, fraction=0.5))
    sim = ideal_sim(start_height_m=1.0, faults=faults)
    sim.arm()
    fly(sim, AttitudeCommand(0.0, 0.0, 0.0, sim.vehicle.hover_thrust_n), 1.3)
    frames = {round(f.t_capture_s, 2): f for f in sim.read().frames}
    dark = [f for t, f in frames.items() if 0.5 <= t < 0.7]
    lit = [f for t, f in frames.items() if t < 0.5]
    half = [f for t, f in frames.items() if 1.0 <= t < 1.2]
    assert dark and all(f.image.mean() < 5 for f in dark)
    assert all(f.image.mean() > 60 for f in lit)
    assert all(f.image[:, :376].std() < 5 and f.image[:, 376:].std() > 10 for f in half)


def test_textureless_and_checker_regions_paint_the_ground():
    faults = (FaultSpec("textureless_region", region_m=(-1.0, -1.0, 1.0, 1.0)),
              FaultSpec("checker_region", region_m=(2.0, -1.0, 4.0, 1.0), cell_m=0.1))
    sim = SimBackend(SimParams(sensors="ideal", start_height_m=0.5, faults=faults), seed=2)
    sim.clock().sleep_until(0.1)
    assert sim.read().frames[-1].image.std() < 4  # noise only, nothing to track
    ground = sim.ground()
    res = ground.spec.resolution_m_px
    u = int((3.0 - ground.spec.x_min_m) / res)
    v = int((0.0 - ground.spec.y_min_m) / res)
    patch = ground.levels[0][v:v + 200, u:u + 200]
    assert set(np.unique(patch)) == {40, 215}


def test_a_region_with_a_time_window_paints_the_ground_only_inside_it():
    fault = FaultSpec("textureless_region", region_m=(-3.0, -3.0, 3.0, 3.0), start_s=0.15, duration_s=0.1)
    assert not fault.permanent and FaultSpec("checker_region", region_m=(0.0, 0.0, 1.0, 1.0)).permanent
    sim = SimBackend(SimParams(sensors="ideal", start_height_m=2.0, faults=(fault,)), seed=2)  # falling, still high
    clock = sim.clock()
    stds = {}
    for t in (0.1, 0.2, 0.3):
        clock.sleep_until(t)
        stds[t] = float(sim.read().frames[-1].image.std())
    assert stds[0.1] > 20 and stds[0.2] < 4 and stds[0.3] > 20


def test_link_drop_withholds_data_and_commands():
    sim = SimBackend(SimParams(faults=(FaultSpec("link_drop", start_s=1.0, duration_s=0.5),)), seed=2)
    clock = sim.clock()
    clock.sleep_until(1.1)
    sim.read()
    clock.sleep_until(1.2)
    batch = sim.read()
    assert not batch.link.connected and batch.imu == () and batch.battery_v is None
    assert batch.link.last_rx_s <= 1.0 + 1e-9
    sim.write(AttitudeCommand(0.0, 0.0, 0.0, 20.0))
    assert sim._cmd.thrust_n == 0.0  # lost on the link
    clock.sleep_until(1.6)
    assert sim.read().link.connected


def test_imu_bias_step_shifts_the_accelerometer():
    bias = FaultSpec("imu_bias_step", start_s=1.0, accel_bias_m_s2=(0.5, 0.0, 0.0))
    sim = SimBackend(SimParams(faults=(bias,)), seed=2)
    sim.clock().sleep_until(2.0)
    imu = sim.read().imu
    before = np.mean([s.accel_H[0] for s in imu if s.t_s < 1.0])
    after = np.mean([s.accel_H[0] for s in imu if s.t_s >= 1.0])
    assert after - before == pytest.approx(0.5, abs=0.02)


def test_gentle_touchdown_lands_and_hard_impact_crashes():
    sim = ideal_sim(start_height_m=0.5)
    sim.arm()
    fly(sim, AttitudeCommand(0.0, 0.0, 0.0, sim.vehicle.hover_thrust_n * 0.9), 3.0)
    assert sim.on_ground and not sim.crashed
    assert any(e == "touchdown" for _, e in sim.truth.events)

    sim = ideal_sim(start_height_m=3.0)  # disarmed from 3 m: 7.7 m/s at impact
    fly(sim, AttitudeCommand.idle(), 2.0)
    assert sim.crashed
    assert any(e.startswith("crash: ground impact") for _, e in sim.truth.events)


def test_window_pass_and_wall_collision():
    wall = Wall(start_m=(2.0, -2.0), end_m=(2.0, 2.0), height_m=2.5,
                openings=(Opening(center_along_m=2.0, center_height_m=1.0, diameter_m=1.0),))
    world = World(walls=(wall,))
    through = np.array([2.0, 0.0, -1.0])
    assert not wall.collides(through, 0.3)
    assert wall.collides(np.array([2.0, 0.35, -1.0]), 0.3)  # sphere sticks out of the hole
    assert wall.collides(np.array([2.0, 1.5, -1.0]), 0.3)
    assert not wall.collides(np.array([1.0, 1.5, -1.0]), 0.3)
    assert wall.crossing(np.array([1.9, 0.0, -1.0]), np.array([2.1, 0.0, -1.0])) == 0
    assert wall.crossing(np.array([1.9, 1.5, -1.0]), np.array([2.1, 1.5, -1.0])) is None

    params = SimParams(physics=IDEAL, wind=CALM, start_height_m=1.0, start_xy_m=(0.0, 0.0))
    sim = SimBackend(params, world=world, seed=1)
    sim.arm()
    pitch = -0.15  # nose down: accelerate along +x towards the window
    fly(sim, AttitudeCommand(0.0, pitch, 0.0, sim.vehicle.hover_thrust_n / math.cos(pitch)), 2.5)
    assert not sim.crashed
    assert any(e.startswith("passed opening 0") for _, e in sim.truth.events)

    params = replace(params, start_xy_m=(0.0, 1.2))
    sim = SimBackend(params, world=world, seed=1)
    sim.arm()
    fly(sim, AttitudeCommand(0.0, pitch, 0.0, sim.vehicle.hover_thrust_n / math.cos(pitch)), 2.5)
    assert sim.crashed and any(e.startswith("crash: hit wall") for _, e in sim.truth.events)


def test_battery_drains_and_thrust_gain_drifts():
    sim = SimBackend(SimParams(start_height_m=1.0), seed=2)
    sim.arm()
    gain0 = None
    clock = sim.clock()
    for k in range(1, 601):
        sim.write(AttitudeCommand(0.0, 0.0, 0.0, sim.vehicle.hover_thrust_n))
        clock.sleep_until(k * 0.1)
        if gain0 is None:
            gain0 = sim.battery.thrust_gain()
    assert sim.battery.thrust_gain() < gain0 - 0.005
    assert sim.read().battery_v < 12.6


def test_wind_gusts_push_a_hovering_vehicle():
    sim = SimBackend(SimParams(physics=replace(IDEAL, drag_n_s_m=0.3), start_height_m=1.0,
                               wind=WindParams(mean_m_s=(1.0, 0.0, 0.0), gust_std_m_s=0.5)), seed=2)
    sim.arm()
    truths = fly(sim, AttitudeCommand(0.0, 0.0, 0.0, sim.vehicle.hover_thrust_n), 5.0)
    assert truths[-1].r_I[0] > 0.5  # blown downwind
    assert abs(truths[-1].r_I[1]) > 1e-4  # gusts are not only along the mean


def test_truth_history_answers_past_times_and_refuses_outside():
    sim = SimBackend(SimParams(start_height_m=1.0, physics=IDEAL), seed=2)
    sim.clock().sleep_until(1.0)
    assert sim.truth.at(0.5).t_s == pytest.approx(0.5)
    with pytest.raises(ValueError):
        sim.truth.at(2.0)


def test_the_sensor_batch_carries_no_ground_truth():
    sim = SimBackend(SimParams(start_height_m=1.0), seed=2)
    sim.clock().sleep_until(0.2)
    batch = sim.read()
    names = set(vars(type(batch))["__dataclass_fields__"])
    assert names == {"t_s", "imu", "frames", "attitude", "battery_v", "link", "armed", "baro"}
    assert not hasattr(batch.frames[0], "pose")


@pytest.mark.parametrize("bad, message", [
    (dict(physics_rate_hz=-10.0), "physics_rate_hz"),
    (dict(physics_rate_hz=200.0), "physics_rate_hz"),
    (dict(imu=ImuParams(rate_hz=-1.0)), "imu.rate_hz"),
    (dict(sensors="perfect"), "sensors: must be one of realistic, ideal"),
])
def test_bad_parameters_name_the_field(bad, message):
    with pytest.raises(ValueError, match=message):
        SimBackend(replace(SimParams(), **bad))


def test_missing_texture_file_is_a_one_line_error(tmp_path):
    sim = SimBackend(SimParams(start_height_m=1.0), world=World(ground=GroundSpec(texture=str(tmp_path / "no.png"))))
    sim.clock().sleep_until(0.1)
    with pytest.raises(FileNotFoundError, match="ground texture file not found"):
        sim.read().frames[0].image


def test_an_image_file_can_be_the_ground(tmp_path):
    import cv2

    image = np.random.default_rng(0).integers(0, 255, (256, 256), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), image)
    sim = SimBackend(SimParams(start_height_m=1.0),
                     world=World(ground=GroundSpec(texture=str(tmp_path / "g.png"), resolution_m_px=0.01)))
    sim.clock().sleep_until(0.1)
    assert sim.read().frames[-1].image.std() > 20


def test_the_autopilot_stops_applying_a_command_100_ms_after_the_last_write_and_holds_its_height():
    sim = ideal_sim()
    sim.arm()
    clock = sim.clock()
    sim.write(AttitudeCommand(0.2, -0.1, 0.3, sim.vehicle.hover_thrust_n))
    clock.sleep_until(0.09)
    assert sim._cmd.roll_rad == 0.2
    clock.sleep_until(0.12)
    assert (sim._cmd.roll_rad, sim._cmd.pitch_rad, sim._cmd.yaw_rate_rad_s) == (0.0, 0.0, 0.0)
    assert sim._cmd.thrust_n == pytest.approx(sim.vehicle.hover_thrust_n, rel=0.02)  # on its climb rate
    assert any(e.startswith("autopilot: offboard commands stale") for _, e in sim.truth.events)
    height = sim.truth_state().height_m
    clock.sleep_until(0.95)  # until the autopilot's loss time (1 s) it holds its height
    assert sim.truth_state().height_m == pytest.approx(height, abs=0.05)


def test_without_offboard_commands_the_autopilot_levels_descends_lands_and_disarms():
    """Issue 13, class 11: the old watchdog held the last thrust for ever (1.1 x hover: 25 m in 10 s)."""
    sim = SimBackend(SimParams(start_height_m=1.0), seed=2)
    sim.arm()
    sim.write(AttitudeCommand(0.05, 0.0, 0.0, 1.1 * sim.vehicle.hover_thrust_n))
    clock = sim.clock()
    highest = 0.0
    for k in range(1, 500):
        clock.sleep_until(k * 0.05)
        highest = max(highest, sim.truth_state().height_m)
    truth = sim.truth_state()
    assert highest < 1.5 and truth.on_ground and not truth.crashed and not sim.armed
    events = [e for _, e in sim.truth.events]
    assert any(e.startswith("autopilot: no offboard command") for e in events)
    assert "autopilot: landed without offboard commands, disarmed" in events


def test_the_barometer_reads_height_changes_with_its_noise_and_drift():
    resting = SimBackend(SimParams(), seed=3)
    resting.clock().sleep_until(1.0)
    still = [s.altitude_m for s in resting.read().baro]
    assert 45 <= len(still) <= 55  # 50 Hz
    assert np.std(still) == pytest.approx(resting.params.baro.noise_m, rel=0.4)
    falling = SimBackend(SimParams(start_height_m=2.0, physics=IDEAL, wind=CALM), seed=3)  # disarmed
    falling.clock().sleep_until(0.1)
    top = np.mean([s.altitude_m for s in falling.read().baro])
    falling.clock().sleep_until(0.5)
    bottom = np.mean([s.altitude_m for s in falling.read().baro[-3:]])
    truth_drop = 2.0 - np.mean([falling.truth.at(t).height_m for t in (0.46, 0.48, 0.5)])
    assert top - bottom == pytest.approx(truth_drop, abs=0.25)


def _imu_at_rest(rate_hz: float, samples: int, seed: int, **figures) -> tuple[np.ndarray, np.ndarray]:
    """(accel error, gyro) of a realistic IMU at rest (the true specific force removed), samples x 3 each."""
    model = ImuModel(ImuParams(rate_hz=rate_hz, **figures).resolved("realistic"), np.random.default_rng(seed))
    f, zero = (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)
    rows = [model.sample(f, zero, zero, zero) for _ in range(samples)]
    return np.array([r[0] for r in rows]) - np.array(f), np.array([r[1] for r in rows])


def _allan_variance(y: np.ndarray, tau0_s: float, clusters: np.ndarray) -> np.ndarray:
    """Overlapping Allan variance of rate samples y (n x axes) at tau = m tau0 for each m, pooled over the axes."""
    theta = np.vstack((np.zeros((1, y.shape[1])), np.cumsum(y, axis=0) * tau0_s))
    return np.array([((theta[2 * m:] - 2 * theta[m:-m] + theta[:-2 * m]) ** 2).mean() / (2 * (m * tau0_s) ** 2)
                     for m in clusters])


def _white_and_walk(taus: np.ndarray, avar: np.ndarray) -> tuple[float, float]:
    """(N, K) of avar(tau) = N^2 / tau + K^2 tau / 3 (white noise and random walk), relative least squares."""
    A = np.column_stack((1.0 / taus, taus / 3.0)) / avar[:, None]
    n2, k2 = np.linalg.lstsq(A, np.ones_like(avar), rcond=None)[0]
    return math.sqrt(max(n2, 0.0)), math.sqrt(max(k2, 0.0))


def test_the_realistic_imu_allan_deviation_matches_its_datasheet_densities():
    """ADIS16448 figures (EuRoC/Kalibr): the noise densities from an hour at 200 Hz (tau 5 ms - 60 s), the bias
    random walks from 1000 h sampled at 0.2 Hz (tau 50 s - 10 h, where the walk dominates), within 10 %."""
    figures = IMU_PROFILES["realistic"]
    accel, gyro = _imu_at_rest(200.0, 200 * 3600, seed=3)
    clusters = np.unique(np.logspace(0, math.log10(200 * 60), 30).astype(int))
    for y, density in ((accel, "accel_noise_density"), (gyro, "gyro_noise_density")):
        N, _ = _white_and_walk(clusters / 200.0, _allan_variance(y, 1 / 200.0, clusters))
        assert N == pytest.approx(figures[density], rel=0.10), density
    accel, gyro = _imu_at_rest(0.2, 720_000, seed=4)
    clusters = np.unique(np.logspace(1, math.log10(7200), 25).astype(int))
    for y, walk in ((accel, "accel_bias_walk"), (gyro, "gyro_bias_walk")):
        _, K = _white_and_walk(clusters * 5.0, _allan_variance(y, 5.0, clusters))
        assert K == pytest.approx(figures[walk], rel=0.10), walk


def test_rotor_vibration_grows_with_thrust_is_off_with_the_motors_and_does_not_alias_to_a_bias():
    quiet = dict(accel_noise_density=0.0, gyro_noise_density=0.0, accel_bias_walk=0.0, gyro_bias_walk=0.0)
    model = ImuModel(ImuParams(vibration_m_s2=0.3, vibration_rad_s=0.01, **quiet), np.random.default_rng(0))
    f, zero = (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)

    def accel(ratio: float, n: int = 4000) -> np.ndarray:
        return np.array([model.sample(f, zero, zero, zero, ratio)[0] for _ in range(n)]) - np.array(f)

    assert np.all(accel(0.0, 100) == 0.0)  # motors off: a vehicle on the pad is still
    hover = accel(1.0)
    # The sampled RMS is the 0.3 m/s^2 tones' after the sensor's mean over its 5 ms sample: sinc(pi f dt) each.
    g1, g2 = math.sin(math.pi * 95 / 200) / (math.pi * 95 / 200), math.sin(2 * math.pi * 95 / 200) / (2 * math.pi * 95 / 200)
    expected = 0.3 * math.sqrt((g1 ** 2 + (0.5 * g2) ** 2) / (1 + 0.25))
    assert np.sqrt((hover ** 2).mean(axis=0)) == pytest.approx([expected] * 3, rel=0.05)
    assert np.sqrt((accel(0.5) ** 2).mean()) < 0.7 * np.sqrt((hover ** 2).mean())  # half the thrust, less shake
    # At the thrust whose blade-pass tone is the sample rate, a point sample would read a constant 0.19 m/s^2.
    aliased = accel((100.0 / 95.0) ** 2)
    assert np.abs(aliased.mean(axis=0)).max() < 0.02


def test_a_sensor_figure_left_out_comes_from_the_profile_and_one_given_stays():
    realistic = SimParams(sensors="realistic", imu=ImuParams(gyro_noise_density=1e-3)).resolved()
    assert realistic.imu.gyro_noise_density == 1e-3
    assert realistic.imu.accel_noise_density == IMU_PROFILES["realistic"]["accel_noise_density"]
    assert realistic.camera.time_offset_s > 0.0
    ideal = SimParams(sensors="ideal").resolved()
    assert ideal.imu.vibration_m_s2 == 0.0 and ideal.camera.time_offset_s == 0.0
    assert ideal.camera.mount_error_rad == (0.0, 0.0, 0.0)


def test_the_camera_mount_is_off_the_calibration_by_its_mount_error():
    sim = SimBackend(replace(SimParams(sensors="realistic"), camera=CameraParams(mount_error_rad=(0.003, -0.002, 0.004))))
    R_IC, _ = sim.camera_pose(np.zeros(3), np.zeros(3))
    R_HC_nominal = np.array(sim.camera.calibration.R_HC)
    angle = math.acos((np.trace(R_HC_nominal.T @ R_IC) - 1.0) / 2.0)
    assert angle == pytest.approx(math.sqrt(0.003 ** 2 + 0.002 ** 2 + 0.004 ** 2), rel=1e-6)


def test_the_fisheye_renders_the_ground_where_opencv_fisheye_projects_it(tmp_path):
    """Gaussian dots on an image-file ground, seen from a tilted, yawed pose through a 150 deg equidistant lens
    with distortion: each dot's image centroid against cv2.fisheye.projectPoints of its world point (0.5 px),
    over the centre and the rim (the rim is sampled from mip levels up to three octaves coarser)."""
    import cv2

    from hal.sim.camera import CameraRenderer, Exposure

    res, size, x_min = 0.003, 4.2, -2.1
    n = int(round(size / res))
    dots = np.array([(x, y) for x in np.arange(-1.6, 1.7, 0.4) for y in np.arange(-1.2, 1.3, 0.4)])
    u, v = np.meshgrid(np.arange(n), np.arange(n))
    texture = np.zeros((n, n))
    for x, y in dots:  # texture pixel (u, v) is at world (x_min + (u + 0.5) res, x_min + (v + 0.5) res)
        du, dv = u - ((x - x_min) / res - 0.5), v - ((y - x_min) / res - 0.5)
        near = (np.abs(du) < 30) & (np.abs(dv) < 30)
        texture[near] += 255.0 * np.exp(-(du[near] ** 2 + dv[near] ** 2) / (2 * 6.0 ** 2))
    path = tmp_path / "dots.png"
    cv2.imwrite(str(path), np.clip(texture, 0, 255).astype(np.uint8))
    camera = CameraParams(lens="fisheye", hfov_deg=150.0, fisheye_k=(0.03, -0.01, 0.002, 0.0), noise_std=0.0,
                          illumination_amplitude=0.0, mount_error_rad=(0.0, 0.0, 0.0))
    sim = SimBackend(SimParams(sensors="realistic", camera=camera, start_height_m=1.0),
                     world=World(ground=GroundSpec(texture=str(path), x_min_m=x_min, y_min_m=x_min, size_m=size,
                                                   resolution_m_px=res)))
    euler, r_I = np.array([0.12, -0.08, 0.4]), np.array([0.1, -0.05, -1.0])
    R_IC, p_C = sim.camera_pose(euler, r_I)
    renderer = CameraRenderer(sim.params.camera, sim.camera.ground(), seed=0)
    image = renderer.render(R_IC.T.copy(), p_C, Exposure(1.0, 0.0, False, 0, 0)).astype(np.float64)
    cal = sim.camera.calibration
    R_CI = R_IC.T
    world = np.column_stack((dots, np.zeros(len(dots))))
    rvec, _ = cv2.Rodrigues(R_CI)
    projected, _ = cv2.fisheye.projectPoints(world.reshape(-1, 1, 3), rvec, -R_CI @ p_C, cal.K, np.array(cal.distortion))
    projected = projected.reshape(-1, 2)
    theta = np.degrees(np.arccos(np.clip((world - p_C) @ R_IC[:, 2] / np.linalg.norm(world - p_C, axis=1), -1, 1)))
    errors, angles = [], []
    for (pu, pv), angle in zip(projected, theta):
        if not (25 <= pu < cal.width - 25 and 25 <= pv < cal.height - 25) or angle > 70:
            continue
        u0, v0 = int(round(pu)), int(round(pv))
        win = image[v0 - 12:v0 + 13, u0 - 12:u0 + 13]
        win = np.clip(win - 0.2 * win.max(), 0, None)
        gu, gv = np.meshgrid(np.arange(u0 - 12, u0 + 13), np.arange(v0 - 12, v0 + 13))
        errors.append(math.hypot((gu * win).sum() / win.sum() - pu, (gv * win).sum() / win.sum() - pv))
        angles.append(angle)
    assert len(errors) >= 30 and max(angles) > 55
    print(f"fisheye render vs cv2.fisheye: {len(errors)} dots to {max(angles):.0f} deg, max {max(errors):.3f} px, "
          f"median {float(np.median(errors)):.3f} px")
    assert max(errors) < 0.5, (max(errors), float(np.median(errors)))


def test_auto_exposure_corrects_a_brightness_step_with_its_lag_and_a_dark_scene_costs_exposure_then_gain():
    from hal.sim.imaging import AutoExposure

    camera = CameraParams().resolved("realistic")
    loop, dt = AutoExposure(camera), 1.0 / camera.rate_hz
    assert loop.step(1.0, dt) == pytest.approx((camera.exposure_s, 1.0, 1.0))
    boosts = [loop.step(3.0, dt)[2] * 3.0 for _ in range(60)]  # a x3 brightness step, seen by frames for 2 s
    assert boosts[0] > 2.5  # the first frame after the step is nearly three times too bright
    tau_frames = camera.auto_exposure_tau_s * camera.rate_hz  # after one time constant 63 % of the log error is gone
    assert math.log(boosts[int(round(tau_frames)) - 1]) == pytest.approx(math.log(3.0) * math.exp(-1.0), rel=0.1)
    assert boosts[-1] == pytest.approx(1.0, abs=0.01)
    for _ in range(90):
        exposure, gain, boost = loop.step(0.1, dt)  # ten times too dark: exposure at its ceiling (x3), then gain
    assert exposure == camera.exposure_max_s and gain == pytest.approx(10.0 / 3.0, rel=1e-3)
    for _ in range(90):
        exposure, gain, boost = loop.step(0.02, dt)  # fifty times: gain at its ceiling too, the frame stays dark
    assert gain == camera.gain_max and boost == pytest.approx(camera.exposure_max_s / camera.exposure_s * 4.0)
    ideal = AutoExposure(CameraParams().resolved("ideal"))
    assert ideal.step(3.0, dt) == (0.0, 1.0, 1.0)


def test_motion_blur_is_the_image_centres_motion_in_the_exposure():
    """A vehicle at 1 m moving 1 m/s along body x: the centre moves f * v / Z * exposure pixels along image -y
    (image y is body -x), so the frame has that blur and an ideal one has none."""
    sim = SimBackend(SimParams(sensors="realistic", start_height_m=1.0), seed=1)
    s = list(sim.body.state)
    s[3] = 1.0  # v_x, the vehicle level at 1 m
    cam = sim.camera
    exposure_s = cam.params.exposure_s
    pose = (s[6], s[8], s[10], s[0], s[1], s[2])
    du, dv = cam._blur_px(pose, s, 0.0, exposure_s)
    depth = 1.0 - cam.params.mount_offset_H_m[2]
    assert math.hypot(du, dv) == pytest.approx(cam.calibration.fx * exposure_s / depth, rel=0.02)
    assert abs(dv) > 10 * abs(du)


def test_a_slow_descent_onto_a_box_lands_on_its_top():
    """A box's top is a floor: descending slowly onto a 0.4 m crate, the gear meets it (touchdown, not a crash)
    and the vehicle rests on it; it lifts off from there. A fast one onto it is a ground impact there."""
    from hal.world import Box

    world = World(boxes=(Box((-0.5, -0.5), (0.5, 0.5), 0.4),))
    for thrust_ratio, crashes in ((0.97, False), (0.0, True)):
        sim = SimBackend(SimParams(physics=IDEAL, wind=CALM, start_height_m=1.2), world=world, seed=1)
        sim.arm()
        hover = sim.vehicle.hover_thrust_n
        fly(sim, AttitudeCommand(0.0, 0.0, 0.0, hover * 0.9), 0.6)  # start down
        fly(sim, AttitudeCommand(0.0, 0.0, 0.0, hover * thrust_ratio), 4.0)
        assert sim.crashed == crashes
        if crashes:
            assert any(e.startswith("crash: ground impact") for _, e in sim.truth.events)
            continue
        assert sim.on_ground and any(e == "touchdown" for _, e in sim.truth.events)
        assert -sim.body.state[2] == pytest.approx(0.4 + sim.params.physics.gear_height_m)
        fly(sim, AttitudeCommand(0.0, 0.0, 0.0, hover * 1.2), 1.0)
        assert not sim.on_ground and -sim.body.state[2] > 0.6


def test_flying_into_a_box_crashes_and_flying_over_it_does_not():
    from hal.world import Box

    world = World(boxes=(Box((1.5, -0.5), (2.5, 0.5), 0.5),))
    pitch = -0.15  # nose down: accelerate along +x towards the box
    for height_m, crashes in ((0.5, True), (1.2, False)):
        sim = SimBackend(SimParams(physics=IDEAL, wind=CALM, start_height_m=height_m), world=world, seed=1)
        sim.arm()
        fly(sim, AttitudeCommand(0.0, pitch, 0.0, sim.vehicle.hover_thrust_n / math.cos(pitch)), 2.5)
        assert sim.crashed == crashes
        assert any(e == "crash: hit box 0" for _, e in sim.truth.events) == crashes


def test_a_box_and_a_wall_render_where_opencv_fisheye_projects_their_outlines(tmp_path):
    """A box's top and sides and a wall with an opening, through the distorted 150 deg lens from a tilted, yawed
    pose, each facet painted one gray: every pixel the render gives the top (or a side) lies within 1 px of where
    cv2.fisheye.projectPoints puts the top's outline (the sides' union), the ground behind the box is hidden, and
    the opening shows the ground behind the wall."""
    import cv2

    from hal.sim.camera import CameraRenderer, Exposure, scene_rays
    from hal.sim.scene import Scene
    from hal.world import Box, Opening, Wall

    path = tmp_path / "dark.png"
    cv2.imwrite(str(path), np.full((256, 256), 10, np.uint8))
    box = Box((0.3, -0.35), (0.75, 0.05), 0.45)
    wall = Wall((1.5, 1.2), (-1.5, 1.2), 2.0, openings=(Opening(1.5, 0.6, 0.5),))
    world = World(ground=GroundSpec(texture=str(path), x_min_m=-3.0, y_min_m=-3.0, size_m=6.0), walls=(wall,),
                  boxes=(box,))
    camera = CameraParams(lens="fisheye", hfov_deg=150.0, fisheye_k=(0.03, -0.01, 0.002, 0.0), noise_std=0.0,
                          illumination_amplitude=0.0, mount_error_rad=(0.0, 0.0, 0.0))
    sim = SimBackend(SimParams(sensors="ideal", camera=camera, start_height_m=1.0), world=world)
    scene = Scene(world)
    grays = {0: 70, 1: 70, 2: 120, 3: 120, 4: 120, 5: 120, 6: 240}  # wall faces, the box's four sides, its top
    for index, gray in grays.items():
        texture = scene.texture(index)
        texture.levels = [np.full_like(level, gray) for level in texture.levels]
    euler, r_I = np.array([0.1, -0.12, 0.2]), np.array([0.05, 0.1, -1.3])
    R_IC, p_C = sim.camera_pose(euler, r_I)
    renderer = CameraRenderer(sim.params.camera, sim.camera.ground(), seed=0, scene=scene)
    assert renderer.scene_rays is scene_rays(renderer.calibration)
    image = renderer.render(R_IC.T.copy(), p_C, Exposure(1.0, 0.0, False, 0, 0))
    cal, R_CI = renderer.calibration, R_IC.T
    rvec, _ = cv2.Rodrigues(R_CI)

    def outline(corners):
        """The projected outline of a planar polygon (its edges sampled densely), as float pixel points."""
        corners = np.asarray(corners, float)
        pts = np.vstack([a + (b - a) * t for a, b in zip(corners, np.roll(corners, -1, axis=0))
                         for t in np.linspace(0.0, 1.0, 200, endpoint=False)])
        uv, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), rvec, -R_CI @ p_C, cal.K, np.array(cal.distortion))
        return uv.reshape(-1, 2).astype(np.float32)

    (xa, ya), (xb, yb), h = box.min_m, box.max_m, -box.height_m
    top = outline([(xa, ya, h), (xb, ya, h), (xb, yb, h), (xa, yb, h)])
    sides = [outline([(x0, y0, 0.0), (x1, y1, 0.0), (x1, y1, h), (x0, y0, h)])
             for (x0, y0), (x1, y1) in [((xa, ya), (xb, ya)), ((xb, ya), (xb, yb)), ((xb, yb), (xa, yb)),
                                         ((xa, yb), (xa, ya))]]

    def distance_inside(poly, u, v):
        return cv2.pointPolygonTest(poly.reshape(-1, 1, 2), (float(u), float(v)), True)

    rows, cols = np.nonzero(image == 240)
    assert len(rows) > 2000
    assert min(distance_inside(top, u, v) for v, u in zip(rows, cols)) > -1.0
    rows, cols = np.nonzero(image == 120)
    assert len(rows) > 500
    assert min(max(distance_inside(side, u, v) for side in sides) for v, u in zip(rows, cols)) > -1.0
    # Every pixel more than a pixel inside the top's outline shows the top: the ground behind is hidden
    vv, uu = np.mgrid[0:cal.height:3, 0:cal.width:3]
    inner = [(v, u) for v, u in zip(vv.ravel(), uu.ravel()) if distance_inside(top, u, v) > 1.0]
    assert inner and all(image[v, u] == 240 for v, u in inner)
    # The opening's centre shows the dark ground behind the wall; the wall beside it is the wall
    centre = outline([wall.center_of(0)] * 2)[0]
    beside = outline([wall.center_of(0) + np.array([0.6, 0.0, 0.0])] * 2)[0]
    assert all(5 < u < cal.width - 5 and 5 < v < cal.height - 5 for u, v in (centre, beside))
    assert image[int(round(centre[1])), int(round(centre[0]))] == 10
    assert image[int(round(beside[1])), int(round(beside[0]))] == 70
