"""The PTAM estimator: frames, bootstrap, map store, scale EKF, realign, quality, failure modes, CLI.

Short flights use a test harness that flies the simulated vehicle with a PD loop on the simulator's
own state (the estimator under test never sees it); the estimator gets only camera frames, IMU
samples and the calibration. Whole missions through the executive are marked sitl.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from estimators.base import EstimatorContext, TrackingQuality
from estimators.ptam.bootstrap import Bootstrapper, BootstrapParams, CameraInI
from estimators.ptam.camera import CameraModel, to_colmap
from estimators.ptam.features import detect_corners, distinctive
from estimators.ptam.frames import MapAlignment, Mount, Pose
from estimators.ptam.estimator import PtamEstimator
from estimators.ptam.mapper import MapperParams
from estimators.ptam.params import PtamParams
from estimators.ptam.quality import QualityMonitor, QualityParams
from estimators.ptam.realign import gravity_correction
from estimators.ptam.scale_ekf import ScaleEkf, ScaleEkfParams
from estimators.ptam.store import MapStoreError, load_map, save_map
from hal.frames import R_IH as euler_to_R, so3_exp, so3_log
from hal.sim.backend import SimBackend
from hal.sim.camera import CameraRenderer, Exposure
from hal.simparams import R_HC_DOWN, FaultSpec, SimParams
from hal.types import AttitudeCommand
from hal.world import GroundSpec, World
from tests.estimator_contract import TICK_S, MapBuildingContract, SimPilot
from tests.store_kills import (Killed, assert_holds, die_in_a_subprocess, save, steps_of_a_save, steps_of_replacing,
                               synthetic_map, tree)

SIM_CAL = SimParams().camera.calibration()


# -- harness ------------------------------------------------------------------------------------------
class Flight(SimPilot):
    """The PTAM estimator under the contract's pilot (blind takeoff, then PD legs on the simulator's state)."""

    def __init__(self, seed: int = 3, faults: tuple = (), params: PtamParams | None = None,
                 sim_params: SimParams | None = None, scramble_truth: bool = False, world: World | None = None) -> None:
        def make(sim: SimBackend) -> PtamEstimator:
            context = EstimatorContext(vehicle=sim.vehicle, seed=seed, calibration=sim.camera_calibration())
            return PtamEstimator(params or PtamParams(), context)

        super().__init__(make, seed, sim_params or SimParams(faults=faults),
                         prepare=_scramble_evaluation_channel if scramble_truth else None, world=world)


class TestPtamContract(MapBuildingContract):
    def make(self, sim: SimBackend) -> PtamEstimator:
        return PtamEstimator(PtamParams(), EstimatorContext(sim.vehicle, 3, sim.camera_calibration()))


def _scramble_evaluation_channel(sim: SimBackend) -> None:
    """Ground truth on the evaluation channel becomes noise (the simulator still records its own)."""
    from hal.types import TruthState

    rng = np.random.default_rng(99)
    real = sim.truth

    class Scrambled:
        events = real.events

        def record(self, k, entry):
            real.record(k, entry)

        def at(self, t_s):
            return TruthState(t_s, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3), 0.0, False, False)

        def latest(self):
            return self.at(sim.time_s)

    sim.truth = Scrambled()
    sim.evaluation_channel = lambda: sim.truth


HOVER_PLAN = [((0.0, 0.0, -1.0), 3.0), ((0.8, 0.0, -1.0), 4.0)]


@pytest.fixture(scope="module")
def hover_flight():
    flight = Flight(seed=3)
    flight.takeoff()
    flight.legs(HOVER_PLAN)
    yield flight
    flight.close()


# -- frames and camera -------------------------------------------------------------------------------------
def test_projection_and_undistortion_are_inverse_and_match_pycolmap():
    camera = CameraModel(640, 480, 400.0, 402.0, 319.5, 241.0, (-0.28, 0.07, 2e-4, -1e-4))
    X = np.array([[0.3, -0.2, 2.0], [-0.5, 0.4, 1.5], [0.0, 0.0, 1.0]])
    uv, front = camera.project(X)
    assert front.all()
    assert np.allclose(camera.normalized(uv), X[:, :2] / X[:, 2:], atol=1e-6)
    colmap_uv = camera.pycolmap_camera().img_from_cam(X)
    assert np.allclose(colmap_uv, to_colmap(uv), atol=1e-6)


def test_the_sim_camera_looks_down_and_the_body_pose_comes_back_from_the_camera_pose():
    mount = Mount(np.array(SIM_CAL.R_HC), np.array(SIM_CAL.t_H_cam_m))
    R_IH = euler_to_R(0.05, -0.03, 0.7)
    r_I = np.array([1.0, 2.0, -1.2])
    R_IC, p_C = mount.camera_from_body(r_I, R_IH)
    assert R_IC[:, 2] @ np.array([0.0, 0.0, 1.0]) > 0.99  # the optical axis points down (+z_I)
    assert p_C[2] == pytest.approx(r_I[2] + 0.05, abs=3e-3)  # 5 cm below the body origin
    r_back, R_back = mount.body_from_camera(R_IC, p_C)
    assert np.allclose(r_back, r_I) and np.allclose(R_back, R_IH)
    alignment = MapAlignment(1.3, so3_exp(np.array([0.01, -0.02, 0.3])), np.array([0.5, -1.0, 0.2]))
    R_again, p_again = alignment.camera_in_I(alignment.camera_in_M(R_IC, p_C))
    assert np.allclose(R_again, R_IC) and np.allclose(p_again, p_C)


def test_a_rotation_about_a_pivot_keeps_the_pivot_in_place():
    alignment = MapAlignment(1.0, np.eye(3), np.zeros(3))
    pivot = np.array([2.0, 1.0, -1.0])
    rotated = alignment.rotated_about(so3_exp(np.array([0.02, -0.01, 0.0])), pivot)
    x_M = alignment.camera_in_M(np.eye(3), pivot).center
    assert np.allclose(rotated.point_to_I(x_M), pivot)


# -- quality, realign, scale EKF ---------------------------------------------------------------------------
def test_quality_needs_a_run_of_strong_frames_and_a_failure_is_lost_at_once():
    q = QualityMonitor(QualityParams(good_after_frames=3, probation_frames=5))
    assert [q.update(True, 150, 0.9) for _ in range(5)][-1] is TrackingQuality.GOOD  # probation at start
    assert q.update(True, 150, 0.9) is TrackingQuality.GOOD
    assert q.update(True, 30, 0.9) is TrackingQuality.GOOD  # one weak frame is tolerated
    assert q.update(True, 30, 0.9) is TrackingQuality.POOR
    assert [q.update(True, 150, 0.9) for _ in range(3)] == [TrackingQuality.POOR] * 2 + [TrackingQuality.GOOD]
    assert q.update(False, 0, 0.0) is TrackingQuality.LOST
    assert [q.update(True, 150, 0.9) for _ in range(5)] == [TrackingQuality.POOR] * 4 + [TrackingQuality.GOOD]
    assert q.update(True, 10, 0.9) is TrackingQuality.LOST  # too few inliers to trust at all


def test_realign_recovers_a_known_tilt_from_the_accelerometer():
    tilt = so3_exp(np.array([0.015, -0.02, 0.0]))  # the estimate is tilted against gravity by this
    true_R = euler_to_R(0.01, 0.0, 0.4)
    f_H = true_R.T @ np.array([0.0, 0.0, -9.81])
    rng = np.random.default_rng(1)
    accel = f_H + rng.normal(0.0, 0.04, (300, 3))
    estimated = np.repeat((tilt @ true_R)[None], 300, axis=0)
    correction = gravity_correction(accel, estimated, np.zeros(3), np.zeros(3), 1.5)
    assert so3_log(correction.R_corr @ tilt) == pytest.approx(np.zeros(3), abs=5e-4)
    assert abs(so3_log(correction.R_corr)[2]) < 1e-9  # never touches yaw


def test_a_realign_that_would_tilt_a_level_ground_is_an_accelerometer_bias_and_is_refused():
    """Fault case 1107 (an accelerometer bias step of 0.43 m/s^2 along x): in a hover the bias reads as 2.5 deg of
    tilt; eight realigns turned the level map off gravity and GOOD poses were 0.12 m off 3 m from the pivot (0.02
    m with the check). The ground under the camera is the second reference: a correction that would tilt a level
    ground is refused; one that levels a ground the map's drift tilted (paper Fig. 10) is applied."""
    from estimators.ptam.realign import ground_disagrees, ground_normal
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.8, 0.8, (150, 2))
    level = np.column_stack((xy, rng.normal(0.0, 0.003, 150)))
    bias = np.array([0.43, -0.13, 0.13])
    accel = np.array([0.0, 0.0, -9.81]) + bias + rng.normal(0.0, 0.04, (300, 3))
    correction = gravity_correction(accel, np.repeat(np.eye(3)[None], 300, axis=0), np.zeros(3), np.zeros(3), 1.5)
    assert math.degrees(correction.angle_rad) == pytest.approx(2.6, abs=0.2)
    assert ground_disagrees(correction.R_corr, ground_normal(level))
    drift = so3_exp(np.array([0.035, 0.0, 0.0]))  # the map drifted 2 deg: the ground in I tilts with it
    drifted = level @ drift.T
    assert not ground_disagrees(drift.T, ground_normal(drifted))  # the true realign levels it
    small = so3_exp(np.array([0.01, 0.0, 0.0]))
    assert not ground_disagrees(small, ground_normal(level))  # 0.6 deg: within the limit
    clutter = np.column_stack((xy, rng.uniform(-0.5, 0.0, 150)))  # no ground plane below: no check
    assert ground_normal(clutter) is None and not ground_disagrees(correction.R_corr, None)


_LISSAJOUS = (np.array([0.7, 0.9, 0.5]), np.array([1.0, 0.8, 0.2]), np.array([2.0, 0.0, -1.0]))
_LEVER = np.array([0.0, 0.0, 0.05])
_TILTED = so3_exp(np.array([0.02, -0.01, 0.5]))


def _lissajous(t):
    w, A, offset = _LISSAJOUS
    return offset + A * np.sin(w * t), A * w * np.cos(w * t), -A * w * w * np.sin(w * t)


def _fly_lissajous(ekf, true_scale, t0_s, t1_s, seed=0):
    """IMU at 200 Hz and visual positions (metric ones divided by the map scale, 2 mm noise) every 7th sample."""
    rng = np.random.default_rng(seed)
    R = _TILTED
    for k in range(int(round(t0_s * 200)) + 1, int(round(t1_s * 200)) + 1):
        t = k / 200.0
        p, v, a = _lissajous(t)
        ekf.predict(t, R.T @ (a - np.array([0.0, 0.0, 9.81])), R)
        if k % 7 == 0:
            ekf.update((p + R @ _LEVER) / true_scale + rng.normal(0.0, 0.002, 3), np.zeros(3), R @ _LEVER)


