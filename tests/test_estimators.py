"""Estimator plugins: the motion-capture estimator's timing, error model, blind zone and drift; the contract."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from estimators.base import EstimatorContext, TrackingQuality
from estimators.mocap.estimator import MocapEstimator, MocapParams
from hal.frames import R_IH
from hal.sim.backend import SimBackend
from hal.simparams import PhysicsParams, SimParams, WindParams
from hal.types import AttitudeCommand
from tests.estimator_contract import EstimatorContract

IDEAL = PhysicsParams(drag_n_s_m=0.0, tilt_trim_error_rad=(0.0, 0.0), thrust_voltage_exponent=0.0)


def setup(params: MocapParams | None = None, height_m: float = 1.0, seed: int = 4):
    sim = SimBackend(SimParams(physics=IDEAL, wind=WindParams(gust_std_m_s=0.0), start_height_m=height_m), seed=seed)
    context = EstimatorContext(vehicle=sim.vehicle, seed=seed, calibration=sim.camera_calibration(),
                               evaluation=sim.evaluation_channel())
    return sim, MocapEstimator(params, context)


def run(sim, est, duration_s: float, cmd: AttitudeCommand | None = None, dt_s: float = 0.05):
    """Tick at 20 Hz like the executive; return every pose with the truth at its capture time."""
    clock = sim.clock()
    out = []
    if cmd is not None:
        sim.arm()
    for _ in range(int(round(duration_s / dt_s))):
        if cmd is not None:
            sim.write(cmd)
        clock.sleep_until(clock.now() + dt_s)
        for pose in est.update(sim.read()):
            out.append((pose, sim.truth.at(pose.t_capture_s)))
    return out


def hover(sim) -> AttitudeCommand:
    return AttitudeCommand(0.0, 0.0, 0.0, sim.vehicle.hover_thrust_n)


def test_poses_arrive_80_6_ms_after_capture_at_a_jittering_10_to_40_hz():
    sim, est = setup()
    poses = [p for p, _ in run(sim, est, 10.0, hover(sim))]
    assert all(p.t_available_s - p.t_capture_s == pytest.approx(0.0806) for p in poses)
    intervals = np.diff([p.t_capture_s for p in poses])
    assert intervals.min() >= 1 / 40 - 1e-9 and intervals.max() <= 1 / 10 + 1e-9
    assert intervals.std() > 0.01
    assert 120 < len(poses) < 220  # mean of uniform(25 ms, 100 ms) is 62.5 ms: ~160 poses


def test_pose_is_truth_at_capture_plus_white_noise():
    sim, est = setup(MocapParams(position_noise_m=0.002))
    pairs = run(sim, est, 5.0, hover(sim))
    errors = np.array([p.r_I - t.r_I for p, t in pairs if p.has_pose])
    assert np.abs(errors.mean(axis=0)).max() < 0.001
    assert errors.std(axis=0) == pytest.approx([0.002] * 3, rel=0.3)
    yaw_err = [p.yaw_rad - t.euler_rad[2] for p, t in pairs]
    assert np.std(yaw_err) == pytest.approx(0.002, rel=0.3)


def test_no_pose_in_the_blind_zone_near_the_ground():
    sim, est = setup(height_m=0.0)
    poses = [p for p, _ in run(sim, est, 1.0)]
    assert poses and all(p.quality is TrackingQuality.LOST and "too_close" in p.flags for p in poses)
    assert all(p.r_I is None for p in poses)


def test_dropouts_report_lost_for_their_duration():
    sim, est = setup(MocapParams(dropout_rate_hz=0.5, dropout_duration_s=0.3))
    poses = [p for p, _ in run(sim, est, 20.0, hover(sim))]
    lost = [p for p in poses if "dropout" in p.flags]
    assert lost and all(p.quality is TrackingQuality.LOST for p in lost)
    assert 0.05 < len(lost) / len(poses) < 0.3


def test_map_drift_grows_with_distance_and_realign_removes_it_without_a_jump():
    sim, est = setup(MocapParams(map_drift_deg_per_m=2.0, position_noise_m=0.0, attitude_noise_rad=0.0))
    pitch = -0.1
    pairs = run(sim, est, 2.0, AttitudeCommand(0.0, pitch, 0.0, sim.vehicle.hover_thrust_n / math.cos(pitch)))
    pose, truth = pairs[-1]
    travelled = float(np.linalg.norm(truth.r_I - pairs[0][1].r_I))
    assert travelled > 1.0
    R_err = pose.R_IH @ R_IH(*truth.euler_rad).T
    angle = math.degrees(math.acos((np.trace(R_err) - 1) / 2))
    assert angle == pytest.approx(2.0 * travelled, rel=0.15)
    result = est.realign()
    assert result.applied and math.degrees(result.rotation_rad) == pytest.approx(angle, rel=0.05)
    # Immediately after realigning, the next pose continues from the previous one (no lurch),
    # and its attitude agrees with truth again.
    pairs_after = run(sim, est, 0.2, AttitudeCommand(0.0, 0.0, 0.0, sim.vehicle.hover_thrust_n))
    p1, t1 = pairs_after[0]
    assert np.linalg.norm((p1.r_I - pose.r_I) - (t1.r_I - truth.r_I)) < 0.01
    assert abs(p1.yaw_rad - t1.euler_rad[2]) < 1e-6


def test_the_mocap_estimator_refuses_a_backend_without_ground_truth():
    sim = SimBackend(SimParams(), seed=1)
    context = EstimatorContext(vehicle=sim.vehicle, seed=1, calibration=None, evaluation=None)
    with pytest.raises(ValueError, match="evaluation channel"):
        MocapEstimator(None, context)


@pytest.mark.parametrize("bad", [dict(min_rate_hz=50.0), dict(delay_s=-0.1), dict(position_noise_m=-1.0)])
def test_bad_mocap_parameters_are_refused(bad):
    with pytest.raises(ValueError):
        setup(replace(MocapParams(), **bad))


def test_same_seed_same_poses():
    a = [(p.t_capture_s, None if p.r_I is None else tuple(p.r_I)) for p, _ in run(*setup(seed=9), 3.0)]
    b = [(p.t_capture_s, None if p.r_I is None else tuple(p.r_I)) for p, _ in run(*setup(seed=9), 3.0)]
    assert a == b


class TestMocapContract(EstimatorContract):
    def make(self, sim: SimBackend) -> MocapEstimator:
        return MocapEstimator(None, EstimatorContext(sim.vehicle, 3, sim.camera_calibration(), sim.evaluation_channel()))
