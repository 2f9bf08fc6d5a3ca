"""Tests of the control room: reference values, the paper and default profiles, runtime behaviour, errors."""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import pytest

from executive.control import cli_design
from executive.control.design import (AxisPlant, axis_plant, delay_samples, design_all, design_axis, solve_dlqe,
                                      solve_dlqr, synthesize)
from executive.control.errors import ControlDesignError
from executive.input_transform import (attitude_to_forces, forces_to_attitude, limit_forces,
                                               yaw_rate_command)
from executive.control.plugin import LqgController
from executive.control.profiles import AxisWeights
from executive.control.runtime import AxisController
from hal.vehicle import VehicleParams

VEHICLE = VehicleParams()
MG = VEHICLE.mass_kg * VEHICLE.g_m_s2


@pytest.fixture(scope="module")
def reports() -> dict[str, dict]:
    """The `--json` report of both profiles, through a JSON round trip (what an outsider would read)."""
    return {p: json.loads(json.dumps(cli_design.design_report(p, 20.0, None))) for p in ("paper", "default")}


# ---------- reference values ----------

def test_scalar_lqr_matches_closed_form() -> None:
    """x+ = a x + b u, cost q x^2 + r u^2: P solves b^2 P^2 + (r - q b^2 - a^2 r) P - q r = 0, K = a b P / (r + b^2 P)."""
    a, b, q, r = 1.1, 0.5, 2.0, 3.0
    c1 = r - q * b * b - a * a * r
    P = (-c1 + math.sqrt(c1 * c1 + 4 * b * b * q * r)) / (2 * b * b)
    K_closed = a * b * P / (r + b * b * P)
    K, S, poles = solve_dlqr(a, b, q, r, "scalar")
    assert K[0, 0] == pytest.approx(K_closed, rel=1e-10)
    assert S[0, 0] == pytest.approx(P, rel=1e-10)
    assert poles[0].real == pytest.approx(a - b * K_closed, rel=1e-10)


def test_scalar_kalman_matches_closed_form() -> None:
    """x+ = a x + w, y = x + v: prior variance P = a^2 P V/(P + V) + W, predictor gain L = a P / (P + V)."""
    a, W, V = 0.9, 0.2, 0.5
    c1 = V - W - a * a * V
    P = (-c1 + math.sqrt(c1 * c1 + 4 * W * V)) / 2
    L, Pc, _ = solve_dlqe(a, 1.0, W, V, "scalar")
    assert Pc[0, 0] == pytest.approx(P, rel=1e-10)
    assert L[0, 0] == pytest.approx(a * P / (P + V), rel=1e-10)


def test_axis_gains_satisfy_the_riccati_equations() -> None:
    """The designed K_x, K_i and L are the DARE optimal gains (checked with numpy only)."""
    d = design_axis(VEHICLE, "x", "paper")
    p, w = d.plant, d.weights
    n = p.n
    F_i = np.block([[p.F, np.zeros((n, 1))], [p.dt_s * p.C, np.ones((1, 1))]])
    G_i = np.vstack([p.G, np.zeros((1, 1))])
    Q = np.zeros((n + 1, n + 1))
    Q[0, 0], Q[1, 1], Q[n, n] = w.q_position, w.q_velocity, w.q_integral
    K = np.append(d.K_x, d.K_i)[None, :]
    S = Q.copy()
    for _ in range(20000):  # value iteration of the DARE, independent of python-control
        S_next = Q + F_i.T @ S @ F_i - F_i.T @ S @ G_i @ np.linalg.solve(w.r_force + G_i.T @ S @ G_i, G_i.T @ S @ F_i)
        if np.allclose(S_next, S, rtol=1e-13, atol=1e-12):
            break
        S = S_next
    K_iter = np.linalg.solve(w.r_force + G_i.T @ S @ G_i, G_i.T @ S @ F_i)
    np.testing.assert_allclose(K, K_iter, rtol=1e-6)
    np.testing.assert_allclose(p.F @ d.M, d.L, rtol=1e-8, atol=1e-12)


def test_delay_rounds_up_to_two_samples() -> None:
    assert delay_samples(0.0806, 20.0) == 2
    assert delay_samples(0.1, 20.0) == 2  # exact multiples are not pushed up by float error
    assert delay_samples(0.0, 20.0) == 0
    plant = axis_plant(VEHICLE, "x")
    assert plant.delay_samples == 2 and plant.n == 6
    assert axis_plant(VEHICLE, "z").n == 4