@pytest.mark.parametrize("true_scale", [1.0, 1.25])
def test_the_scale_ekf_converges_on_a_synthetic_trajectory(true_scale):
    """Visual positions are metric ones divided by the map scale; the EKF must find it from the IMU."""
    ekf = ScaleEkf(ScaleEkfParams(), 9.81)
    p, v, _ = _lissajous(0.0)
    ekf.initialize(0.0, (p + _LEVER) / true_scale - _LEVER, v, 1.0, 0.2)
    _fly_lissajous(ekf, true_scale, 0.0, 30.0)
    assert ekf.scale == pytest.approx(true_scale, rel=0.01)
    assert ekf.scale_std < 0.02


def test_a_reseated_position_keeps_the_scale_uncertain_and_the_scale_still_converges():
    """A position re-seated from the map (p = scale z + t_IM) carries the scale's uncertainty: the next visual
    update must not take the scale as known from it (it did: std 0.036 to 0.007 in one update, and the scale
    then stayed 4-10 % off for whole flights). A 6 % wrong scale, re-seated at once, still converges."""
    true_scale = 1.06
    ekf = ScaleEkf(ScaleEkfParams(), 9.81)
    p, v, _ = _lissajous(0.0)
    seated = (p + _TILTED @ _LEVER) / true_scale - _TILTED @ _LEVER  # read off the map at scale 1
    ekf.initialize(0.0, seated, v, 1.0, 0.05, np.zeros(3), _TILTED @ _LEVER)
    ekf.reset_motion(seated, v, np.zeros(3), _TILTED @ _LEVER)
    std_before = ekf.scale_std
    ekf.update((p + _TILTED @ _LEVER) / true_scale, np.zeros(3), _TILTED @ _LEVER)
    assert ekf.scale_std > 0.9 * std_before
    _fly_lissajous(ekf, true_scale, 0.0, 30.0)
    assert ekf.scale == pytest.approx(true_scale, rel=0.01)


@pytest.mark.xfail(strict=True, reason="open (#13): the linearised ratio z = p / scale drifts along the hover's "
                   "unobservable direction, +0.7 to +1.4 % in 10 s; needs an observability-constrained update")
def test_in_a_hover_the_scale_does_not_creep():
    """A hover does not observe the scale: with exact initial values and zero-mean vision noise (2 mm, no IMU
    noise) the estimate must stay where it started. Eight seeds, 10 s each."""
    creep = []
    for seed in range(8):
        ekf = ScaleEkf(ScaleEkfParams(), 9.81)
        ekf.initialize(0.0, np.array([0.0, 0.0, -0.45]), np.zeros(3), 1.0, 0.02, np.zeros(3), np.zeros(3))
        rng = np.random.default_rng(seed)
        for k in range(1, 2001):
            ekf.predict(k / 200.0, np.array([0.0, 0.0, -9.81]), np.eye(3))
            if k % 7 == 0:
                ekf.update(np.array([0.0, 0.0, -0.45]) + rng.normal(0.0, 0.002, 3), np.zeros(3), np.zeros(3))
        creep.append(ekf.scale - 1.0)
    assert abs(float(np.mean(creep))) < 0.002


def test_across_a_gap_in_the_imu_samples_the_motion_is_unknown_not_integrated():
    """An estimator that stalled 2 s (campaign case 1246: an exception lost its batches) got one sample's rate
    and acceleration integrated over the whole gap, and its next poses were gated out as inconsistent: the
    attitude is stale until vision's is taken whole, and the EKF's position and velocity open up."""
    from estimators.ptam.attitude import AttitudeFilter, AttitudeGains

    attitude = AttitudeFilter(np.eye(3), 0.0, AttitudeGains())
    attitude.propagate(0.005, np.array([0.0, 0.0, 0.5]))
    R_before = attitude.R_IH.copy()
    attitude.propagate(2.2, np.array([0.0, 0.0, 0.5]))
    assert attitude.stale and np.allclose(attitude.R_IH, R_before)
    R_visual = euler_to_R(0.02, -0.01, 0.9)
    attitude.snap(R_visual)
    assert not attitude.stale and np.allclose(attitude.R_IH, R_visual)
    for take in ("correct", "snap_yaw"):  # a tracked or relocalised attitude after a gap is taken whole too
        stale = AttitudeFilter(np.eye(3), 0.0, AttitudeGains())
        stale.propagate(2.2, np.array([0.0, 0.0, 0.5]))
        getattr(stale, take)(R_visual)
        assert not stale.stale and np.allclose(stale.R_IH, R_visual)

    ekf = ScaleEkf(ScaleEkfParams(), 9.81)
    ekf.initialize(0.0, np.zeros(3), np.zeros(3), 1.0, 0.02)
    hover = np.array([0.0, 0.0, -9.81])
    for k in range(1, 200):
        ekf.predict(k * 0.005, hover, np.eye(3))
        if k % 6 == 0:
            assert ekf.update(np.zeros(3), np.zeros(3), np.zeros(3))
    ekf.predict(3.0, hover + np.array([2.0, 0.0, 0.0]), np.eye(3))  # the gap's one sample: not integrated
    assert np.linalg.norm(ekf.velocity) < 0.01
    assert ekf.update(np.array([0.4, 0.1, 0.0]), np.zeros(3), np.zeros(3))  # where vision finds it after the gap


