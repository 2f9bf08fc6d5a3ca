"""Offline design of the per-axis discrete LQG/LTR position controllers (paper Section 6), with python-control.

Per axis the continuous model is the attitude loop T(s) = w^2 / (s^2 + 2 d w s + w^2) acting on the commanded
net force, then the point mass (force / m, double integration); the z axis is the double integrator only.
It is discretised with a zero-order hold, the loop delay is appended at the output as a shift register of
whole samples, and an output-error integrator plus feed-forward complete the structure of paper Figure 6.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import control as ct
import numpy as np

from executive.control.analysis import (FREQUENCY_POINTS, AxisFigures, Pole, label_poles, loop_margins, noise_gain,
                                        step_figures)
from executive.control.errors import ControlDesignError
from executive.control.profiles import PROFILES, AxisWeights, Profile, ReferenceShaping
from executive.control.runtime import AxisGains
from hal.vehicle import VehicleParams

AXES = ("x", "y", "z")
MAX_DELAY_SAMPLES = 10
def delay_samples(delay_s: float, rate_hz: float) -> int:
    """Loop delay as whole samples, rounded up.

    80.6 ms is the paper's maximum delay; a design for less delay than the vehicle has loses phase margin
    it counted on, a design for more only gives away a little speed, so 1.61 samples at 20 Hz become 2
    (the paper's four delay poles in Figure 7 are 2 samples each for regulator and observer).
    """
    return int(math.ceil(delay_s * rate_hz - 1e-9))


def check_rate_and_delay(rate_hz: float, delay_s: float) -> int:
    """Validate the control rate and loop delay; return the delay in samples."""
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ControlDesignError(f"control rate must be a positive number of Hz, got {rate_hz!r}")
    if not (isinstance(delay_s, (int, float)) and math.isfinite(delay_s) and delay_s >= 0):
        raise ControlDesignError(f"loop delay must be a non-negative number of seconds, got {delay_s!r}")
    n = delay_samples(delay_s, rate_hz)
    if n > MAX_DELAY_SAMPLES:
        raise ControlDesignError(
            f"loop delay {delay_s:g} s is {n} samples at {rate_hz:g} Hz; at most {MAX_DELAY_SAMPLES} are supported")
    return n


def get_profile(name: str) -> Profile:
    """The named profile, or ControlDesignError listing the known names."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ControlDesignError(f"unknown controller profile {name!r}; known: {', '.join(sorted(PROFILES))}") from None


@dataclass(frozen=True)
class AxisPlant:
    """Discrete design plant of one axis: x[k+1] = F x[k] + G u[k], y[k] = C x[k] (delay included)."""

    axis: str
    dt_s: float
    delay_samples: int
    n_plant: int  # states before the delay shift register
    F: np.ndarray
    G: np.ndarray  # (n, 1), input = commanded net force, N
    C: np.ndarray  # (1, n), output = measured position, m
    A_cont: np.ndarray
    B_cont: np.ndarray
    psi: np.ndarray  # (n,) steady state per metre of constant output (feed-forward, Figure 6)
    lam: float  # steady input per metre of constant output
    state_names: tuple[str, ...]

    @property
    def n(self) -> int:
        """Number of discrete states including the delay."""
        return self.F.shape[0]

    def ss(self) -> ct.StateSpace:
        """The plant as a python-control discrete state-space system."""
        return ct.ss(self.F, self.G, self.C, 0.0, self.dt_s)


def axis_plant(vehicle: VehicleParams, axis: str, rate_hz: float = 20.0, delay_s: float | None = None) -> AxisPlant:
    """Build the discrete plant of axis 'x', 'y' or 'z' (ZOH at rate_hz, output delay rounded up to samples)."""
    if axis not in AXES:
        raise ControlDesignError(f"axis must be one of {AXES}, got {axis!r}")
    try:
        vehicle.validate()
    except ValueError as exc:
        raise ControlDesignError(str(exc)) from None
    delay = vehicle.loop_delay_s if delay_s is None else delay_s
    n_delay = check_rate_and_delay(rate_hz, delay)
    dt = 1.0 / rate_hz
    m = vehicle.mass_kg
    if axis == "z":
        A = np.array([[0.0, 1.0], [0.0, 0.0]])
        B = np.array([[0.0], [1.0 / m]])
        names = ["r", "v"]
    else:
        w, d = vehicle.attitude_omega_rad_s, vehicle.attitude_damping
        A = np.array([[0.0, 1.0, 0.0, 0.0],
                      [0.0, 0.0, 1.0 / m, 0.0],
                      [0.0, 0.0, 0.0, 1.0],
                      [0.0, 0.0, -w * w, -2.0 * d * w]])
        B = np.array([[0.0], [0.0], [0.0], [w * w]])
        names = ["r", "v", "F", "F_dot"]
    n_p = A.shape[0]
    C_p = np.zeros((1, n_p))
    C_p[0, 0] = 1.0
    discrete = ct.c2d(ct.ss(A, B, C_p, 0.0), dt, method="zoh")
    n = n_p + n_delay
    F = np.zeros((n, n))
    F[:n_p, :n_p] = discrete.A
    G = np.zeros((n, 1))
    G[:n_p] = discrete.B
    C = np.zeros((1, n))
    if n_delay == 0:
        C[0, :n_p] = C_p
    else:
        F[n_p, :n_p] = C_p
        for i in range(1, n_delay):
            F[n_p + i, n_p + i - 1] = 1.0
        C[0, n - 1] = 1.0
    names += [f"y_d{i + 1}" for i in range(n_delay)]
    psi, lam = _steady_state_map(F, G, C)
    return AxisPlant(axis=axis, dt_s=dt, delay_samples=n_delay, n_plant=n_p, F=F, G=G, C=C, A_cont=A, B_cont=B,
                     psi=psi, lam=lam, state_names=tuple(names))


def _steady_state_map(F: np.ndarray, G: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, float]:
    """Solve x = F x + G u, C x = 1 for (x, u): the feed-forward gains that give unity steady-state gain."""
    n = F.shape[0]
    lhs = np.block([[F - np.eye(n), G], [C, np.zeros((1, 1))]])
    rhs = np.zeros(n + 1)
    rhs[n] = 1.0
    if np.linalg.matrix_rank(lhs) < n + 1:
        raise ControlDesignError("plant has a transmission zero at z = 1, so no input holds a constant output")
    sol = np.linalg.solve(lhs, rhs)
    return sol[:n], float(sol[n])


def _marginal_modes_failing(A: np.ndarray, B: np.ndarray) -> list[complex]:
    """Eigenvalues |z| >= 1 of A that fail the PBH test rank [zI - A, B] = n (not stabilisable)."""
    n = A.shape[0]
    failing = []
    for z in np.linalg.eigvals(A):
        if abs(z) >= 1.0 - 1e-9:
            pbh = np.hstack([z * np.eye(n) - A, B.astype(complex)])
            if np.linalg.matrix_rank(pbh, tol=1e-8 * max(1.0, np.linalg.norm(pbh))) < n:
                failing.append(complex(z))
    return failing


@dataclass(frozen=True)
class AxisDesign:
    """A designed axis: plant, gains, the controller u = K(y, r) as a discrete state-space and its figures."""

    axis: str
    profile: str
    plant: AxisPlant
    weights: AxisWeights
    reference: ReferenceShaping | None
    observer_form: str
    K_x: np.ndarray  # (n,) state-feedback gain
    K_i: float  # integrator gain
    L: np.ndarray  # (n,) predictor-form observer gain, x_hat[k+1] = F x_hat + G u + L (y - C x_hat)
    M: np.ndarray  # (n,) filter-form gain, x_hat[k|k] = x_hat[k|k-1] + M (y - C x_hat[k|k-1])
    K_ref: np.ndarray | None  # reference-model gain on [plant states, force]
    u_ref_max_n: tuple[float, float] | None  # runtime clip of the reference model's force (low, high)
    A_c: np.ndarray
    B_c: np.ndarray  # columns: y, r
    C_c: np.ndarray
    D_c: np.ndarray  # columns: y, r
    figures: AxisFigures = field(compare=False)

    def loop_ss(self) -> ct.StateSpace:
        """Loop transfer at the plant input, L = -K_y P (negative-feedback convention)."""
        return _loop(self.plant, self.A_c, self.B_c, self.C_c, self.D_c)

    def closed_loop_ss(self) -> ct.StateSpace:
        """Closed loop from [r, d] (d = force disturbance at the plant input) to [y, u] on the design plant."""
        return _closed_loop(self.plant, self.A_c, self.B_c, self.C_c, self.D_c)

    def runtime_gains(self) -> AxisGains:
        """The numpy-only gains the runtime controller needs."""
        p = self.plant
        return AxisGains(dt_s=p.dt_s, F=p.F.copy(), G=p.G[:, 0].copy(), C=p.C[0].copy(), psi=p.psi.copy(),
                         lam=p.lam, n_plant=p.n_plant, K_x=self.K_x.copy(), K_i=self.K_i, L=self.L.copy(),
                         M=self.M.copy(), filter_form=self.observer_form == "filter",
                         setpoint_weight=self.weights.setpoint_weight,
                         K_ref=None if self.K_ref is None else self.K_ref.copy(),
                         ref_max_error_m=math.inf if self.reference is None else self.reference.max_error_m,
                         u_ref_limits=self.u_ref_max_n)

    def to_dict(self) -> dict:
        """JSON-ready description: plant, gains, controller state-space and figures."""
        p = self.plant
        return {
            "axis": self.axis,
            "profile": self.profile,
            "observer_form": self.observer_form,
            "plant": {"dt_s": p.dt_s, "delay_samples": p.delay_samples, "state_names": list(p.state_names),
                      "F": p.F.tolist(), "G": p.G.tolist(), "C": p.C.tolist(),
                      "A_continuous": p.A_cont.tolist(), "B_continuous": p.B_cont.tolist(),
                      "psi": p.psi.tolist(), "lambda": p.lam},
            "weights": vars(self.weights),
            "reference_shaping": None if self.reference is None else vars(self.reference),
            "gains": {"K_x": self.K_x.tolist(), "K_i": self.K_i, "L": self.L.tolist(), "M": self.M.tolist(),
                      "K_ref": None if self.K_ref is None else self.K_ref.tolist()},
            "controller": {"inputs": ["y", "r"], "outputs": ["u"], "dt_s": p.dt_s,
                           "A": self.A_c.tolist(), "B": self.B_c.tolist(), "C": self.C_c.tolist(),
                           "D": self.D_c.tolist(),
                           "note": "u = commanded net force (N); linear while the reference model's clips are inactive"},
            "figures": self.figures.to_dict(),
        }


def solve_dlqr(F: np.ndarray, G: np.ndarray, Q: np.ndarray, R: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """python-control's dlqr (u = -K x minimising sum x'Qx + u'Ru) with failures as ControlDesignError."""
    try:
        K, S, poles = ct.dlqr(np.atleast_2d(F), np.atleast_2d(G), np.atleast_2d(Q), np.atleast_2d(R))
    except Exception as exc:  # python-control raises several types for failed Riccati solutions
        raise ControlDesignError(f"{what} LQR design failed: {exc}") from None
    return np.asarray(K, dtype=float), np.asarray(S, dtype=float), np.asarray(poles)


def solve_dlqe(F: np.ndarray, C: np.ndarray, W: np.ndarray, V: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """python-control's dlqe with process noise W on every state (predictor gain L, covariance P, poles)."""
    F = np.atleast_2d(F)
    try:
        L, P, poles = ct.dlqe(F, np.eye(F.shape[0]), np.atleast_2d(C), np.atleast_2d(W), np.atleast_2d(V))
    except Exception as exc:
        raise ControlDesignError(f"{what} Kalman observer design failed: {exc}") from None
    return np.asarray(L, dtype=float), np.asarray(P, dtype=float), np.asarray(poles)


def lqr_gains(plant: AxisPlant, weights: AxisWeights) -> tuple[np.ndarray, float, np.ndarray]:
    """LQR on the plant augmented with xi[k+1] = xi[k] + dt y[k]; returns (K_x, K_i, regulator poles)."""
    n = plant.n
    for name in ("q_position", "q_velocity", "q_integral", "q_ltr", "w_position", "r_force"):
        value = getattr(weights, name)
        if not (math.isfinite(value) and value >= 0):
            raise ControlDesignError(f"weight {name} must be a finite non-negative number, got {value!r}")
    if weights.r_force <= 0:
        raise ControlDesignError(f"weight r_force must be positive, got {weights.r_force!r}")
    F_i = np.block([[plant.F, np.zeros((n, 1))], [plant.dt_s * plant.C, np.ones((1, 1))]])
    G_i = np.vstack([plant.G, np.zeros((1, 1))])
    failing = _marginal_modes_failing(F_i, G_i)
    if failing:
        raise ControlDesignError(f"{plant.axis} axis is not stabilisable: modes z = {failing} cannot be moved by the force")
    Q = np.zeros((n + 1, n + 1))
    Q[0, 0] = weights.q_position
    Q[1, 1] = weights.q_velocity
    Q[n, n] = weights.q_integral
    unpenalised = _marginal_modes_failing(F_i.T, np.sqrt(Q))
    if unpenalised:
        raise ControlDesignError(
            f"{plant.axis} axis LQR weights leave modes z = {unpenalised} unpenalised (unstable design); raise q_integral/q_position")
    K, _, poles = solve_dlqr(F_i, G_i, Q, np.array([[weights.r_force]]), f"{plant.axis} axis")
    return K[0, :n].copy(), float(K[0, n]), np.asarray(poles)


def kalman_gains(plant: AxisPlant, q_ltr: float, w_position: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steady-state Kalman observer with process noise w_position^2 e_r e_r^T + q^2 G G^T, unit measurement noise.

    Returns the predictor gain L (as python-control's dlqe), the filter gain M = P C^T (C P C^T + 1)^-1
    and the observer poles eig(F - L C).
    """
    F, G, C = plant.F, plant.G, plant.C
    failing = _marginal_modes_failing(F.T, C.T)
    if failing:
        raise ControlDesignError(f"{plant.axis} axis is not observable from the position: modes z = {failing}")
    if not (math.isfinite(q_ltr) and q_ltr > 0):
        raise ControlDesignError(f"LTR knob q must be positive, got {q_ltr!r}")
    if not (math.isfinite(w_position) and w_position >= 0):
        raise ControlDesignError(f"nominal position noise must be non-negative, got {w_position!r}")
    W = q_ltr ** 2 * (G @ G.T)
    W[0, 0] += w_position ** 2
    W = 0.5 * (W + W.T)
    L, P, poles = solve_dlqe(F, C, W, np.eye(1), f"{plant.axis} axis")
    M = (P @ C.T) / ((C @ P @ C.T)[0, 0] + 1.0)
    return L[:, 0].copy(), M[:, 0].copy(), poles


def reference_gains(plant: AxisPlant, shaping: ReferenceShaping) -> tuple[np.ndarray, np.ndarray]:
    """LQR of the reference model: undelayed plant with its force as a state driven by a weighted force rate."""
    n_p = plant.n_plant
    F_u, G_u = plant.F[:n_p, :n_p], plant.G[:n_p]
    F_r = np.block([[F_u, G_u], [np.zeros((1, n_p)), np.ones((1, 1))]])
    G_r = np.vstack([np.zeros((n_p, 1)), [[plant.dt_s]]])
    Q = np.zeros((n_p + 1, n_p + 1))
    Q[0, 0] = shaping.q_position
    Q[1, 1] = shaping.q_velocity
    Q[n_p, n_p] = shaping.q_force
    if min(shaping.q_position, shaping.q_velocity, shaping.q_force) < 0 or shaping.r_force_rate <= 0:
        raise ControlDesignError("reference shaping weights must be non-negative (r_force_rate positive)")
    if shaping.q_position <= 0:
        raise ControlDesignError("reference shaping needs q_position > 0, or the model never reaches the reference")
    K, _, poles = solve_dlqr(F_r, G_r, Q, np.array([[shaping.r_force_rate]]), f"{plant.axis} axis reference-model")
    return K[0].copy(), poles


def _controller_matrices(plant: AxisPlant, K_x: np.ndarray, K_i: float, L: np.ndarray, M: np.ndarray,
                         filter_form: bool, K_ref: np.ndarray | None,
                         setpoint_weight: float = 1.0) -> tuple[np.ndarray, ...]:
    """Controller state-space over s = [x_hat, xi, (x_ref, u_ref)], inputs [y, r], output u.

    Every signal is a row vector over [states, y, r]; this is the same arithmetic the runtime performs.
    """
    n, n_p, dt = plant.n, plant.n_plant, plant.dt_s
    F, G, C = plant.F, plant.G[:, 0], plant.C[0]
    n_ref = 0 if K_ref is None else n + 1
    n_s = n + 1 + n_ref
    dim = n_s + 2
    iy, ir = n_s, n_s + 1

    def unit(i: int) -> np.ndarray:
        row = np.zeros(dim)
        row[i] = 1.0
        return row

    X_hat = np.zeros((n, dim))
    X_hat[:, :n] = np.eye(n)
    Xi = unit(n)
    Y, R = unit(iy), unit(ir)
    if K_ref is None:
        X_ref = np.outer(setpoint_weight * plant.psi, R)
        U_ref = setpoint_weight * plant.lam * R
    else:
        X_ref = np.zeros((n, dim))
        X_ref[:, n + 1:2 * n + 1] = np.eye(n)
        U_ref = unit(2 * n + 1)
    Y_ref = R if K_ref is None else C @ X_ref
    innovation = Y - C @ X_hat
    X_bar = X_hat + np.outer(M, innovation) if filter_form else X_hat
    U = U_ref - K_x @ (X_bar - X_ref) - K_i * Xi
    if filter_form:
        X_hat_next = F @ X_bar + np.outer(G, U)
    else:
        X_hat_next = F @ X_hat + np.outer(G, U) + np.outer(L, innovation)
    Xi_next = Xi + dt * (Y - Y_ref)
    rows = [X_hat_next, Xi_next[None, :]]
    if K_ref is not None:
        ref_error = np.vstack([X_ref[:n_p] - np.outer(plant.psi[:n_p], R), (U_ref - plant.lam * R)[None, :]])
        W_ref = -K_ref @ ref_error
        rows += [F @ X_ref + np.outer(G, U_ref), (U_ref + dt * W_ref)[None, :]]
    nxt = np.vstack(rows)
    return nxt[:, :n_s], nxt[:, n_s:], U[None, :n_s], U[None, n_s:]


def _loop(plant: AxisPlant, A_c, B_c, C_c, D_c) -> ct.StateSpace:
    """L = -K_y P: the loop broken at the plant input (u -> y -> u')."""
    K_y = ct.ss(A_c, B_c[:, :1], C_c, D_c[:, :1], plant.dt_s)
    return -(K_y * plant.ss())


def _closed_loop(plant: AxisPlant, A_c, B_c, C_c, D_c) -> ct.StateSpace:
    """Closed loop from [r, d] to [y, u]; d is a force disturbance added at the plant input."""
    F, G, C = plant.F, plant.G, plant.C
    B_y, B_r, D_y, D_r = B_c[:, :1], B_c[:, 1:], D_c[:, :1], D_c[:, 1:]
    n_c = A_c.shape[0]
    A_cl = np.block([[F + G @ D_y @ C, G @ C_c], [B_y @ C, A_c]])
    B_cl = np.block([[G @ D_r, G], [B_r, np.zeros((n_c, 1))]])
    C_cl = np.vstack([np.hstack([C, np.zeros((1, n_c))]), np.hstack([D_y @ C, C_c])])
    D_cl = np.block([[np.zeros((1, 2))], [D_r, np.zeros((1, 1))]])
    return ct.ss(A_cl, B_cl, C_cl, D_cl, plant.dt_s, inputs=["r", "d"], outputs=["y", "u"])


def synthesize(plant: AxisPlant, weights: AxisWeights, observer_form: str = "predictor",
               reference: ReferenceShaping | None = None, u_ref_limits: tuple[float, float] | None = None,
               profile_name: str = "custom", frequency_points: int = FREQUENCY_POINTS,
               disk: bool = True) -> AxisDesign:
    """LQG/LTR design of one axis on a given plant, with its figures; ControlDesignError if it fails."""
    if observer_form not in ("predictor", "filter"):
        raise ControlDesignError(f"observer form must be 'predictor' or 'filter', got {observer_form!r}")
    L, M, obs_poles = kalman_gains(plant, weights.q_ltr, weights.w_position)
    K_x, K_i, reg_poles = lqr_gains(plant, weights)
    K_ref, ref_poles = (None, np.array([])) if reference is None else reference_gains(plant, reference)
    b = weights.setpoint_weight
    if not (math.isfinite(b) and 0.0 <= b <= 1.0):
        raise ControlDesignError(f"setpoint weight must be within [0, 1], got {b!r}")
    A_c, B_c, C_c, D_c = _controller_matrices(plant, K_x, K_i, L, M, observer_form == "filter", K_ref, b)
    n_d, dt = plant.delay_samples, plant.dt_s
    poles = label_poles(reg_poles, "regulator", n_d, dt) + label_poles(obs_poles, "observer", n_d, dt)
    if K_ref is not None:
        ref_all = np.concatenate([ref_poles, np.zeros(n_d)])
        poles += label_poles(ref_all, "reference", n_d, dt)
    unstable = [p.z for p in poles if abs(p.z) >= 1.0]
    if unstable:
        raise ControlDesignError(f"{plant.axis} axis closed loop is unstable: poles z = {unstable}")
    margins = loop_margins(_loop(plant, A_c, B_c, C_c, D_c), dt, frequency_points, disk)
    step = step_figures(_closed_loop(plant, A_c, B_c, C_c, D_c), dt)
    noise, noise_w = noise_gain(plant, A_c, B_c, C_c, D_c, frequency_points)
    figures = AxisFigures(poles=tuple(poles), **margins, noise_gain_n_per_m=noise, noise_gain_rad_s=noise_w,
                          **{k: v for k, v in step.items() if k not in ("t", "y", "u")})
    return AxisDesign(axis=plant.axis, profile=profile_name, plant=plant, weights=weights, reference=reference,
                      observer_form=observer_form, K_x=K_x, K_i=K_i, L=L, M=M, K_ref=K_ref,
                      u_ref_max_n=u_ref_limits if reference is not None else None,
                      A_c=A_c, B_c=B_c, C_c=C_c, D_c=D_c, figures=figures)


def reference_force_limits(vehicle: VehicleParams, axis: str, shaping: ReferenceShaping) -> tuple[float, float]:
    """Runtime clip of the reference model's force: a fraction of the tilt limit (x, y) or the thrust floor (z)."""
    mg = vehicle.mass_kg * vehicle.g_m_s2
    if axis == "z":
        limit = shaping.max_force_fraction * 0.5 * mg
    else:
        limit = shaping.max_force_fraction * mg * math.tan(vehicle.max_tilt_rad)
    return (-limit, limit)


@functools.lru_cache(maxsize=64)
def design_axis(vehicle: VehicleParams, axis: str, profile: str = "default", rate_hz: float = 20.0,
                delay_s: float | None = None) -> AxisDesign:
    """Design one axis with a named profile (cached per vehicle, axis, profile, rate and delay)."""
    prof = get_profile(profile)
    plant = axis_plant(vehicle, axis, rate_hz, delay_s)
    shaping = prof.reference(axis)
    limits = None if shaping is None else reference_force_limits(vehicle, axis, shaping)
    return synthesize(plant, prof.weights(axis), prof.observer_form, shaping, limits, prof.name)


@functools.lru_cache(maxsize=32)
def _design_xyz(vehicle: VehicleParams, profile: str, rate_hz: float, delay_s: float | None) -> tuple[AxisDesign, ...]:
    x = design_axis(vehicle, "x", profile, rate_hz, delay_s)
    return x, replace(x, axis="y", plant=replace(x.plant, axis="y")), design_axis(vehicle, "z", profile, rate_hz, delay_s)


def design_all(vehicle: VehicleParams, profile: str = "default", rate_hz: float = 20.0,
               delay_s: float | None = None) -> dict[str, AxisDesign]:
    """Designs for x, y, z (cached); y is the x design relabelled since the model is symmetric in x and y."""
    return dict(zip(AXES, _design_xyz(vehicle, profile, rate_hz, delay_s)))