def test_plant_is_zoh_of_the_continuous_model() -> None:
    """F = expm(A dt) and G = int_0^dt expm(A s) ds B, checked with scipy's expm of the augmented matrix."""
    from scipy.linalg import expm

    p = axis_plant(VEHICLE, "x")
    n_p = p.n_plant
    aug = np.zeros((n_p + 1, n_p + 1))
    aug[:n_p, :n_p] = p.A_cont
    aug[:n_p, n_p:] = p.B_cont
    e = expm(aug * p.dt_s)
    np.testing.assert_allclose(p.F[:n_p, :n_p], e[:n_p, :n_p], atol=1e-12)
    np.testing.assert_allclose(p.G[:n_p], e[:n_p, n_p:], atol=1e-12)
    np.testing.assert_allclose(p.F @ p.psi + p.G[:, 0] * p.lam, p.psi, atol=1e-12)
    assert float(p.C[0] @ p.psi) == pytest.approx(1.0)


# ---------- independent analysis of the exported state-space ----------

def _loop_response(axis: dict, omega: np.ndarray) -> np.ndarray:
    """L(e^{j w dt}) = -K_y(z) P(z) from the JSON matrices, numpy only."""
    plant, ctrl = axis["plant"], axis["controller"]
    F, G, C = (np.array(plant[k]) for k in ("F", "G", "C"))
    A, B, Cc, D = (np.array(ctrl[k]) for k in ("A", "B", "C", "D"))
    z = np.exp(1j * omega * plant["dt_s"])
    eye_p, eye_c = np.eye(F.shape[0]), np.eye(A.shape[0])
    P = np.array([(C @ np.linalg.solve(zi * eye_p - F, G))[0, 0] for zi in z])
    K = np.array([(Cc @ np.linalg.solve(zi * eye_c - A, B[:, :1]))[0, 0] for zi in z]) + D[0, 0]
    return -K * P


def _margins_numpy(axis: dict) -> dict:
    dt = axis["plant"]["dt_s"]
    omega = np.logspace(-3, math.log10(0.9999 * math.pi / dt), 12000)
    L = _loop_response(axis, omega)
    mag = np.abs(L)
    out = {"pm": [], "gm_db": []}
    for i in np.nonzero(np.diff(np.sign(mag - 1.0)))[0]:
        f = (1.0 - mag[i]) / (mag[i + 1] - mag[i])
        Lc = L[i] + f * (L[i + 1] - L[i])
        out["pm"].append(math.degrees(np.angle(-Lc)))
    for i in np.nonzero(np.diff(np.sign(L.imag)))[0]:
        f = -L.imag[i] / (L.imag[i + 1] - L.imag[i])
        re = L.real[i] + f * (L.real[i + 1] - L.real[i])
        if re < 0:
            out["gm_db"].append(-20 * math.log10(-re))
    out["modulus"] = float(np.min(np.abs(1 + L)))
    return out