def test_a_reseat_after_seconds_of_dead_reckoning_keeps_the_velocity_open():
    """Lost for 6 s with a 0.05 m/s^2 bias error, the EKF's velocity is 0.3 m/s off and it knows it (std over
    0.3 m/s). Re-seated on a relocalised position, that variance stays, so the next visual positions of a
    vehicle that hovers are taken (at 0.1 m/s they were all gated out) and the velocity comes back."""
    ekf = ScaleEkf(ScaleEkfParams(), 9.81)
    ekf.initialize(0.0, np.array([0.0, 0.0, -1.0]), np.zeros(3), 1.0, 0.02)
    ekf.P[6:9, 6:9] = np.eye(3) * 0.1 ** 2  # a bias opened to a step's std (see `_open_bias`)
    drifting = np.array([0.0, 0.0, -9.81 + 0.05])  # the vehicle hovers; its accelerometer reads 0.05 off
    for k in range(1, 1201):
        ekf.predict(k * 0.005, drifting, np.eye(3))
    assert abs(ekf.velocity[2]) > 0.25 and math.sqrt(ekf.P[5, 5]) > 0.3
    ekf.reset_motion(np.array([0.0, 0.0, -1.0]), ekf.velocity, np.zeros(3), np.zeros(3))
    assert math.sqrt(ekf.P[5, 5]) > 0.3
    taken = []
    for k in range(1201, 1601):
        ekf.predict(k * 0.005, drifting, np.eye(3))
        if k % 7 == 0:
            taken.append(ekf.update(np.array([0.0, 0.0, -1.0]), np.zeros(3), np.zeros(3)))
    assert all(taken) and abs(ekf.velocity[2]) < 0.02
    fresh = ScaleEkf(ScaleEkfParams(), 9.81)  # a velocity known better than a fresh start's is opened to it
    fresh.initialize(0.0, np.zeros(3), np.zeros(3), 1.0, 0.02)
    fresh.P[3:6, 3:6] = np.eye(3) * 1e-6
    fresh.reset_motion(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    assert np.allclose(np.diag(fresh.P)[3:6], ScaleEkfParams().initial_velocity_std_m_s ** 2)


def test_a_drifted_dead_reckoned_height_does_not_say_too_close():
    """The EKF's height says "too close" only while its std is under `height_known_std_m`: lost for seconds it
    drifts (a 3 s blackout: 1 m up, std 1.4 m) and a drifted "too close" kept the tracker from relocalising."""
    from estimators.ptam.attitude import AttitudeFilter, AttitudeGains
    from estimators.ptam.inertial import Inertial

    params = PtamParams()
    inertial = Inertial(params, Mount(np.eye(3), np.zeros(3)), 9.81)
    inertial.attitude = AttitudeFilter(np.eye(3), 0.0, AttitudeGains())
    inertial.ekf.initialize(0.0, np.array([0.0, 0.0, -0.05]), np.zeros(3), 1.0, 0.02)
    assert inertial.too_close()  # 5 cm over the ground, known to 3 mm
    inertial.ekf.P[2, 2] = (0.5 * params.height_known_std_m) ** 2
    assert inertial.too_close()
    inertial.ekf.P[2, 2] = (2.0 * params.height_known_std_m) ** 2
    assert not inertial.too_close()
    inertial.ekf.x[2] = -1.0
    inertial.ekf.P[2, 2] = 0.003 ** 2
    assert not inertial.too_close()


def test_the_rest_detector_averages_the_whole_rest_and_latches_on_the_first_motion():
    """Running sums against numpy's mean over every rest sample (10 min at 200 Hz), then a 0.3 m/s^2 push."""
    from estimators.ptam.imu import RestDetector
    from hal.types import ImuSample

    rng = np.random.default_rng(7)
    detector, seen = RestDetector(), []
    for k in range(200 * 600):
        accel = (0.02, -0.01, -9.81) + rng.normal(0.0, 0.02, 3)
        assert detector.add(ImuSample(t_s=k / 200.0, accel_H=tuple(accel), gyro_H=(0.0, 0.0, 0.0)))
        seen.append(accel)
    np.testing.assert_allclose(detector.mean_accel_H, np.mean(seen, axis=0), atol=1e-9)
    t0 = 600.0
    moved_at = next(k for k in range(100) if not detector.add(ImuSample(
        t_s=t0 + k / 200.0, accel_H=(0.32, -0.01, -9.81), gyro_H=(0.0, 0.0, 0.0))))
    assert detector.moved and moved_at < 20  # within 0.1 s of the push
    np.testing.assert_allclose(detector.mean_accel_H, np.mean(seen + [(0.32, -0.01, -9.81)] * moved_at, axis=0),
                               atol=1e-9)
    t_moved = t0 + moved_at / 200.0  # the window ends with the sample that showed the motion (replayed by the INS)
    assert detector.window[-1].t_s == t_moved and detector.window[0].t_s >= t_moved - 0.2


def _fly_strapdown(tau_s: float, seed: int) -> float:
    """Horizontal position error of the strapdown after 5 s on a tilted pad and 8 s of a rocking hover, with the
    sim's IMU noise densities, an accelerometer bias, a slow gyro bias and an autopilot that believes its trim
    error level (its attitude at 100 Hz with 3 mrad of noise)."""
    from estimators.ptam.imu import Strapdown
    from hal.frames import R_IH, euler_from_matrix, so3_exp
    from hal.types import AttitudeEstimate, ImuSample

    rng = np.random.default_rng(seed)
    g, dt, rest_s = 9.81, 1.0 / 200.0, 5.0
    trim, accel_bias, gyro_bias = np.array([0.01, 0.005]), np.array([0.03, -0.02, 0.01]), np.array([1e-4, -1e-4, 0.0])
    ins = Strapdown(np.zeros(3), 0.0, g)
    R, r, v = R_IH(0.02, -0.01, 0.0), np.zeros(3), np.zeros(3)
    for k in range(int((rest_s + 8.0) / dt)):
        t = k * dt
        flying = t >= rest_s
        w = np.array([0.05 * np.cos(t - rest_s), 0.03 * np.cos(0.7 * (t - rest_s)), 0.0]) if flying else np.zeros(3)
        a_I = np.array([0.1 * np.sin(0.5 * (t - rest_s)), 0.0, 0.0]) if flying else np.zeros(3)
        f_H = R.T @ (a_I - g * np.array([0.0, 0.0, 1.0])) + accel_bias + rng.normal(0.0, 0.003 * 200 ** 0.5, 3)
        gyro = w + (gyro_bias if flying else 0.0) + rng.normal(0.0, 0.0003 * 200 ** 0.5, 3)
        ins.add(ImuSample(t_s=t, accel_H=tuple(f_H), gyro_H=tuple(gyro)))
        if k % 2 == 0:
            roll, pitch, yaw = euler_from_matrix(R)
            noise = rng.normal(0.0, 0.003, 2)
            ins.level_with(AttitudeEstimate(t, roll - trim[0] + noise[0], pitch - trim[1] + noise[1], yaw), tau_s)
        r, v, R = r + v * dt + 0.5 * a_I * dt * dt, v + a_I * dt, R @ so3_exp(w * dt)
    return float(np.linalg.norm(ins.r_I[:2] - r[:2]))


def test_the_strapdowns_tilt_leans_on_the_autopilots_offset_by_their_disagreement_at_rest():
    """The gyro alone tilts by its angle random walk and the position drifts as t^2.5; levelled towards the
    autopilot's attitude plus the offset learnt on the pad (the trim the autopilot thinks level, the accelerometer
    bias the rest levelling took into the tilt) what is left is the rest levelling's and the accelerometer's noise."""
    gyro_only = [_fly_strapdown(0.0, seed) for seed in range(8)]
    aided = [_fly_strapdown(2.0, seed) for seed in range(8)]
    assert np.mean(aided) < 0.6 * np.mean(gyro_only)
    assert max(aided) < 0.2 < max(gyro_only)


# -- features, bootstrap -------------------------------------------------------------------------------------
def _renderer(faults=()):
    sim = SimBackend(SimParams(faults=faults), seed=0)
    return CameraRenderer(sim.params.camera, sim.ground(), 0), sim


def _render(renderer, sim, r_I, euler=(0.0, 0.0, 0.0)):
    R_IC, p_C = sim.camera_pose(np.array(euler), np.array(r_I, float))
    return renderer.render(R_IC.T.copy(), p_C, Exposure(1.0, 0.0, False, 3, 5)), R_IC, p_C


def test_checkerboard_corners_are_not_distinctive_real_textures_are():
    renderer, sim = _renderer((FaultSpec(kind="checker_region", region_m=(2.0, -2.0, 4.0, 2.0)),))
    checker, _, _ = _render(renderer, sim, (3.0, 0.0, -1.0))
    texture, _, _ = _render(renderer, sim, (0.0, 0.3, -1.0))
    c_checker = detect_corners(checker, 200, 12, 0.002)
    c_texture = detect_corners(texture, 200, 12, 0.002)
    assert len(c_checker) > 100 and distinctive(checker, c_checker).mean() < 0.05
    assert distinctive(texture, c_texture).mean() > 0.7


def test_bootstrap_from_a_rendered_climb_is_metric_and_on_the_ground():
    renderer, sim = _renderer()
    camera = CameraModel.from_calibration(sim.camera_calibration())
    boot = Bootstrapper(camera, BootstrapParams(), seed=1)
    result = None
    for h in np.linspace(0.3, 0.5, 9):
        image, R_IC, p_C = _render(renderer, sim, (0.02 * h, -0.01, -h - 0.05), (0.01, -0.005, 0.1))
        result = boot.feed(image, float(h), CameraInI(R_IC, p_C)) or result
        if result:
            break
    assert result is not None, boot.last_failure
    assert result.metric and len(result.the_map.points) >= 60
    z = np.array([p.xyz[2] for p in result.the_map.points.values()])
    assert abs(np.median(z)) < 0.01 and np.percentile(np.abs(z), 90) < 0.03


def test_a_bootstrap_on_drifted_ins_poses_takes_visions_relative_pose_at_the_ins_baseline():
    """Fault case 1239: after 6 s of blind flight the INS baseline was 7 deg off vision's, and the points
    triangulated between the INS poses missed their 2 px (0 of 344 inliers, attempts used up, never tracked).
    The keyframes then take vision's relative pose at the INS baseline (kf1 on the INS): the map is made, its
    ground on z_I = 0 and its last camera where the vehicle is, within centimetres."""
    renderer, sim = _renderer()
    camera = CameraModel.from_calibration(sim.camera_calibration())
    boot = Bootstrapper(camera, BootstrapParams(), seed=1)
    result, true_p_C = None, None
    for h in np.linspace(0.3, 0.5, 9):
        image, R_IC, p_C = _render(renderer, sim, (0.02 * h, -0.01, -h - 0.05), (0.01, -0.005, 0.1))
        drifted = p_C + np.array([0.12 * (h - 0.3), 0.0, 0.0])  # 8 deg off the true baseline's direction
        result, true_p_C = boot.feed(image, float(h), CameraInI(R_IC, drifted)), p_C
        if result:
            break
    assert result is not None, boot.last_failure
    assert result.metric and len(result.the_map.points) >= 60
    xyz = result.alignment.point_to_I(np.array([pt.xyz for pt in result.the_map.points.values()]))
    assert abs(np.median(xyz[:, 2])) < 0.005
    kf2 = result.the_map.keyframes[max(result.the_map.keyframes)]
    assert np.linalg.norm(result.alignment.point_to_I(kf2.center) - true_p_C) < 0.02
    # A smaller drift left more than the 40 points the map needs, but under half the inliers (case 1116: 54 of
    # 367, a map that tracked POOR until the takeoff timed out): the direction is re-estimated then too
    boot = Bootstrapper(camera, BootstrapParams(), seed=1)
    for h in np.linspace(0.3, 0.5, 9):
        image, R_IC, p_C = _render(renderer, sim, (0.02 * h, -0.01, -h - 0.05), (0.01, -0.005, 0.1))
        result = boot.feed(image, float(h), CameraInI(R_IC, p_C + np.array([0.05 * (h - 0.3), 0.0, 0.0])))
        if result:
            break
    assert result is not None and len(result.the_map.points) > 150  # 61 on the INS poses


def _ground_map(z_points, camera_p_C):
    """Points at heights `z_points` under a last keyframe whose camera is at `camera_p_C`."""
    from estimators.ptam.frames import Pose
    from estimators.ptam.mapdata import NO_POINT, Keyframe, Map
    the_map = Map()
    the_map.add_keyframe(Keyframe(2, 0.0, np.zeros((8, 8), np.uint8), Pose.from_center(np.eye(3), camera_p_C),
                                  np.zeros((0, 2)), np.full(0, NO_POINT)))
    rng = np.random.default_rng(3)
    for z in z_points:
        the_map.add_point(np.array([*rng.uniform(-0.5, 0.5, 2), z]), {})
    return the_map


def test_the_bootstrap_map_is_scaled_so_its_ground_lies_where_the_vehicle_started():
    """Points triangulated 12 % too near (ground at -0.06 m under a camera 0.5 m up): the alignment scales the
    map about the last keyframe's camera so the ground lands on z_I = 0 and that camera stays where the INS
    has it; points that do not lie on one plane leave the scale alone."""
    boot = Bootstrapper(CameraModel(100, 80, 100.0, 100.0, 50.0, 40.0), BootstrapParams(), seed=0)
    ins = CameraInI(np.eye(3), np.array([0.1, -0.2, -0.5]))
    flat = _ground_map(np.random.default_rng(4).normal(-0.06, 0.004, 80), ins.p_C)
    alignment = boot._ground_scale(flat, ins)
    z_I = alignment.point_to_I(np.array([pt.xyz for pt in flat.points.values()]))[:, 2]
    assert alignment.scale == pytest.approx(0.5 / 0.44, rel=0.01)
    assert abs(np.median(z_I)) < 0.002
    np.testing.assert_allclose(alignment.point_to_I(ins.p_C), ins.p_C, atol=1e-12)
    scattered = _ground_map(np.random.default_rng(5).uniform(-0.3, 0.2, 80), ins.p_C)
    assert boot._ground_scale(scattered, ins).scale == 1.0


def test_bootstrap_gives_up_after_its_attempts_on_a_blank_ground():
    renderer, sim = _renderer((FaultSpec(kind="textureless_region", region_m=(-20.0, -20.0, 20.0, 20.0)),))  # all the fisheye sees
    camera = CameraModel.from_calibration(sim.camera_calibration())
    boot = Bootstrapper(camera, BootstrapParams(max_attempts=2), seed=1)
    for h in np.linspace(0.3, 0.9, 20):
        image, R_IC, p_C = _render(renderer, sim, (0.0, 0.0, -h))
        assert boot.feed(image, float(h), CameraInI(R_IC, p_C)) is None
    assert "corners" in boot.last_failure


# -- flights ---------------------------------------------------------------------------------------------------
def test_takeoff_hover_and_a_leg_track_within_centimetres(hover_flight):
    f = hover_flight
    good = f.errors()
    assert len(good) > 150
    assert np.sqrt(np.mean(good ** 2)) < 0.02 and good.max() < 0.05
    last = f.poses[-1]
    assert last.quality is TrackingQuality.GOOD and "no_metric_scale" not in last.flags
    assert last.keyframes >= 5 and last.points > 300 and last.scale == pytest.approx(1.0, abs=0.03)
    assert f.estimator.front.tracker.num_tracked <= 200
    first = next(p for p in f.poses if p.has_pose)
    assert "bootstrap_done" in first.flags and -first.r_I[2] > 0.15
    assert all(p.t_available_s >= p.t_capture_s for p in f.poses)


def test_the_estimate_is_unchanged_when_the_evaluation_channel_is_scrambled(hover_flight):
    blind = Flight(seed=3, scramble_truth=True)
    blind.takeoff()
    blind.legs(HOVER_PLAN)
    blind.close()
    assert len(blind.poses) == len(hover_flight.poses)
    for a, b in zip(hover_flight.poses, blind.poses):
        assert a.quality is b.quality and a.t_capture_s == b.t_capture_s
        assert (a.r_I is None and b.r_I is None) or np.array_equal(a.r_I, b.r_I)


def test_the_viewer_snapshot_puts_the_map_on_the_ground_in_I(hover_flight):
    snap = hover_flight.estimator.snapshot()
    assert len(snap.map_points_I) == hover_flight.estimator.front.map_snapshot.num_points > 100
    assert abs(float(np.median(snap.map_points_I[:, 2]))) < 0.02  # the ground is z_I = 0
    assert np.all(snap.keyframes_r_I[:, 2] < -0.1)  # cameras above it
    assert len(snap.tracked_px) > 50 and snap.frame_seq >= 0


def test_the_map_round_trip_keeps_every_keyframe_point_and_observation(hover_flight, tmp_path):
    est = hover_flight.estimator
    the_map = est.runner.the_map()
    saved = save_map(tmp_path / "patch", the_map, est.camera, est.inertial.alignment, est.front.metric)
    save_map(saved, the_map, est.camera, est.inertial.alignment, est.front.metric)  # replacing a map is atomic too
    assert sorted(p.name for p in tmp_path.iterdir()) == ["patch"]
    stored = load_map(saved / "map.json")
    loaded = stored.the_map
    assert sorted(loaded.keyframes) == sorted(the_map.keyframes)
    assert sorted(loaded.points) == sorted(the_map.points)
    for kf_id, kf in the_map.keyframes.items():
        other = loaded.keyframes[kf_id]
        assert np.allclose(other.uv, kf.uv) and np.array_equal(other.point_ids, kf.point_ids)
        assert np.allclose(other.pose.R, kf.pose.R) and np.allclose(other.pose.t, kf.pose.t)
        assert np.array_equal(other.image, kf.image) and np.array_equal(other.descriptors, kf.descriptors)
    for pid, point in the_map.points.items():
        assert loaded.points[pid].observations == point.observations
        assert np.allclose(loaded.points[pid].xyz, point.xyz)
    assert stored.metric and stored.alignment.scale == pytest.approx(est.inertial.alignment.scale)


def test_the_stored_map_opens_in_pycolmap_with_each_point_s_reprojection_error(hover_flight, tmp_path):
    """The documented layout: pycolmap.Reconstruction(DIR / "current" / "sparse"); every point's error is its mean
    reprojection error over its track, recomputed here from the stored cameras, poses and keypoints."""
    import pycolmap

    est = hover_flight.estimator
    saved = save_map(tmp_path / "patch", est.runner.the_map(), est.camera, est.inertial.alignment, est.front.metric)
    rec = pycolmap.Reconstruction(str(saved / "current" / "sparse"))
    assert len(rec.points3D) == len(est.runner.the_map().points) > 100
    errors = []
    for point in rec.points3D.values():
        residuals = []
        for element in point.track.elements:
            image = rec.images[element.image_id]
            xyz_C = image.cam_from_world() * point.xyz
            uv = rec.cameras[image.camera_id].img_from_cam(xyz_C.reshape(1, 3)).ravel()
            residuals.append(np.linalg.norm(uv - image.points2D[element.point2D_idx].xy))
        errors.append((point.error, float(np.mean(residuals))))
    stored, recomputed = np.array(errors).T
    assert np.all(stored >= 0) and np.median(stored) < 2.0
    assert stored == pytest.approx(recomputed, abs=1e-6)


def test_a_missing_map_is_a_one_line_error(tmp_path):
    with pytest.raises(MapStoreError, match="no stored map"):
        load_map(tmp_path / "nothing")


def test_a_save_killed_at_any_step_leaves_a_loadable_map_and_the_next_save_cleans_up(tmp_path):
    """Killed before each of its file-system steps, a save over a map leaves that map (the new one once
    `current` is swapped); the next save leaves exactly what one clean save leaves (no partial versions,
    no stray links, nothing next to the map directory)."""
    old, new = synthetic_map(2, 10), synthetic_map(3, 15, seed=1)
    steps, swap = steps_of_replacing(tmp_path, old, new)
    save(tmp_path / "clean" / "map", old)
    assert len(steps) > 10
    for kill_at in range(len(steps)):
        directory = tmp_path / f"killed-at-{kill_at}" / "map"
        save(directory, old)
        with pytest.raises(Killed), steps_of_a_save(kill_at):
            save(directory, new)
        assert_holds(directory, new if kill_at > swap else old)
        save(directory, old)
        assert_holds(directory, old)
        assert tree(directory.parent) == tree(tmp_path / "clean"), steps[kill_at]


def test_a_save_killed_by_the_os_between_the_renames_leaves_the_previous_map(tmp_path):
    """os._exit in a real subprocess: before the version's rename, between it and the swap, just after."""
    old, new = synthetic_map(2, 10), synthetic_map(3, 15, seed=1)
    steps, swap = steps_of_replacing(tmp_path, old, new)
    save(tmp_path / "clean" / "map", new)
    first_rename = steps.index("replace")
    for kill_at in (first_rename, swap, swap + 1):
        directory = tmp_path / f"died-at-{kill_at}" / "map"
        save(directory, old)
        assert die_in_a_subprocess(directory, kill_at) == 9
        assert_holds(directory, new if kill_at > swap else old)
        save(directory, new)
        assert tree(directory.parent) == tree(tmp_path / "clean")


def test_a_map_in_the_earlier_layout_is_read_and_converted_atomically(tmp_path):
    """A directory holding one map's files directly is read; a save converting it, killed at any step,
    leaves the old map or the new one; done, it leaves what a save into an empty directory leaves."""
    old, new = synthetic_map(2, 10), synthetic_map(3, 15, seed=1)
    legacy = tmp_path / "legacy"
    save(tmp_path / "made", old)
    shutil.copytree(tmp_path / "made" / os.readlink(tmp_path / "made" / "current"), legacy)
    assert_holds(legacy, old)
    shutil.copytree(legacy, tmp_path / "converted")
    with steps_of_a_save() as steps:
        save(tmp_path / "converted", new)
    swap = [i for i, name in enumerate(steps) if name == "replace"][1]
    save(tmp_path / "fresh", new)
    assert tree(tmp_path / "converted") == tree(tmp_path / "fresh")
    for kill_at in range(len(steps)):
        directory = tmp_path / f"legacy-{kill_at}"
        shutil.copytree(legacy, directory)
        with pytest.raises(Killed), steps_of_a_save(kill_at):
            save(directory, new)
        assert load_map(directory).the_map.keyframes.keys() == (new if kill_at > swap else old).keyframes.keys()


def test_a_takeoff_from_a_stored_map_needs_no_bootstrap(hover_flight, tmp_path):
    est = hover_flight.estimator
    saved = save_map(tmp_path / "patch", est.runner.the_map(), est.camera, est.inertial.alignment, est.front.metric)
    flight = Flight(seed=8, params=PtamParams(map_path=str(saved)))
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 2.0)])
    flight.close()
    first = next(p for p in flight.poses if p.has_pose)
    assert {"relocalised", "stored_map"} <= first.flags
    assert not any("bootstrap_done" in p.flags for p in flight.poses)
    assert first.keyframes >= len(est.runner.the_map().keyframes)
    good = flight.errors()
    assert len(good) > 40 and good.max() < 0.04


