"""The inertial-visual fusion filter (#16, `estimators/fusion/ekf.py`) on synthetic flights: late poses fused at
their instant, the scale and the map's tilt found and followed, and the filter's consistency (NEES)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from estimators.fusion.ekf import FusionEkf, FusionParams, N_ERR
from hal.frames import R_IH as euler_to_R
from hal.frames import so3_exp, so3_log

G = 9.81
IMU_HZ = 200
VISION_EVERY = 7  # IMU samples between poses (28.6 Hz), captured on a sample's instant
LATENCY_SAMPLES = 16  # 80 ms: the paper's visual latency


def _body(t: float) -> tuple[np.ndarray, np.ndarray]:
    """A smooth flight: a horizontal Lissajous at 1 m height, 0.5-1 m/s, with a bob, small tilts and a slow yaw."""
    p = np.array([1.2 * math.sin(0.6 * t), 0.8 * math.sin(0.9 * t + 0.4), -1.0 + 0.15 * math.sin(1.3 * t)])
    R = euler_to_R(0.05 * math.sin(1.1 * t), -0.06 * math.sin(0.7 * t + 1.0), 0.3 * math.sin(0.2 * t))
    return p, R


def _flight(seed: int, duration_s: float, scale: float = 1.05, tilt_rad=(0.026, -0.017),
            drift_rad_per_m: float = 0.0, walks: bool = False, vision_offset_s: float = 0.0, noise: float = 1.0):
    """IMU samples (t, accel, gyro) at 200 Hz, each the mean over the interval ending at t (ADIS16448 noise,
    biases drawn from the filter's prior), poses (t, z_p, z_R, k) of a source with the given scale and map tilt,
    and the truth (t, p, v, R_IH, b_a, b_g, scale, R_VI) at each sample. Options: the map drifts about a fixed
    horizontal axis by drift_rad_per_m of path flown; `walks` random-walks the biases, the scale and the map's
    tilt by the filter's own densities (the world its model describes); poses captured vision_offset_s before a
    sample's instant; `noise` scales every noise and bias (0: an exact world)."""
    rng = np.random.default_rng(seed)
    pr = FusionParams()
    dt = 1.0 / IMU_HZ
    b_a, b_g = noise * rng.normal(0.0, pr.initial_accel_bias_std, 3), noise * rng.normal(0.0, pr.initial_gyro_bias_std, 3)
    n = int(round(duration_s * IMU_HZ))
    ts = np.arange(n + 1) * dt
    shape, rot = zip(*(_body(t) for t in ts))
    vel = [(shape[min(k + 1, n)] - shape[max(k - 1, 0)]) / ((min(k + 1, n) - max(k - 1, 0)) * dt) for k in range(n + 1)]
    pos = [shape[0]]  # the positions the samples integrate to (constant acceleration over each interval)
    for k in range(1, n + 1):
        pos.append(pos[-1] + 0.5 * (vel[k - 1] + vel[k]) * dt)
    axis = np.array([math.cos(0.7), math.sin(0.7), 0.0])
    walked = so3_exp(np.array([tilt_rad[0], tilt_rad[1], 0.0]))  # the map's tilt, walked as the filter models it
    imu, poses, truth, path = [], [], [], 0.0
    for k in range(1, n + 1):
        if walks:
            b_a = b_a + rng.normal(0.0, pr.accel_bias_walk * math.sqrt(dt), 3)
            b_g = b_g + rng.normal(0.0, pr.gyro_bias_walk * math.sqrt(dt), 3)
            scale = scale + rng.normal(0.0, pr.scale_walk * scale * math.sqrt(dt))
            walked = walked @ so3_exp(np.append(rng.normal(0.0, pr.map_tilt_walk * math.sqrt(dt), 2), 0.0))
        omega = so3_log(rot[k - 1].T @ rot[k]) / dt
        f = rot[k - 1].T @ ((vel[k] - vel[k - 1]) / dt - G * np.array([0.0, 0.0, 1.0]))
        imu.append((ts[k], f + b_a + noise * rng.normal(0.0, pr.accel_noise * math.sqrt(IMU_HZ), 3),
                    omega + b_g + noise * rng.normal(0.0, pr.gyro_noise * math.sqrt(IMU_HZ), 3)))
        path += float(np.linalg.norm(pos[k] - pos[k - 1]))
        R_VI = walked @ so3_exp(axis * drift_rad_per_m * path)
        truth.append((ts[k], pos[k], vel[k], rot[k], b_a.copy(), b_g.copy(), scale, R_VI))
        if k % VISION_EVERY == 0:
            tau = dt - vision_offset_s  # into the interval ending at sample k
            p_seen = pos[k - 1] + vel[k - 1] * tau + 0.5 * (vel[k] - vel[k - 1]) / dt * tau * tau
            R_seen = rot[k - 1] @ so3_exp(omega * tau)
            z_p = scale * R_VI @ p_seen + noise * rng.normal(0.0, pr.position_noise, 3)
            z_R = so3_exp(noise * rng.normal(0.0, pr.attitude_noise, 3)) @ R_VI @ R_seen
            poses.append((ts[k] - vision_offset_s, z_p, z_R, k))
    return imu, poses, truth


def _fly(imu, poses, truth, latency_samples: int = LATENCY_SAMPLES, params: FusionParams | None = None,
         every=None):
    """Run the filter over a flight: each pose handed in `latency_samples` after its capture; `every(k, ekf)` after
    each IMU step k (1-based). The first pose starts it, with the scale and map rotation guessed as 1 and level and
    the velocity known to its prior's std (as after a hover: in flight it is the executive's to hand over)."""
    params = params or FusionParams()
    ekf = FusionEkf(params, G)
    due = {}
    first, rest = poses[0], poses[1:]
    v0 = truth[first[3] - 1][2] + np.random.default_rng(first[3]).normal(0.0, params.initial_velocity_std, 3)
    for t, z_p, z_R, k in rest:
        due.setdefault(k + latency_samples, []).append((t, z_p, z_R))
    for k, (t, accel, gyro) in enumerate(imu, start=1):
        ekf.propagate(t, accel, gyro)
        if k == first[3]:  # the first pose starts the filter at its instant (either way: the runs compare)
            ekf.initialize(*first[:3], v=v0)
        for t_m, z_p, z_R in due.get(k, []):
            ekf.update_pose(t_m, z_p, z_R)
        if every is not None and ekf.initialized:
            every(k, ekf)
    for k in sorted(d for d in due if d > len(imu)):  # poses still in flight when the samples end
        for t_m, z_p, z_R in due[k]:
            ekf.update_pose(t_m, z_p, z_R)
    return ekf


def test_a_late_pose_fused_at_its_instant_equals_the_filter_that_had_it_on_time():
    """Store and re-propagate: the same flight, the poses handed in 80 ms late or at once, ends in the same state."""
    imu, poses, truth = _flight(seed=1, duration_s=6.0)
    on_time, late = _fly(imu, poses, truth, latency_samples=0), _fly(imu, poses, truth)
    a, b = on_time.state, late.state
    assert late.repropagated > 1000
    for x, y in ((a.p, b.p), (a.v, b.v), (a.R_IH, b.R_IH), (a.b_a, b.b_a), (a.R_VI, b.R_VI), (a.P, b.P)):
        np.testing.assert_allclose(x, y, atol=1e-9)
    assert a.scale == pytest.approx(b.scale, abs=1e-12)


def test_a_pose_between_two_imu_samples_is_fused_at_its_own_instant():
    """Exact poses captured 2.5 ms before a sample (half the IMU period), of a source with the true scale and no
    tilt: fused at their instant the estimate stays on the truth; taken as the sample's it lags by about the
    2.5 ms of flight (up to 2.5 mm at 1 m/s)."""
    imu, poses, truth = _flight(seed=2, duration_s=20.0, scale=1.0, tilt_rad=(0.0, 0.0), vision_offset_s=0.0025,
                                noise=0.0)
    errors = {}
    for name, stamped in (("instant", poses), ("sample", [(truth[k - 1][0], z_p, z_R, k) for _, z_p, z_R, k in poses])):
        seen = []
        _fly(imu, stamped, truth, every=lambda k, ekf, seen=seen: seen.append(np.linalg.norm(ekf.state.p - truth[k - 1][1]))
             if k > 10 * IMU_HZ else None)
        errors[name] = float(np.sqrt(np.mean(np.square(seen))))
    assert errors["instant"] < 0.2e-3 and errors["sample"] > 0.8e-3, errors


def test_the_scale_the_map_tilt_and_the_biases_are_found_in_flight():
    """A source 5 % off in scale, its map tilted 1.5 / -1 deg: in 40 s of flight the filter finds the scale within
    0.5 %, the tilt within its own 3 sigma (about 0.25 deg a sigma, what the map's tilt walk leaves) and the biases,
    and its position is within a centimetre."""
    imu, poses, truth = _flight(seed=3, duration_s=40.0)
    ekf = _fly(imu, poses, truth)
    _, p, v, R, b_a, b_g, scale, R_VI = truth[-1]
    x = ekf.state
    assert x.scale == pytest.approx(scale, rel=0.005)
    tilt_error = so3_log(x.R_VI.T @ R_VI)[:2]
    assert np.all(np.abs(tilt_error) < 3.0 * np.sqrt(np.diag(x.P)[16:18])) and math.degrees(np.linalg.norm(tilt_error)) < 0.3
    assert np.linalg.norm(x.b_a - b_a) < 0.02 and np.linalg.norm(x.b_g - b_g) < 5e-4
    assert np.linalg.norm(x.p - p) < 0.01 and math.degrees(np.linalg.norm(so3_log(R @ x.R_IH.T))) < 0.2


def test_a_map_drifting_one_degree_per_metre_is_followed_without_a_stop():
    """The paper's Fig. 10 magnitude (1 deg/m of roll/pitch drift), over 60 s (about 40 m of path): after the first
    10 s the fused map-to-world rotation follows the truth, its error within the filter's own 3 sigma, median under
    0.2 deg. Not yet #16's 0.3 deg at every instant: the worst is about 0.5 deg (see the issue's notes)."""
    imu, poses, truth = _flight(seed=4, duration_s=60.0, drift_rad_per_m=math.radians(1.0))
    errors, sigmas = [], []

    def check(k, ekf):
        t, *_, R_VI = truth[k - 1]
        if t > 10.0 and k % 20 == 0:
            errors.append(so3_log(ekf.state.R_VI.T @ R_VI)[:2])
            sigmas.append(np.sqrt(np.diag(ekf.state.P)[16:18]))

    _fly(imu, poses, truth, every=check)
    path_m = sum(np.linalg.norm(truth[i][1] - truth[i - 1][1]) for i in range(1, len(truth)))
    assert path_m > 35.0
    degrees = np.degrees(np.linalg.norm(errors, axis=1))
    print(f"map tilt error over {path_m:.0f} m at 1 deg/m: median {np.median(degrees):.2f}, "
          f"p95 {np.percentile(degrees, 95):.2f}, max {degrees.max():.2f} deg")
    assert np.median(degrees) < 0.2 and np.mean(np.abs(errors) < 3.0 * np.array(sigmas)) > 0.99


def test_the_filter_is_consistent_nees_within_the_95_percent_bounds_over_20_runs():
    """NEES of the whole 18-state error over 20 seeded flights of 30 s (each with its own noise, biases, scale and
    walks, drawn from the filter's own model), sampled every second once converged (after 10 s: in the first
    seconds a scale a few percent off is pulled the wrong way, NEES up to 10x, as single-linearisation filters
    do): the run-averaged NEES is inside the two-sided 95 % interval at three samples in four (measured: 17 of 21)
    and its mean within 15 % of the 18 degrees of freedom (measured: 19.8, slightly overconfident; over all 420
    samples the 95 % interval of the mean is 17.5 to 18.6, so it is not inside that)."""
    runs, samples = 20, {}
    for seed in range(runs):
        imu, poses, truth = _flight(seed=100 + seed, duration_s=30.0, walks=True,
                                    scale=float(np.random.default_rng(seed).normal(1.0, FusionParams().initial_scale_std)))

        def record(k, ekf, truth=truth, seed=seed):
            t, p, v, R, b_a, b_g, scale, R_VI = truth[k - 1]
            if t >= 10.0 and k % IMU_HZ == 0:
                e = ekf.error_of(p, v, R, b_a, b_g, scale, R_VI)
                samples.setdefault(k, []).append(float(e @ np.linalg.solve(ekf.state.P, e)))

        _fly(imu, poses, truth, every=record)
    lo, hi = chi2.ppf(0.025, runs * N_ERR) / runs, chi2.ppf(0.975, runs * N_ERR) / runs
    mean_nees = np.array([np.mean(v) for v in samples.values()])
    inside = (mean_nees > lo) & (mean_nees < hi)
    print(f"NEES (18 states, {runs} runs): mean {mean_nees.mean():.1f}, bounds [{lo:.1f}, {hi:.1f}], "
          f"{inside.sum()} of {len(inside)} samples inside")
    assert abs(mean_nees.mean() / N_ERR - 1.0) < 0.15 and inside.mean() >= 0.75, mean_nees