def _simulate_json_step(axis: dict, steps: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """1 m reference step through the JSON plant and controller, numpy only."""
    plant, ctrl = axis["plant"], axis["controller"]
    F, G, C = (np.array(plant[k]) for k in ("F", "G", "C"))
    A, B, Cc, D = (np.array(ctrl[k]) for k in ("A", "B", "C", "D"))
    x, xc = np.zeros(F.shape[0]), np.zeros(A.shape[0])
    ys, us = [], []
    for _ in range(steps):
        y = float(C[0] @ x)
        inp = np.array([y, 1.0])
        u = float(Cc[0] @ xc + D[0] @ inp)
        ys.append(y)
        us.append(u)
        x = F @ x + G[:, 0] * u
        xc = A @ xc + B @ inp
    return np.array(ys), np.array(us)


@pytest.mark.parametrize("profile", ["paper", "default"])
def test_margins_recomputed_from_json(reports: dict, profile: str) -> None:
    for name, axis in reports[profile]["axes"].items():
        fig = axis["figures"]
        m = _margins_numpy(axis)
        pm = min(m["pm"], key=abs)
        assert pm == pytest.approx(fig["phase_margin_deg"], abs=0.1), name
        upper = min(g for g in m["gm_db"] if g > 0)
        assert upper == pytest.approx(fig["gain_margin_upper_db"], abs=0.02), name
        lower = max(g for g in m["gm_db"] if g < 0)
        assert lower == pytest.approx(fig["gain_margin_lower_db"], abs=0.05), name
        assert m["modulus"] == pytest.approx(fig["modulus_margin"], abs=2e-3), name


@pytest.mark.parametrize("profile", ["paper", "default"])
def test_step_recomputed_from_json(reports: dict, profile: str) -> None:
    for name, axis in reports[profile]["axes"].items():
        fig = axis["figures"]
        y, u = _simulate_json_step(axis, 600)
        dt = axis["plant"]["dt_s"]
        k = int(np.argmax(y >= 0.9))
        t90 = dt * (k - 1 + (0.9 - y[k - 1]) / (y[k] - y[k - 1]))
        assert t90 == pytest.approx(fig["t90_s"], abs=1e-6), name
        assert 100 * (y.max() - 1) == pytest.approx(fig["overshoot_pct"], abs=1e-6), name
        assert np.max(np.abs(u)) == pytest.approx(fig["peak_command_n"], rel=1e-6), name
        assert y[-1] == pytest.approx(1.0, abs=1e-4), name


@pytest.mark.parametrize("profile", ["paper", "default"])
def test_closed_loop_poles_match_the_json_system(reports: dict, profile: str) -> None:
    """Separation principle: eig of the assembled closed loop equals the reported regulator/observer/reference poles."""
    for name, axis in reports[profile]["axes"].items():
        plant, ctrl = axis["plant"], axis["controller"]
        F, G, C = (np.array(plant[k]) for k in ("F", "G", "C"))
        A, B, Cc, D = (np.array(ctrl[k]) for k in ("A", "B", "C", "D"))
        A_cl = np.block([[F + G @ D[:, :1] @ C, G @ Cc], [B[:, :1] @ C, A]])
        eig = np.linalg.eigvals(A_cl)
        assert np.max(np.abs(eig)) < 1.0, name
        reported = np.array([complex(p["z_re"], p["z_im"]) for p in axis["figures"]["poles"] if not p["delay"]])
        for z in reported:
            assert np.min(np.abs(eig - z)) < 1e-5, (name, z)


# ---------- profiles ----------

@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_paper_profile_reproduces_the_papers_figures(axis: str) -> None:
    f = design_all(VEHICLE, "paper")[axis].figures
    assert f.phase_margin_deg == pytest.approx(27.7, abs=1.0)
    assert f.gain_margin_db == pytest.approx(5.5, abs=0.3)
    assert f.t90_s == pytest.approx(1.0, abs=0.05)
    assert f.overshoot_pct == pytest.approx(20.0, abs=2.0)
    assert f.steady_state_gain == pytest.approx(1.0, abs=1e-9)
    delay_poles = [p for p in f.poles if p.delay]
    assert len(delay_poles) == 4  # "except for the four poles induced by the time delay"
    assert all(abs(p.z) < 0.05 for p in delay_poles)
    for p in f.non_delay_poles:
        assert 1.0 <= p.wn_rad_s <= 32.0, p


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_default_profile_is_robust_and_fast(axis: str) -> None:
    paper = design_all(VEHICLE, "paper")[axis].figures
    f = design_all(VEHICLE, "default")[axis].figures
    assert f.phase_margin_deg >= 45.0
    assert f.gain_margin_upper_db >= 6.0
    assert f.gain_margin_lower_db <= -6.0
    assert f.disk_margin > paper.disk_margin
    assert f.t90_s <= 1.0
    assert f.overshoot_pct <= 10.0
    assert f.steady_state_gain == pytest.approx(1.0, abs=1e-9)
    assert f.t90_s <= paper.t90_s + 1e-9
    assert f.peak_command_n <= paper.peak_command_n
    # Disturbance rejection at least the paper's (crossover), for at most 15 % more measurement-noise
    # gain on x, y; z is tuned for low noise (the thrust must not jitter).
    assert f.gain_crossover_rad_s >= paper.gain_crossover_rad_s
    assert f.noise_gain_n_per_m <= (101.0 if axis == "z" else 1.15 * paper.noise_gain_n_per_m)


# ---------- input transform ----------

def test_input_transform_round_trip() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        yaw = rng.uniform(-math.pi, math.pi)
        fz = rng.uniform(-8.0, 0.49 * MG)
        h = rng.uniform(0.0, 0.99) * (MG - fz) * math.tan(VEHICLE.max_tilt_rad)
        heading = rng.uniform(-math.pi, math.pi)
        F = np.array([h * math.cos(heading), h * math.sin(heading), fz])
        assert np.allclose(limit_forces(F, VEHICLE), F)  # inside the limits
        roll, pitch, thrust = forces_to_attitude(F, yaw, VEHICLE)
        np.testing.assert_allclose(attitude_to_forces(roll, pitch, yaw, thrust, VEHICLE), F, atol=1e-9)


def test_input_transform_reference_values() -> None:
    assert forces_to_attitude(np.zeros(3), 0.3, VEHICLE) == pytest.approx((0.0, 0.0, MG))
    # Eq. (5) by hand: yaw 0, Fx = 2 N forward: theta = atan(2 / (0 - mg)) (nose down), phi = 0
    roll, pitch, thrust = forces_to_attitude(np.array([2.0, 0.0, 0.0]), 0.0, VEHICLE)
    assert pitch == pytest.approx(math.atan(2.0 / -MG)) and pitch < 0
    assert roll == pytest.approx(0.0, abs=1e-15)
    assert thrust == pytest.approx(math.hypot(2.0, MG))
    # yaw 90 deg: the same inertial force is a roll to the left side of the body (body y points to -x_I)
    roll, pitch, _ = forces_to_attitude(np.array([2.0, 0.0, 0.0]), math.pi / 2, VEHICLE)
    assert pitch == pytest.approx(0.0, abs=1e-12)
    assert roll == pytest.approx(math.atan(2.0 / -MG))


def test_thrust_floor_and_tilt_limit() -> None:
    for fz in (0.5 * MG, 0.9 * MG, 3 * MG, 1e3):
        F = limit_forces(np.array([0.0, 0.0, fz]), VEHICLE)
        assert F[2] == pytest.approx(0.5 * MG)
        _, _, thrust = forces_to_attitude(np.array([0.0, 0.0, fz]), 0.0, VEHICLE)
        assert thrust == pytest.approx(0.5 * MG)
    for F in (np.array([50.0, -30.0, 20.0]), np.array([-100.0, 0.0, -3.0]), np.array([0.0, 40.0, 0.0])):
        roll, pitch, thrust = forces_to_attitude(F, 0.7, VEHICLE)
        tilt = math.acos(math.cos(roll) * math.cos(pitch))
        assert tilt <= VEHICLE.max_tilt_rad + 1e-12
        assert thrust * math.cos(roll) * math.cos(pitch) >= 0.5 * MG - 1e-9
        applied = limit_forces(F, VEHICLE)
        cross = applied[0] * F[1] - applied[1] * F[0]
        assert np.dot(applied[:2], F[:2]) > 0 and abs(cross) < 1e-9  # direction kept
    _, _, thrust = forces_to_attitude(np.array([0.0, 0.0, -100.0]), 0.0, VEHICLE)
    assert thrust == pytest.approx(VEHICLE.max_thrust_n)


def test_yaw_rate_law() -> None:
    assert yaw_rate_command(0.04, 0.5, 0.05) == 0.0
    assert yaw_rate_command(0.06, 0.5, 0.05) == 0.5
    assert yaw_rate_command(-1.0, 0.5, 0.05) == -0.5
    assert yaw_rate_command(2 * math.pi - 0.2, 0.5, 0.05) == -0.5  # wrapped: the short way round


# ---------- runtime ----------

@pytest.mark.parametrize("profile", ["paper", "default"])
def test_runtime_equals_exported_state_space(profile: str) -> None:
    """With no limits active, the numpy runtime computes exactly the exported controller (y, r) -> u."""
    rng = np.random.default_rng(7)
    for axis in ("x", "z"):
        d = design_all(VEHICLE, profile)[axis]
        ctrl = AxisController(d.runtime_gains())
        ctrl.reset(0.0)
        xc = np.zeros(d.A_c.shape[0])
        for k in range(200):
            y, r = 0.05 * rng.standard_normal(), 0.2 * math.sin(0.1 * k)
            u_ss = float(d.C_c[0] @ xc + d.D_c[0] @ [y, r])
            u_rt = ctrl.demand(y, r)
            ctrl.commit(u_rt)
            xc = d.A_c @ xc + d.B_c @ np.array([y, r])
            assert u_rt == pytest.approx(u_ss, abs=1e-9)


def _simulate(ctrl: LqgController, r_ref: np.ndarray, steps: int, drop=lambda k: False, held: bool = False):
    """Closed loop of the plugin on the three design plants (the applied forces drive the model)."""
    plants = [ctrl.designs[a].plant for a in ("x", "y", "z")]
    x = [p.psi * 0.0 for p in plants]
    ys, cmds = [], []
    for k in range(steps):
        y = np.array([float(p.C[0] @ xi) for p, xi in zip(plants, x)])
        cmd = ctrl.step(None if drop(k) else y, None if drop(k) else 0.0, r_ref, 0.0)
        if not held:
            x = [p.F @ xi + p.G[:, 0] * f for p, xi, f in zip(plants, x, ctrl.last_forces_applied_I)]
        ys.append(y)
        cmds.append(cmd)
    return np.array(ys), cmds


@pytest.mark.parametrize("profile", ["paper", "default"])
def test_plugin_step_response_matches_design(profile: str) -> None:
    ctrl = LqgController(VEHICLE, profile)
    ctrl.reset(np.zeros(3), 0.0)
    size = 0.15 if profile == "paper" else 0.4  # a 1 m step in x and z together would exceed the tilt limit
    ys, _ = _simulate(ctrl, np.array([size, 0.0, size]), 120)
    for i, axis in ((0, "x"), (2, "z")):
        y = ys[:, i] / size
        k = int(np.argmax(y >= 0.9))
        t90 = ctrl.dt_s * (k - 1 + (0.9 - y[k - 1]) / (y[k] - y[k - 1]))
        assert t90 == pytest.approx(ctrl.designs[axis].figures.t90_s, abs=1e-6)
        assert 100 * (y.max() - 1) == pytest.approx(ctrl.designs[axis].figures.overshoot_pct, abs=1e-6)
    np.testing.assert_allclose(ys[:, 1], 0.0, atol=1e-12)


def test_missing_measurements_only_predict() -> None:
    ctrl = LqgController(VEHICLE, "default")
    ctrl.reset(np.zeros(3), 0.0)
    ctrl.step(np.array([0.1, 0.0, 0.0]), 0.0, np.zeros(3), 0.0)
    ax = ctrl.axes[0]
    g = ax.g
    before = ax.x_hat.copy()
    ctrl.step(None, None, np.zeros(3), 0.0)
    np.testing.assert_allclose(ax.x_hat, g.F @ before + g.G * ctrl.last_forces_applied_I[0], atol=1e-12)
    # on the exact model the estimate is exact, so dropping poses must not change the flight
    ref = np.array([0.8, -0.5, -0.6])
    a, b = LqgController(VEHICLE, "default"), LqgController(VEHICLE, "default")
    a.reset(np.zeros(3), 0.0)
    b.reset(np.zeros(3), 0.0)
    ys_all, _ = _simulate(a, ref, 80)
    ys_drop, _ = _simulate(b, ref, 80, drop=lambda k: k % 3 != 0)
    np.testing.assert_allclose(ys_drop, ys_all, atol=1e-9)


@pytest.mark.parametrize("profile", ["paper", "default"])
def test_shift_is_bumpless(profile: str) -> None:
    a, b = LqgController(VEHICLE, profile), LqgController(VEHICLE, profile)
    for c in (a, b):
        c.reset(np.array([0.2, -0.1, -1.0]), 0.1)
    rng = np.random.default_rng(11)
    delta = np.array([0.37, -0.21, 0.05])
    for k in range(60):
        meas = np.array([0.2, -0.1, -1.0]) + 0.03 * rng.standard_normal(3)
        ref = np.array([0.5, 0.3, -1.2])
        if k == 30:
            a.shift(delta)
        shifted = k >= 30
        ca = a.step(meas + delta if shifted else meas, 0.1, ref + delta if shifted else ref, 0.2)
        cb = b.step(meas, 0.1, ref, 0.2)
        assert ca.roll_rad == pytest.approx(cb.roll_rad, abs=1e-9)
        assert ca.pitch_rad == pytest.approx(cb.pitch_rad, abs=1e-9)
        assert ca.thrust_n == pytest.approx(cb.thrust_n, abs=1e-9)
        np.testing.assert_allclose(a.last_forces_I, b.last_forces_I, atol=1e-9)


@pytest.mark.parametrize("profile, distance_m", [("paper", 0.3), ("default", 1.0)])
def test_integrator_stops_growing_when_held_back(profile: str, distance_m: float) -> None:
    """Pinned at the origin short of the reference: the integrator winds up until the tilt limit, then stops."""
    ctrl = LqgController(VEHICLE, profile)
    ctrl.reset(np.zeros(3), 0.0)
    ref = np.array([distance_m, 0.0, 0.0])
    _simulate(ctrl, ref, 4, held=True)
    xi_start = ctrl.integrators.copy()
    assert not np.any(np.abs(ctrl.last_forces_I - ctrl.last_forces_applied_I) > 1e-9)  # not saturated yet
    _simulate(ctrl, ref, 400, held=True)  # 20 s held
    xi_held = ctrl.integrators.copy()
    _simulate(ctrl, ref, 200, held=True)  # 10 s more
    xi_later = ctrl.integrators.copy()
    assert abs(xi_held[0]) > abs(xi_start[0]) + 0.05  # it did wind up first
    assert xi_later[0] == pytest.approx(xi_held[0], abs=1e-12)
    assert not ctrl.axes[0].integrating
    tilt = math.atan2(abs(ctrl.last_forces_applied_I[0]), MG - ctrl.last_forces_applied_I[2])
    assert tilt == pytest.approx(VEHICLE.max_tilt_rad, rel=1e-9)


def test_hold_freezes_the_integrators() -> None:
    ctrl = LqgController(VEHICLE, "default")
    ctrl.reset(np.zeros(3), 0.0)
    ctrl.hold(True)
    for _ in range(40):
        ctrl.step(np.array([0.05, -0.05, 0.02]), 0.0, np.zeros(3), 0.0)
    assert np.all(ctrl.integrators == 0.0)
    ctrl.hold(False)
    ctrl.step(np.array([0.05, -0.05, 0.02]), 0.0, np.zeros(3), 0.0)
    assert np.all(ctrl.integrators != 0.0)


def test_resync_keeps_the_integrators_and_starts_the_observers_at_the_pose() -> None:
    ctrl = LqgController(VEHICLE, "default")
    ctrl.reset(np.zeros(3), 0.0)
    for _ in range(40):
        ctrl.step(np.array([0.05, -0.05, 0.02]), 0.0, np.zeros(3), 0.0)
    learnt = ctrl.integrators.copy()
    ctrl.resync(np.array([1.0, 2.0, -1.0]), 0.3)
    assert np.array_equal(ctrl.integrators, learnt) and np.all(learnt != 0.0)
    fresh = LqgController(VEHICLE, "default")
    fresh.reset(np.array([1.0, 2.0, -1.0]), 0.3)
    for a, b in zip(ctrl.axes, fresh.axes):
        assert np.array_equal(a.x_hat, b.x_hat)
    assert ctrl.yaw_estimate_rad == 0.3


def test_yaw_command_and_estimated_yaw() -> None:
    ctrl = LqgController(VEHICLE, "default", yaw_rate_rad_s=0.5, yaw_threshold_rad=0.05)
    ctrl.reset(np.zeros(3), 0.0)
    cmd = ctrl.step(np.zeros(3), 0.0, np.zeros(3), 1.0)
    assert cmd.yaw_rate_rad_s == 0.5
    cmd = ctrl.step(None, None, np.zeros(3), 0.0)  # predicted yaw 0.025 < threshold
    assert cmd.yaw_rate_rad_s == 0.0
    assert ctrl.yaw_estimate_rad == pytest.approx(0.025)
    # the transform uses the estimated yaw: an x force at yaw 90 deg is a roll
    ctrl.reset(np.zeros(3), math.pi / 2)
    for _ in range(5):
        cmd = ctrl.step(np.zeros(3), math.pi / 2, np.array([0.3, 0.0, 0.0]), math.pi / 2)
    assert abs(cmd.roll_rad) > 1e-3 and abs(cmd.pitch_rad) < 1e-9


def test_construction_is_cached_and_step_is_fast() -> None:
    LqgController(VEHICLE, "default")
    t0 = time.perf_counter()
    ctrl = LqgController(VEHICLE, "default")
    assert time.perf_counter() - t0 < 0.05
    ctrl.reset(np.zeros(3), 0.0)
    times = []
    for k in range(300):
        t0 = time.perf_counter()
        ctrl.step(np.array([0.01, 0.0, 0.0]), 0.0, np.array([0.5, 0.0, -1.0]), 0.0)
        times.append(time.perf_counter() - t0)
    assert np.median(times) < 1e-3  # loose in CI; the benchmark checks the 0.2 ms target


# ---------- bad parameters ----------

@pytest.mark.parametrize("kwargs, fragment", [
    ({"rate_hz": -5.0}, "control rate"),
    ({"rate_hz": 0.0}, "control rate"),
    ({"delay_s": 0.6}, "at most 10"),
    ({"delay_s": -0.1}, "non-negative"),
    ({"profile": "fastest"}, "unknown controller profile"),
    ({"yaw_rate_rad_s": 3.0, "yaw_threshold_rad": 0.05}, "limit-cycle"),
    ({"yaw_rate_rad_s": -1.0}, "yaw rate"),
])
def test_bad_plugin_parameters(kwargs: dict, fragment: str) -> None:
    with pytest.raises(ControlDesignError, match=fragment) as info:
        LqgController(VEHICLE, **kwargs)
    assert "\n" not in str(info.value)


def test_bad_vehicle_is_a_design_error() -> None:
    with pytest.raises(ControlDesignError, match="mass_kg"):
        LqgController(VehicleParams(mass_kg=-1.0))


def test_unobservable_and_unstable_designs() -> None:
    p = axis_plant(VEHICLE, "z")
    blind = AxisPlant(**{**p.__dict__, "C": np.zeros_like(p.C)})
    with pytest.raises(ControlDesignError, match="not observable"):
        synthesize(blind, AxisWeights(1.0, 1.0, 1.0, 10.0))
    with pytest.raises(ControlDesignError, match="unpenalised"):
        synthesize(p, AxisWeights(q_position=0.0, q_velocity=0.0, q_integral=0.0, q_ltr=10.0))
    stuck = AxisPlant(**{**p.__dict__, "G": np.zeros_like(p.G)})
    with pytest.raises(ControlDesignError, match="not stabilisable"):
        synthesize(stuck, AxisWeights(1.0, 1.0, 1.0, 10.0))
    with pytest.raises(ControlDesignError, match="setpoint weight"):
        synthesize(p, AxisWeights(1.0, 1.0, 1.0, 10.0, setpoint_weight=2.0))


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="executive")
    cli_design.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["design", *argv])
    return args.func(args)