def test_the_same_seed_flies_the_same_estimates():
    a, b = Flight(seed=5), Flight(seed=5)
    for f in (a, b):
        f.takeoff()
        f.legs([((0.0, 0.0, -0.9), 1.5)])
        f.close()
    assert [(p.quality, None if p.r_I is None else tuple(p.r_I)) for p in a.poses] == \
           [(p.quality, None if p.r_I is None else tuple(p.r_I)) for p in b.poses]


def test_mapping_in_a_process_adopted_at_fixed_frames_flies_the_inline_flight_bit_for_bit():
    inline, process = Flight(seed=5), Flight(seed=5, params=PtamParams(mapping_mode="deterministic_process"))
    for f in (inline, process):
        f.takeoff()
        f.legs([((0.0, 0.0, -0.9), 1.0), ((0.5, 0.0, -0.9), 2.0)])
    assert process.estimator.front.map_snapshot.num_keyframes >= 3
    the_map = process.estimator.runner.the_map()  # the mapper process's map is the inline mapper's
    assert sorted(the_map.points) == sorted(inline.estimator.runner.the_map().points)
    for f in (inline, process):
        f.close()
    assert not process.estimator.runner._process.is_alive()
    assert [(p.quality, p.flags, None if p.r_I is None else tuple(p.r_I)) for p in inline.poses] == \
           [(p.quality, p.flags, None if p.r_I is None else tuple(p.r_I)) for p in process.poses]


def test_a_two_second_blackout_is_lost_then_relocalised():
    flight = Flight(seed=4, faults=(FaultSpec(kind="camera_blackout", start_s=7.0, duration_s=2.0),))
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 8.0)])
    flight.close()
    during = [p for p in flight.poses if 7.05 <= p.t_capture_s < 8.95]
    assert during and all(p.quality is TrackingQuality.LOST and p.r_I is None for p in during)
    after = [p for p in flight.poses if p.t_capture_s >= 9.0 - 1e-6]
    assert any("relocalised" in p.flags for p in after)
    assert after[-1].quality is TrackingQuality.GOOD
    assert after[-1].keyframes >= during[0].keyframes  # the map survived
    assert flight.errors().max() < 0.04  # never a confident wrong pose


def _yaw_error_deg(pose, truth) -> float:
    yaw = math.atan2(pose.R_IH[1, 0], pose.R_IH[0, 0])
    return abs(math.degrees((yaw - truth.euler_rad[2] + math.pi) % (2 * math.pi) - math.pi))


@pytest.mark.parametrize("gain, duration_s", [(0.5, math.inf), (2.0, math.inf), (0.3, 1.0), (3.0, 1.5)])
def test_an_exposure_step_is_tracked_through_and_never_wrong(gain, duration_s):
    """An exposure step (x0.3 to x3, short or lasting) is divided out before tracking: no frame is lost
    to it, tracking is GOOD again at once, and every GOOD pose stays within centimetres of the truth."""
    step = FaultSpec(kind="brightness", start_s=7.0, duration_s=duration_s, gain=gain)
    flight = Flight(seed=4, faults=(step,))
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 4.0), ((0.4, 0.2, -1.0), 2.5)])
    flight.close()
    during = [p for p in flight.poses if 7.0 <= p.t_capture_s < min(7.0 + duration_s, 9.0)]
    assert during and all(p.quality is not TrackingQuality.LOST for p in during)
    assert all(p.quality is TrackingQuality.GOOD for p in flight.poses if p.t_capture_s >= 7.5)
    assert flight.errors().max() < 0.05


def _ground_with_turned_copies(path: Path) -> World:
    """A ground made of one 3 m tile and its copies turned by 90, 180 and 270 degrees (the vehicle starts in
    the middle of the original): a relocaliser can verify a pose on a copy with many inliers, 90 deg off."""
    from hal.sim.ground import ground_texture

    tile = ground_texture(GroundSpec(x_min_m=-1.5, y_min_m=-1.5, size_m=3.0)).levels[0]
    cv2.imwrite(str(path), np.vstack((np.hstack((tile, np.rot90(tile))),
                                      np.hstack((np.rot90(tile, 3), np.rot90(tile, 2))))))
    return World(ground=GroundSpec(texture=str(path), x_min_m=-1.5, y_min_m=-1.5, size_m=6.0))


def test_a_relocalisation_on_a_turned_copy_of_the_map_is_not_trusted(tmp_path):
    """A 3 s blackout while the vehicle flies 3 m onto a copy of the mapped ground turned by 90 deg: the
    relocaliser finds the copy, the IMU says the pose is 90 deg and 3 m off, so it stays LOST there. Back
    over the map it relocalises; no pose on probation makes a keyframe and no GOOD pose is wrong."""
    flight = Flight(seed=4, faults=(FaultSpec(kind="camera_blackout", start_s=7.0, duration_s=3.0),),
                    world=_ground_with_turned_copies(tmp_path / "turned.png"))
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 3.5), ((3.0, 0.0, -1.0), 5.0), ((0.0, 0.0, -1.0), 5.0)])
    flight.close()
    on_copy = [p for p, t in zip(flight.poses, flight.truth) if t.r_I[0] > 2.5 and p.t_capture_s > 10.0]
    assert on_copy and all(p.quality is TrackingQuality.LOST for p in on_copy)
    good = [(p, t) for p, t in zip(flight.poses, flight.truth) if p.quality is TrackingQuality.GOOD]
    assert max(np.linalg.norm(p.r_I - t.r_I) for p, t in good) < 0.10
    assert max(_yaw_error_deg(p, t) for p, t in good) < 5.0
    recovered = next(i for i, p in enumerate(flight.poses) if "relocalised" in p.flags and p.t_capture_s > 10.0)
    first_good = next(i for i in range(recovered, len(flight.poses))
                      if flight.poses[i].quality is TrackingQuality.GOOD)
    assert first_good - recovered >= QualityParams().probation_frames - 1
    assert not any("keyframe" in p.flags for p in flight.poses[recovered:first_good])
    assert flight.poses[-1].quality is TrackingQuality.GOOD


def test_a_recovery_must_agree_with_the_inertial_state_within_bounds_that_grow_with_the_time_lost():
    from estimators.ptam.plausibility import Disagreement, RecoveryBounds, implausible

    bounds, level = RecoveryBounds(), np.eye(3)
    here = np.array([1.0, 0.0, -1.0])

    def reason(R_visual, r_visual, lost_s, inliers=80):
        return implausible(Disagreement.between(r_visual, R_visual, here, level), lost_s, inliers, bounds)

    assert reason(level, here + 0.05, 0.5) is None
    assert "yaw" in reason(euler_to_R(0.0, 0.0, -math.pi / 2), here, 3.0)  # the issue's -90 deg, any time
    assert "tilt" in reason(euler_to_R(0.3, 0.0, 0.0), here, 3.0)
    assert "m from" in reason(level, here + [1.6, 0.0, 0.0], 1.0)
    assert reason(level, here + [1.6, 0.0, 0.0], 3.0) is None  # 3 s of open-loop inertial drift allows it
    assert "inliers" in reason(level, here, 0.5, inliers=12)
    assert "yaw" in reason(euler_to_R(0.0, 0.0, math.radians(15.0)), here, 0.5)
    assert reason(euler_to_R(0.0, 0.0, math.radians(15.0)), here, 3.0) is None  # gyro drift grows


def test_an_accelerometer_bias_step_is_taken_by_the_bias_not_the_scale():
    """A 0.3 m/s^2 accelerometer bias step in a hover looks like a scale change to the scale EKF; bounded,
    the scale stays within 2 % and the GOOD poses within centimetres while the bias state takes it up."""
    flight = Flight(seed=4, faults=(FaultSpec(kind="imu_bias_step", start_s=7.0, accel_bias_m_s2=(0.0, 0.0, 0.3)),))
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 4.0), ((0.8, 0.4, -1.2), 5.0), ((0.0, 0.0, -0.8), 5.0)])
    flight.close()
    before = [p.scale for p in flight.poses if p.has_pose and 6.0 <= p.t_capture_s < 7.0]
    after = np.array([p.scale for p in flight.poses if p.has_pose and p.t_capture_s >= 7.0])
    assert np.abs(after / np.mean(before) - 1.0).max() < 0.02
    assert flight.errors().max() < 0.05
    assert flight.estimator.inertial.ekf.x[8] == pytest.approx(0.3, abs=0.1)


def _bob_window(rng, true_scale: float, step_m_s2: float = 0.0, step_t_s: float = 0.0, amplitude_m: float = 0.06,
                duration_s: float = 8.0):
    """A synthetic vertical bob at 0.5 Hz: IMU at 200 Hz (the sim's noise, a 0.02 m/s^2 bias and an optional bias
    step), visual heights at 30 Hz in map units with 2 mm of noise."""
    t = np.arange(0.0, duration_s, 0.005)
    w = math.pi
    a = (-amplitude_m * w * w * np.sin(w * t) + 0.02 + step_m_s2 * (t >= step_t_s)
         + rng.normal(0.0, 0.003 * math.sqrt(200.0), len(t)))
    t_vis = np.arange(0.01, duration_s, 1.0 / 30.0)
    p = -1.0 + 0.01 * t_vis + amplitude_m * np.sin(w * t_vis)
    return t, a, t_vis, p / true_scale + rng.normal(0.0, 0.002, len(t_vis))


def test_the_scale_fitted_from_a_bob_is_within_half_a_percent_and_a_still_hover_gives_none():
    from estimators.ptam.scale_fit import fit_two_windows

    rng = np.random.default_rng(5)
    fits = [(fit_two_windows(*_bob_window(rng, true_scale), t_end_s=8.0), true_scale)
            for true_scale in np.linspace(0.9, 1.1, 30)]
    accepted = [fit.scale / true_scale - 1.0 for fit, true_scale in fits if fit.accepted]
    assert len(accepted) >= 24  # a refused bob goes on and is fitted again
    assert np.median(np.abs(accepted)) < 0.005 and np.abs(accepted).max() < 0.015
    still = fit_two_windows(*_bob_window(rng, 1.0, amplitude_m=0.0), t_end_s=8.0)
    assert not still.accepted and "too small" in still.reason


def test_a_bias_step_in_the_bob_is_refused_or_costs_under_two_percent():
    """An EKF left free over the bob put a 0.115 m/s^2 bias step into the scale (campaign case 1152: 0.93 ->
    1.055 in a second); the fit takes a scale only when both windows explain the signal and agree."""
    from estimators.ptam.scale_fit import fit_two_windows

    rng = np.random.default_rng(11)
    refused, errors = 0, []
    for _ in range(60):
        true_scale = rng.uniform(0.9, 1.1)
        step = rng.choice([0.01, 0.03, 0.1, 0.3]) * rng.choice([-1.0, 1.0])
        fit = fit_two_windows(*_bob_window(rng, true_scale, step, rng.uniform(0.5, 7.5)), t_end_s=8.0)
        if fit.accepted:
            errors.append(abs(fit.scale / true_scale - 1.0))
        else:
            refused += 1
    assert refused >= 15 and max(errors) < 0.02
    big = fit_two_windows(*_bob_window(rng, 1.0, 0.3, 2.0), t_end_s=8.0)
    assert not big.accepted


def test_the_excitation_recorder_starts_again_after_an_imu_gap():
    from estimators.ptam.scale_fit import ExcitationRecorder, ScaleFitParams

    recorder = ExcitationRecorder(ScaleFitParams())
    t, a, t_vis, z = _bob_window(np.random.default_rng(2), 1.0, duration_s=9.0)
    for ti, ai in zip(t, a):
        if not 4.0 <= ti < 4.2:  # 0.2 s of samples lost
            recorder.add_imu(float(ti), float(ai))
    for ti, zi in zip(t_vis, z):
        recorder.add_visual(float(ti), float(zi))
    assert recorder.imu[0][0] >= 4.2 and recorder.fit(9.0) is None  # not two windows since the gap


def test_a_bob_in_a_hover_measures_the_scale_and_the_estimator_stops_asking():
    """The estimator asks for the excitation once its map is metric; the pilot bobs (about +-6 cm at 0.5 Hz), and
    the fitted scale matches the one the simulator's truth gives against the same visual heights."""
    flight = Flight(seed=3)
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 3.0)])
    request = flight.estimator.scale_excitation()
    assert request is not None and request.frequency_hz == 0.5
    heights = []
    recorder = flight.estimator.inertial.excitation
    add = recorder.add_visual
    recorder.add_visual = lambda t_s, z: (heights.append((t_s, z, flight.sim.truth.at(t_s).r_I[2])), add(t_s, z))
    t0 = flight.k * TICK_S
    plan = []
    for k in range(int(round(12.0 / TICK_S))):
        plan.append(((0.0, 0.0, -1.0 - 0.35 * math.sin(math.pi * k * TICK_S)), TICK_S))
    flight.legs(plan)
    flight.close()
    assert flight.estimator.scale_excitation() is None and flight.estimator.inertial.scale_measured
    fit = recorder.last
    assert fit is not None and fit.accepted
    h = np.array([(z, truth_z) for t, z, truth_z in heights if t >= t0 + 1.0])
    truth_scale = np.polyfit(h[:, 0], h[:, 1], 1)[0]
    assert fit.scale == pytest.approx(truth_scale, rel=0.01)
    assert flight.estimator.inertial.ekf.scale == pytest.approx(fit.scale, rel=0.002)


def test_a_visual_pose_the_inertial_state_rejects_is_not_good_and_maps_nothing():
    """Tracking that degrades before it is lost drifts a few centimetres in a few frames (campaign case 1097: 8 cm
    in two frames, GOOD): under the one-frame jump bound but far outside the scale EKF's innovation gate. Those
    poses are POOR, flagged inconsistent and make no keyframe; untampered frames are GOOD again."""
    flight = Flight(seed=3)
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 3.0)])
    tracker = flight.estimator.front.tracker
    track, shift_M = tracker.track, np.array([0.08, 0.0, 0.0])

    def drifted(*args, **kwargs):
        result = track(*args, **kwargs)
        if result.pose is None:
            return result
        return dataclasses.replace(result, pose=Pose.from_center(result.pose.R, result.pose.center + shift_M))

    tracker.track = drifted
    n = len(flight.poses)
    flight.legs([((0.0, 0.0, -1.0), 0.2)])
    tampered = flight.poses[n:]
    tracker.track = track
    flight.legs([((0.0, 0.0, -1.0), 2.0)])
    flight.close()
    assert tampered and all(p.quality is not TrackingQuality.GOOD for p in tampered)
    assert all("inconsistent_motion" in p.flags and "keyframe" not in p.flags for p in tampered if p.has_pose)
    assert flight.poses[-1].quality is TrackingQuality.GOOD
    assert flight.errors().max() < 0.05


@pytest.mark.parametrize("kind", ["textureless_region", "checker_region"])
def test_flying_over_a_bad_ground_region_goes_lost_never_wrong_and_recovers(kind):
    """Over the region (texture-less, or a repetitive checkerboard) tracking must end in LOST, not in a
    confident wrong pose; back over the mapped ground, it relocalises."""
    region = (1.0, -3.0, 4.0, 3.0)
    flight = Flight(seed=6, faults=(FaultSpec(kind=kind, region_m=region),))
    flight.takeoff()
    flight.legs([((0.0, 0.0, -0.8), 2.0), ((2.3, 0.0, -0.8), 5.0), ((0.0, 0.0, -0.8), 6.0)])
    flight.close()
    over = [p for p, t in zip(flight.poses, flight.truth) if t.r_I[0] > 2.1]
    assert over and all(p.quality is TrackingQuality.LOST for p in over[len(over) // 2:])
    errors = flight.errors((TrackingQuality.GOOD, TrackingQuality.POOR))
    assert errors.max() < 0.05
    assert any("relocalised" in p.flags for p in flight.poses)
    assert flight.poses[-1].quality is TrackingQuality.GOOD


def test_a_mapper_process_tracks_and_adds_keyframes():
    """Live mapping: the simulator paced to the wall clock, as a real flight feeds the mapper."""
    flight = Flight(seed=3, params=PtamParams(mapping_mode="process"), sim_params=SimParams(realtime=True))
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 2.0), ((0.6, 0.0, -1.0), 2.0)])
    runner = flight.estimator.runner
    snapshot = runner.flush() or flight.estimator.front.map_snapshot
    the_map = runner.the_map()  # the mapper process's own map, with every keyframe image
    assert sorted(the_map.keyframes) == [kf.id for kf in snapshot.keyframes]
    assert all(np.array_equal(the_map.keyframes[kf.id].image, kf.image) for kf in snapshot.keyframes)
    flight.close()
    assert not runner._process.is_alive()
    assert len(the_map.keyframes) >= 4
    assert np.sqrt(np.mean(flight.errors() ** 2)) < 0.03