@pytest.mark.parametrize("argv", [["--rate-hz", "-5"], ["--delay-s", "2"], ["--profile", "nope"]])
def test_cli_bad_parameters_one_line(argv: list[str], capsys) -> None:
    assert _cli(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and err.startswith("executive design:")


def test_cli_prints_writes_json_and_plots(tmp_path, capsys) -> None:
    out = tmp_path / "design.json"
    plots = tmp_path / "plots"
    assert _cli(["--profile", "paper", "--json", str(out), "--plots", str(plots)]) == 0
    text = capsys.readouterr().out
    for word in ("phase margin", "gain margin", "modulus margin", "disk margin", "T90", "overshoot",
                 "settling", "peak command", "poles"):
        assert word in text
    data = json.loads(out.read_text())
    assert data["delay_samples"] == 2 and set(data["axes"]) == {"x", "y", "z"}
    assert {"F", "G", "C", "delay_samples"} <= set(data["axes"]["x"]["plant"])
    assert data["axes"]["z"]["controller"]["inputs"] == ["y", "r"]
    for name in ("nyquist", "bode", "step", "pzmap"):
        assert (plots / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_entry_point_is_registered() -> None:
    from importlib.metadata import entry_points

    eps = {ep.name: ep for ep in entry_points(group="executive.controllers")}
    if "lqg" not in eps:
        pytest.skip("package not installed with its entry points")
    assert eps["lqg"].load() is LqgController
    assert isinstance(LqgController.description, str) and "\n" not in LqgController.description