def test_a_dead_mapper_process_leaves_tracking_on_the_last_map(tmp_path, caplog):
    """The mapper process killed in flight: one log line, a flag, tracking goes on, close is prompt."""
    import time

    flight = Flight(seed=3, params=PtamParams(mapping_mode="process", save_map_path=str(tmp_path / "map")),
                    sim_params=SimParams(realtime=True))
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 1.0)])
    runner = flight.estimator.runner
    before = flight.poses[-1].keyframes
    runner._process.kill()
    runner._process.join(timeout=5.0)
    flight.legs([((0.2, 0.0, -1.0), 2.0)])
    after = flight.poses[-30:]
    assert all(p.quality is TrackingQuality.GOOD and "mapping_stopped" in p.flags for p in after)
    assert {p.keyframes for p in after} == {after[-1].keyframes} and after[-1].keyframes >= before
    assert sum("mapper process exited" in r.getMessage() for r in caplog.records) == 1
    t0 = time.monotonic()
    flight.close()
    assert time.monotonic() - t0 < 5.0
    assert "map not saved" in caplog.text
    assert np.sqrt(np.mean(flight.errors() ** 2)) < 0.03


def test_an_injected_mapper_death_in_deterministic_mode_tracks_on_the_last_map(caplog):
    """inject_fault("mapper_death") stops the inline mapper as a dead mapper process is handled."""
    flight = Flight(seed=3)
    flight.takeoff()
    flight.legs([((0.0, 0.0, -1.0), 1.0)])
    flight.estimator.inject_fault("mapper_death")
    before = flight.poses[-1].keyframes
    flight.legs([((0.6, 0.0, -1.0), 3.0)])
    after = flight.poses[-30:]
    assert flight.estimator.runner.stopped and flight.estimator.runner.pending == 0
    assert all(p.quality is TrackingQuality.GOOD and "mapping_stopped" in p.flags for p in after)
    assert {p.keyframes for p in flight.poses[-60:]} == {before}  # nothing new is mapped
    assert sum("mapper stopped" in r.getMessage() for r in caplog.records) == 1
    with pytest.raises(RuntimeError, match="stopped"):
        flight.estimator.restart_bootstrap()
    flight.close()
    assert np.sqrt(np.mean(flight.errors() ** 2)) < 0.03


def test_an_estimator_without_the_fault_says_so():
    flight = Flight(seed=3)
    with pytest.raises(NotImplementedError, match="link_drop"):
        flight.estimator.inject_fault("link_drop")
    flight.close()


def _mapper_runner():
    from estimators.ptam.mapping import ProcessMapping

    sim = SimBackend(SimParams(), seed=1)
    return ProcessMapping(CameraModel.from_calibration(sim.camera_calibration()), MapperParams())


def _process_gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as status:
            return any(line.startswith("State:") and "Z" in line for line in status)  # a zombie has exited
    except FileNotFoundError:
        return True


def test_ctrl_c_is_left_to_the_parent_so_the_map_can_still_be_saved():
    import os
    import signal
    import time

    runner = _mapper_runner()
    try:
        assert runner.the_map().keyframes == {}  # the mapper is up
        os.kill(runner._process.pid, signal.SIGINT)
        time.sleep(0.3)
        assert runner._process.is_alive() and not runner.stopped
        assert runner.the_map().keyframes == {}
    finally:
        runner.close()
    assert not runner._process.is_alive() and not runner._receiver.is_alive()


def test_a_mapper_whose_parent_died_exits_on_its_own():
    import os
    import signal
    import subprocess
    import sys
    import time

    code = ("import time, tests.test_ptam as t\nr = t._mapper_runner()\nr.the_map()\n"
            "print(r._process.pid, flush=True)\ntime.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                              cwd=Path(__file__).resolve().parents[1])
    child = None
    try:
        child = int(parent.stdout.readline())
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 10.0
        while not _process_gone(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _process_gone(child)
    finally:
        parent.kill()
        if child is not None and not _process_gone(child):
            os.kill(child, signal.SIGKILL)


def test_mapping_runs_in_a_process_on_a_live_backend_and_inline_in_simulation():
    from estimators.ptam.mapping import DeterministicMapping, ProcessMapping
    from hal.backend import WallClock

    sim = SimBackend(SimParams(), seed=1)
    assert sim.clock().simulated and not WallClock().simulated
    for live, runner_type in ((False, DeterministicMapping), (True, ProcessMapping)):
        context = EstimatorContext(sim.vehicle, 1, sim.camera_calibration(), live=live)
        est = PtamEstimator(PtamParams(), context)
        assert isinstance(est.runner, runner_type)
        est.close()
    context = EstimatorContext(sim.vehicle, 1, sim.camera_calibration(), live=True)
    est = PtamEstimator(PtamParams(mapping_mode="deterministic"), context)
    assert isinstance(est.runner, DeterministicMapping)  # an explicit mode wins
    est.close()


def test_relocalisation_by_appearance_without_an_inertial_hint(hover_flight):
    est = hover_flight.estimator
    kf = est.front.map_snapshot.keyframes[len(est.front.map_snapshot.keyframes) // 2]
    shifted = cv2.warpAffine(kf.image, np.float32([[1, 0, 6], [0, 1, -4]]), kf.image.shape[::-1],
                             borderMode=cv2.BORDER_REPLICATE)
    recovery = est.front.relocaliser.relocalise(shifted, est.front.map_snapshot, None)
    assert recovery is not None and recovery.source == "appearance"
    assert np.linalg.norm(recovery.pose.center - kf.center) < 0.05


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="mapping_mode"):
        PtamParams(mapping_mode="sometimes").validate()
    with pytest.raises(ValueError, match="keyframe_depth_ratio"):
        PtamParams(keyframe_depth_ratio=0.9).validate()


# -- offline datasets and the CLI ---------------------------------------------------------------------------------
def _write_euroc(root: Path, seconds: float, distortion: tuple[float, float, float, float]) -> list:
    """A synthetic EuRoC/ASL sequence from the simulator, lens distortion applied: at rest (hovering in calm
    air with an ideal trim, as a hand-held start would be) for 1.5 s, then a slow swing forward and back. The
    pinhole of the ideal sensors, so that the radial-tangential distortion is the only lens model in it."""
    import yaml

    from hal.simparams import PhysicsParams

    calm = dataclasses.replace(SimParams().wind, gust_std_m_s=0.0)
    ideal = PhysicsParams(drag_n_s_m=0.0, tilt_trim_error_rad=(0.0, 0.0), thrust_voltage_exponent=0.0)
    sim = SimBackend(SimParams(sensors="ideal", start_height_m=1.0, wind=calm, physics=ideal), seed=2)
    cal = sim.camera_calibration()
    K = cal.K
    cam_dir, imu_dir = root / "mav0" / "cam0", root / "mav0" / "imu0"
    (cam_dir / "data").mkdir(parents=True)
    imu_dir.mkdir(parents=True)
    T_BS = np.eye(4)
    T_BS[:3, :3], T_BS[:3, 3] = R_HC_DOWN, cal.t_H_cam_m
    (cam_dir / "sensor.yaml").write_text(yaml.safe_dump({
        "sensor_type": "camera", "T_BS": {"cols": 4, "rows": 4, "data": T_BS.ravel().tolist()},
        "rate_hz": 30, "resolution": [cal.width, cal.height], "camera_model": "pinhole",
        "intrinsics": [cal.fx, cal.fy, cal.cx, cal.cy], "distortion_model": "radial-tangential",
        "distortion_coefficients": list(distortion)}))
    identity = ", ".join(str(v) for v in np.eye(4, dtype=int).ravel())
    (imu_dir / "sensor.yaml").write_text(f"%YAML:1.0\nT_BS:\n  rows: 4\n  cols: 4\n  data: [{identity}]\n")
    # Where a distorted pixel comes from in the ideal image: undistort the pixel grid.
    grid = np.stack(np.meshgrid(np.arange(cal.width), np.arange(cal.height)), -1).reshape(-1, 1, 2).astype(np.float64)
    ideal = cv2.undistortPoints(grid, K, np.array(distortion), P=K).reshape(cal.height, cal.width, 2).astype(np.float32)
    sim.arm()
    truth, images, imu_rows = [], [], []
    hover = sim.vehicle.hover_thrust_n
    for k in range(1, int(seconds * 20) + 1):
        pitch = 0.0 if k <= 30 else -0.04 if k <= 50 else 0.04 if k <= 90 else -0.04 if k <= 110 else 0.0
        sim.write(AttitudeCommand(0.0, pitch, 0.0, hover / math.cos(pitch)))
        sim.clock().sleep_until(k * 0.05)
        batch = sim.read()
        for s in batch.imu:
            imu_rows.append(f"{int(round(s.t_s * 1e9))},{s.gyro_H[0]},{s.gyro_H[1]},{s.gyro_H[2]},"
                            f"{s.accel_H[0]},{s.accel_H[1]},{s.accel_H[2]}")
        for frame in batch.frames:
            name = f"{int(round(frame.t_capture_s * 1e9))}.png"
            cv2.imwrite(str(cam_dir / "data" / name), cv2.remap(frame.image, ideal[..., 0], ideal[..., 1],
                                                                 cv2.INTER_LINEAR))
            images.append(f"{int(round(frame.t_capture_s * 1e9))},{name}")
            truth.append((frame.t_capture_s, sim.truth.at(frame.t_capture_s).r_I))
    (cam_dir / "data.csv").write_text("#timestamp [ns],filename\n" + "\n".join(images) + "\n")
    (imu_dir / "data.csv").write_text("#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z\n" + "\n".join(imu_rows) + "\n")
    return truth


def _parse(argv):
    from executive.cli import build_parser

    return build_parser().parse_args(argv)


def test_estimate_runs_offline_on_a_distorted_euroc_sequence_and_writes_tum(tmp_path, capsys):
    truth = _write_euroc(tmp_path / "seq", 6.0, (-0.12, 0.03, 1e-4, -2e-4))
    out = tmp_path / "est.tum"
    args = _parse(["estimate", "--dataset", str(tmp_path / "seq"), "--out", str(out)])
    assert args.func(args) == 0
    assert "poses" in capsys.readouterr().out
    rows = np.loadtxt(out, ndmin=2)
    assert len(rows) > 60 and rows.shape[1] == 8
    truth_at = dict((round(t, 6), r) for t, r in truth)
    est = np.array([row[1:4] for row in rows])
    ref = np.array([truth_at[round(row[0], 6)] for row in rows])
    offset = (ref - est).mean(axis=0)  # the offline frame starts at an assumed rest height, not the true one
    assert np.sqrt(np.mean(np.sum((est + offset - ref) ** 2, axis=1))) < 0.03


def test_estimate_without_an_imu_is_metric_from_a_known_height(tmp_path, capsys):
    """Vision only with `--known-height-m`: evo's Sim(3) fit to the truth finds a scale near 1 (no IMU, so
    the map frame is the first keyframe's: the fit takes rotation and offset out, the scale must be right)."""
    from evo.core.geometry import umeyama_alignment

    truth = _write_euroc(tmp_path / "seq", 6.0, (-0.12, 0.03, 1e-4, -2e-4))
    out = tmp_path / "est.tum"
    height = 1.0 - SimBackend().camera_calibration().t_H_cam_m[2]  # the camera of a vehicle at 1.0 m
    args = _parse(["estimate", "--dataset", str(tmp_path / "seq"), "--out", str(out), "--no-imu",
                   "--known-height-m", str(height)])
    assert args.func(args) == 0
    assert "metric (known height)" in capsys.readouterr().out
    rows = np.loadtxt(out, ndmin=2)
    truth_at = dict((round(t, 6), r) for t, r in truth)
    est = np.array([row[1:4] for row in rows]).T
    ref = np.array([truth_at[round(row[0], 6)] for row in rows]).T
    assert est.shape[1] > 40
    _, _, scale = umeyama_alignment(est, ref, True)
    assert abs(scale - 1.0) < 0.05
    args = _parse(["estimate", "--dataset", str(tmp_path / "seq"), "--out", str(out), "--known-height-m", "-1"])
    with pytest.raises(ValueError, match="known-height-m: -1.0 is not a height"):
        args.func(args)


@pytest.mark.parametrize("argv, message", [
    (["estimate", "--dataset", "/nonexistent/seq", "--out", "/tmp/x.tum"], "data.csv"),
    (["map", "/nonexistent/mission.yaml", "--out", "/tmp/map"], "file not found"),
])
def test_cli_errors_are_one_line(argv, message, capsys):
    from executive.cli import main

    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


# -- whole missions (simulation in the loop) ------------------------------------------------------------------------
MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _evo_rmse(result, align_scale: bool) -> float:
    evo_sync = pytest.importorskip("evo.core.sync")
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D
    from executive.summary import estimate_rows, truth_rows
    from scipy.spatial.transform import Rotation

    def trajectory(rows):
        t = np.array([r[0] for r in rows])
        xyz = np.array([r[1] for r in rows])
        q = np.array([Rotation.from_matrix(r[2]).as_quat(scalar_first=True) for r in rows])
        return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=q, timestamps=t)

    ref, est = evo_sync.associate_trajectories(trajectory(truth_rows(result.recorder)),
                                               trajectory(estimate_rows(result.recorder)))
    est.align(ref, correct_scale=align_scale)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


def _fly_mission(name: str, **estimator_params):
    from executive.flight import run_mission
    from executive.mission.model import load_mission
    from executive.mission.schema import PluginSection

    mission = load_mission(MISSIONS / name)
    mission = dataclasses.replace(mission, estimator=PluginSection("ptam", PtamParams(**estimator_params)))
    return run_mission(mission)


@pytest.mark.sitl
def test_emav_with_ptam_passes_the_window_within_the_evo_targets():
    result = _fly_mission("emav_window.yaml")
    s = result.summary
    assert s["outcome"] == "landed" and s["window_passed"] is True, s["transitions"]
    sim3, se3 = _evo_rmse(result, True), _evo_rmse(result, False)
    print(f"EMAV evo APE RMSE: Sim(3) {sim3 * 100:.2f} cm, SE(3) {se3 * 100:.2f} cm")
    assert sim3 <= 0.03 and se3 <= 0.05


@pytest.mark.sitl
@pytest.mark.parametrize("name", ["hover_60s.yaml", "rect_loop.yaml"])
def test_paper_missions_fly_with_ptam(name):
    result = _fly_mission(name)
    s = result.summary
    assert s["outcome"] == "landed", s["transitions"]
    assert s["estimate_error"]["abs_rms_m"] < 0.05
    assert _evo_rmse(result, False) <= 0.05


@pytest.mark.sitl
def test_a_blackout_in_a_mission_goes_to_safe_thrust_and_recovers():
    from executive.flight import run_mission
    from executive.mission.model import load_mission
    from executive.mission.schema import PluginSection

    mission = load_mission(MISSIONS / "hover_60s.yaml")
    backend = dataclasses.replace(mission.backend, params=dataclasses.replace(
        mission.backend.params, faults=(FaultSpec(kind="camera_blackout", start_s=20.0, duration_s=2.0),)))
    mission = dataclasses.replace(mission, backend=backend, estimator=PluginSection("ptam", PtamParams()))
    result = run_mission(mission)
    states = [state for _, state in result.summary["states"]]
    i = states.index("safethrust")
    assert states[i + 1] == "flight_hover" and result.summary["outcome"] == "landed"
    assert _worst_tracked_error(result) < 0.05


def _worst_tracked_error(result) -> float:
    """Largest distance from the truth of any pose the estimator reported with a quality other than LOST."""
    truth = {round(t.t_s, 6): t.r_I for t in result.recorder.truth_at_pose}
    return max(np.linalg.norm(p.r_I - truth[round(p.t_capture_s, 6)]) for rec in result.recorder.records
               for p in rec.poses if p.has_pose)


def _bad_ground_mission(kind: str, region: str, waypoints: str, cruise_m_s: float = 0.3):
    from executive.flight import run_mission
    from executive.mission.model import load_mission_text

    text = f"""
name: {kind}
seed: 11
backend:
  name: sim
  params:
    wind: {{mean_m_s: [0.0, 0.0, 0.0], gust_std_m_s: 0.3, gust_tau_s: 1.5}}
    faults: [{{kind: {kind}, {region}}}]
estimator: {{name: ptam}}
controller: {{name: lqg}}
mission:
  takeoff_height_m: 1.0
  cruise_speed_m_s: {cruise_m_s}
  waypoints: {waypoints}
  land: true
"""
    return run_mission(load_mission_text(text, f"<{kind} mission>", MISSIONS))


@pytest.mark.sitl
@pytest.mark.parametrize("kind", ["checker_region", "textureless_region"])
def test_flying_onto_bad_ground_ends_lost_in_safe_thrust_never_wrong(kind):
    """A leg onto a wide checkerboard (or texture-less floor) beyond the mapped ground: tracking degrades over the
    region, the executive leaves the leg on a failsafe (safe thrust when lost; on the realistic fisheye the
    checkerboard first tracks POOR: a hold, then a landing, blind once lost) and lands. No pose reported usable is
    off by more than a few centimetres."""
    # the region reaches past what the 150 deg fisheye sees (3.7 m at 1 m): at x = 6 nothing mapped is in view
    result = _bad_ground_mission(kind, "region_m: [1.8, -20.0, 20.0, 20.0]",
                                 "[{xy_m: [6.0, 0.0], height_m: 1.0, timeout_s: 40.0}, {xy_m: [0.0, 0.0], height_m: 1.0}]")
    s = result.summary
    failsafe = next(t for t in s["transitions"] if t[1].startswith("flight") and t[3].startswith("fs_"))
    assert failsafe[3] in ("fs_safethrust", "fs_hold", "fs_land"), s["transitions"]
    assert s["outcome"] in ("landed", "safe_landed") and s["truth_outcome"] == "landed", s["transitions"]
    lost_at = failsafe[0]
    truth_x = [t.r_I[0] for t in result.recorder.truth_at_pose if abs(t.t_s - lost_at) < 0.1]
    assert truth_x and min(truth_x) > 1.8  # lost over the region, not before it
    assert _worst_tracked_error(result) < 0.05


@pytest.mark.sitl
@pytest.mark.parametrize("kind", ["checker_region", "textureless_region"])
def test_bad_ground_under_a_hover_is_lost_then_relocalised_on_the_surviving_map(kind):
    """The ground under a hovering vehicle turns into a checkerboard (or goes texture-less) for 2 s and
    back: lost at once, safe thrust, then relocalisation on the map built before, and the mission goes on."""
    result = _bad_ground_mission(kind, "region_m: [-20.0, -20.0, 20.0, 20.0], start_s: 15.0, duration_s: 2.0",
                                 "[{xy_m: [0.0, 0.0], height_m: 1.0, dwell_s: 20.0, timeout_s: 60.0}]")
    s = result.summary
    states = [state for _, state in s["states"]]
    i = states.index("safethrust")
    assert states[i + 1] == "flight_hover" and s["outcome"] == "landed", s["transitions"]
    poses = [p for rec in result.recorder.records for p in rec.poses]
    during = [p for p in poses if 15.05 <= p.t_capture_s < 16.95]
    assert during and all(p.quality is TrackingQuality.LOST and not p.has_pose for p in during)
    after = [p for p in poses if p.t_capture_s >= 16.95]  # a frame's instant is 4.7 ms before its stamp
    assert any("relocalised" in p.flags for p in after)
    assert min(p.keyframes for p in after) >= max(p.keyframes for p in poses if p.t_capture_s < 15.0)
    assert _worst_tracked_error(result) < 0.05


@pytest.mark.sitl
def test_a_surveyed_map_lets_the_emav_mission_take_off_without_bootstrap(tmp_path):
    from executive.mission.model import load_mission
    from executive.survey import fly_survey

    survey = fly_survey(load_mission(MISSIONS / "emav_window.yaml"), tmp_path / "patch", 1.0, 0.6)
    assert survey.keyframes >= 10
    result = _fly_mission("emav_window.yaml", map_path=str(tmp_path / "patch" / "map.json"))
    s = result.summary
    assert s["outcome"] == "landed" and s["window_passed"] is True
    poses = [p for rec in result.recorder.records for p in rec.poses]
    assert not any("bootstrap_done" in p.flags for p in poses)
    assert "relocalised" in next(p for p in poses if p.has_pose).flags


def _hover_with_gyro_bias(bias_H: np.ndarray, seconds: float, visual_every_s: float | None,
                          realign_every_s: float | None, visual_tilt_rad: float = 0.0, visual_yaw_rad: float = 0.0,
                          map_levelled: bool = True) -> tuple[float, np.ndarray]:
    """Hover level (true attitude identity) with a gyro bias: (final attitude error deg, learnt bias). Vision
    sees the true attitude, or one tilted by `visual_tilt_rad` about x (the tilt-shift confusion) and turned by
    `visual_yaw_rad`; a realign sees gravity. `map_levelled`: a realign has already tied the map to gravity."""
    from estimators.ptam.attitude import AttitudeFilter, AttitudeGains
    from hal.frames import rotation_between
    f = AttitudeFilter(np.eye(3), 0.0, AttitudeGains())
    f.map_levelled = map_levelled
    visual = so3_exp(np.array([visual_tilt_rad, 0.0, visual_yaw_rad]))
    dt, t, next_visual, next_realign = 0.005, 0.0, visual_every_s, realign_every_s
    while t < seconds:
        t += dt
        f.propagate(t, bias_H)  # the true rate is zero: the gyro reads its bias
        if next_visual is not None and t >= next_visual:
            f.correct(visual, frames=9, t_s=t)
            next_visual += visual_every_s
        if next_realign is not None and t >= next_realign:
            down_I = f.R_IH @ np.array([0.0, 0.0, 1.0])  # where the filter puts gravity (true: +z_I)
            f.rotate(rotation_between(down_I, np.array([0.0, 0.0, 1.0])), t)
            next_realign += realign_every_s
    return math.degrees(float(np.linalg.norm(so3_log(f.R_IH)))), f.bias_H


def test_the_attitude_filter_learns_a_gyro_bias_step_from_vision_and_from_the_realigns():
    """Campaign cases 1113, 1155, 1071 (ptam, gyro bias steps of 0.02-0.035 rad/s): the held tilt drifted
    1 deg/s, keyframes froze it into the map, a realign over 4 deg was refused, GOOD poses were 0.5-2 m off
    and the vehicle left the geofence. The bias is a state now: its yaw part learnt from vision's yaw, its tilt
    part from vision's corrections too and from the tilt each realign removes over the time since the last
    (gravity: the map cannot fake it)."""
    bias = np.array([0.0063, 0.01514, 0.01264])  # case 1113's step
    error_deg, learnt = _hover_with_gyro_bias(bias, 20.0, visual_every_s=0.3, realign_every_s=None)
    assert np.linalg.norm(learnt - bias) < 0.1 * np.linalg.norm(bias)  # from vision's corrections
    assert error_deg < 1.5  # the tilt built up while learning decays at the slow tilt gain: a realign removes it
    error_deg, learnt = _hover_with_gyro_bias(bias, 31.0, visual_every_s=None, realign_every_s=7.5)
    assert np.linalg.norm(learnt[:2] - bias[:2]) < 0.05 * np.linalg.norm(bias[:2])  # tilt from gravity
    assert error_deg < 1.0 + math.degrees(abs(bias[2])) * 31.0  # without vision yaw drifts (bounded by the bias)
    error_deg, learnt = _hover_with_gyro_bias(bias, 31.0, visual_every_s=0.3, realign_every_s=7.5)
    assert error_deg < 0.5 and np.linalg.norm(learnt - bias) < 0.05 * np.linalg.norm(bias)
    unbiased_deg, unbiased = _hover_with_gyro_bias(np.zeros(3), 20.0, visual_every_s=0.3, realign_every_s=7.5)
    assert unbiased_deg < 1e-6 and np.linalg.norm(unbiased) < 1e-9


def test_while_vision_disagrees_with_the_gyro_the_tilt_follows_vision_and_the_tracker_takes_its_rotation():
    """Fault case 1239 (a gyro bias step of 15, 16, 28 mrad/s): held to the gyro's rotation, each new keyframe took
    the filter's lag into the map and vision's correction followed it there; the map turned 7.7 deg in 15 s and
    GOOD poses were 0.39 m off. While vision disagrees (over 0.1 deg in yaw or 0.3 in tilt within the last
    second, once the map is levelled) the tilt follows vision as the yaw does and the tracker takes vision's
    rotation: the attitude stays within 0.5 deg (2.1 with the slow tilt loop) and the bias is learnt in 8 s."""
    from estimators.ptam.attitude import AttitudeFilter, AttitudeGains
    bias = np.array([-0.0152, 0.01581, -0.02776])
    errors = [_hover_with_gyro_bias(bias, secs, visual_every_s=0.3, realign_every_s=None)[0]
              for secs in (1.0, 2.0, 3.0, 5.0, 8.0, 12.0)]
    assert max(errors) < 0.5
    _, learnt = _hover_with_gyro_bias(bias, 8.0, visual_every_s=0.3, realign_every_s=None)
    assert np.linalg.norm(learnt - bias) < 0.1 * np.linalg.norm(bias)
    f = AttitudeFilter(np.eye(3), 0.0, AttitudeGains())
    f.correct(so3_exp(np.array([0.0, 0.0, math.radians(0.2)])), t_s=1.0)
    assert not f.unsettled(1.0)  # before the map is levelled: a distorted bootstrap map, not a bias
    f.map_levelled = True
    f.correct(f.R_IH @ so3_exp(np.array([0.0, 0.0, math.radians(0.05)])), t_s=2.5)
    assert not f.unsettled(2.5)  # nominal disagreement: under 0.03 deg
    f.correct(f.R_IH @ so3_exp(np.array([math.radians(0.5), 0.0, 0.0])), t_s=3.0)
    assert f.unsettled(3.0) and f.unsettled(3.9) and not f.unsettled(4.1)


def test_a_visual_tilt_that_is_wrong_moves_the_bias_within_a_bound():
    """Vision's tilt is the part it confuses with a shift over planar ground. The tilt integral is underdamped
    at the slow tilt gain: a visual tilt held 2 deg wrong (no realign, which would rotate the map's image and
    with it vision's tilt) pulls the held tilt past it by at most a third and the bias by at most 0.011 rad/s,
    and the bias dies out again (a known limit: see AttitudeFilter.correct for what measured worse)."""
    peak_deg, peak_bias = 0.0, 0.0
    for seconds in (10.0, 20.0, 30.0, 40.0, 60.0):
        error_deg, learnt = _hover_with_gyro_bias(np.zeros(3), seconds, visual_every_s=0.3, realign_every_s=None,
                                                  visual_tilt_rad=math.radians(2.0))
        peak_deg, peak_bias = max(peak_deg, error_deg), max(peak_bias, float(np.linalg.norm(learnt)))
    assert peak_deg < 2.7 and peak_bias < 0.012
    assert float(np.linalg.norm(learnt)) < 0.005 and abs(error_deg - 2.0) < 0.7  # settling on vision's tilt


def test_before_the_first_realign_vision_teaches_the_gyro_bias_nothing():
    """Nominal campaign case 86: a map distorted at its bootstrap put vision's attitude 2-3 deg off in roll and
    1-3 deg in yaw; the integral learnt 10 mrad/s about x and 5 about z from it, the yaw followed, and the map
    turned 3.5 deg (GOOD poses 0.3 m off). Until a realign has tied the map to gravity vision only pulls the
    attitude; the first realign turns the learning on."""
    args = dict(visual_every_s=0.3, visual_tilt_rad=math.radians(2.5), visual_yaw_rad=math.radians(1.0))
    error_deg, learnt = _hover_with_gyro_bias(np.zeros(3), 20.0, realign_every_s=None, map_levelled=False, **args)
    assert np.all(learnt == 0.0) and error_deg < 2.7
    error_deg, learnt = _hover_with_gyro_bias(np.zeros(3), 20.0, realign_every_s=None, map_levelled=True, **args)
    assert float(np.linalg.norm(learnt)) > 0.0  # levelled, the integral learns (and the attitude follows vision)
    assert abs(error_deg - math.degrees(math.hypot(math.radians(2.5), math.radians(1.0)))) < 0.2
    _, learnt = _hover_with_gyro_bias(np.zeros(3), 20.0, realign_every_s=15.0, map_levelled=False, **args)
    assert float(np.linalg.norm(learnt)) > 0.0  # on after the realign at 15 s


def test_a_realign_of_a_tilt_a_gyro_bias_can_have_built_up_is_applied():
    """The 4 deg bound of a realign grows with the drift a bounded gyro bias can cause since the last one."""
    from estimators.ptam.attitude import AttitudeFilter, AttitudeGains
    f = AttitudeFilter(np.eye(3), 0.0, AttitudeGains())
    assert f.max_tilt_drift_rad(0.0) == 0.0
    assert math.degrees(f.max_tilt_drift_rad(2.0)) == pytest.approx(math.degrees(2.0 * 0.05))


@pytest.mark.parametrize("lens", ["pinhole", "fisheye"])
def test_two_view_geometry_selects_the_homography_over_a_plane_and_the_essential_matrix_over_clutter(lens):
    """The bootstrap's model selection (pycolmap's E / F / H): a flat ground is PLANAR, a ground with boxes and a
    wall in view (depths 0.4-1.4 m, not one plane) CALIBRATED, each with the true relative rotation and
    translation direction, through the lens's own model (the fisheye: OPENCV_FISHEYE)."""
    from estimators.ptam.colmap import two_view

    camera = (CameraModel(752, 480, 315.5, 315.5, 375.5, 239.5) if lens == "pinhole" else
              CameraModel(752, 480, 287.2, 287.2, 375.5, 239.5, (0.02, -0.005, 0.0, 0.0), "equidistant"))
    rng = np.random.default_rng(7)
    cam2_from_cam1 = Pose(so3_exp(np.array([0.02, -0.03, 0.05])), np.array([0.12, 0.03, -0.02]))
    flat = np.column_stack((rng.uniform(-1.2, 1.2, (300, 2)), np.full(300, 1.0)))
    boxes = flat.copy()
    boxes[:100, 2] = rng.uniform(0.4, 0.8, 100)  # box tops
    boxes[100:160] = np.column_stack((np.full(60, 0.8), rng.uniform(-0.8, 0.8, 60), rng.uniform(0.3, 1.0, 60)))  # a wall
    for points, expected in ((flat, "PLANAR"), (boxes, "CALIBRATED")):
        uv1, front1 = camera.project(points)
        uv2, front2 = camera.project(cam2_from_cam1.apply(points))
        keep = front1 & front2 & camera.inside(uv1, 5.0) & camera.inside(uv2, 5.0)
        uv1 = uv1[keep] + rng.normal(0.0, 0.3, (keep.sum(), 2))
        uv2 = uv2[keep] + rng.normal(0.0, 0.3, (keep.sum(), 2))
        result = two_view(camera, uv1, uv2, seed=1)
        assert result is not None and result.config == expected, (lens, expected, result and result.config)
        assert math.degrees(float(np.linalg.norm(so3_log(result.cam2_from_cam1.R @ cam2_from_cam1.R.T)))) < 0.5
        direction = cam2_from_cam1.t / np.linalg.norm(cam2_from_cam1.t)
        assert float(result.cam2_from_cam1.t @ direction) > math.cos(math.radians(3.0))
        assert len(result.inliers) > 0.9 * keep.sum()


def test_a_frame_is_stamped_at_its_images_instant():
    """The stamp less the calibration's camera-IMU offset and half the exposure the driver reports: the instant the
    image shows, at which the inertial rotation is held (5 ms late, the realistic hover's position jittered 1.3 mm
    frame to frame against 0.09 mm)."""
    from hal.types import CameraFrame

    sim = SimBackend(SimParams(sensors="realistic"), seed=0)
    cal = sim.camera_calibration()
    assert cal.time_offset_s > 0.0 and cal.distortion_model == "equidistant"
    est = PtamEstimator(PtamParams(), EstimatorContext(sim.vehicle, 0, cal))
    frame = CameraFrame(2.0, 5, cal.width, cal.height, image=np.zeros((cal.height, cal.width), np.uint8),
                        exposure_s=0.004)
    at_image = est.front._at_image_instant(frame)
    assert at_image.t_capture_s == pytest.approx(2.0 - cal.time_offset_s - 0.002, abs=1e-12)
    assert (at_image.seq, at_image.exposure_s) == (5, 0.004) and at_image.image is frame.image
    est.close()
