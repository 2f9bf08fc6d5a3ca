"""The inertial-visual fusion filter of #16 (after Weiss et al., ICRA 2012, and ethzasl_msf): an error-state EKF
driven by the IMU that takes a pose source's body pose as a measurement.

Nominal state: body position p and velocity v in I (z down, metres), attitude R_IH, accelerometer and gyro
biases b_a, b_g (body frame), the pose source's scale lambda (its units per metre) and the rotation R_VI from I
into the source's frame V (the map's tilt against gravity: what a realign stop removes). The source measures
z_p = lambda R_VI p and z_R = R_VI R_IH. Error state (18): dp, dv, dtheta (R_IH = Exp(dtheta) R^_IH, in I),
db_a, db_g, dlambda, dphi (R_VI = R^_VI Exp(dphi), its x and y only: the map's roll and pitch are observable
against gravity, its yaw with the trajectory's is not, so it is held).

A measurement is applied at its own capture time: every IMU step keeps the state, covariance and sample it
ended with for `history_s`, so a pose 80 ms old is fused at its instant and the IMU samples since are
propagated again (store and re-propagate, as MSF does).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from hal.frames import orthonormalize, skew, so3_exp, so3_log

P, V, TH, BA, BG, LA, PHI = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15), 15, slice(16, 18)
N_ERR = 18
E_Z = np.array([0.0, 0.0, 1.0])
CHI2_6DOF_999 = 22.46
ITERATIONS = 3
ORTHONORMALIZE_EVERY = 20  # IMU steps: each product of rotations leaves ~1e-16 of round-off, an SVD costs more


@dataclass(frozen=True)
class FusionParams:
    """Continuous-time noise densities, measurement noise and the initial uncertainties."""

    accel_noise: float = 2.0e-3  # m/s^2/sqrt(Hz) (ADIS16448)
    gyro_noise: float = 1.7e-4  # rad/s/sqrt(Hz)
    accel_bias_walk: float = 3.0e-3  # m/s^3/sqrt(Hz)
    gyro_bias_walk: float = 1.9e-5  # rad/s^2/sqrt(Hz)
    scale_walk: float = 1.0e-3  # 1/sqrt(s)
    map_tilt_walk: float = 0.01  # rad/sqrt(s): the map's tilt drift the filter follows (1 deg/m at 1 m/s)
    position_noise: float = 0.003  # source units
    attitude_noise: float = 0.005  # rad
    initial_velocity_std: float = 0.1
    initial_accel_bias_std: float = 0.05
    initial_gyro_bias_std: float = 0.01
    initial_scale_std: float = 0.05  # a metric source (ptam's own scale EKF, motion capture) is off by a few percent
    initial_map_tilt_std: float = 0.03
    gate_chi2: float = CHI2_6DOF_999  # a pose whose innovation is beyond this is not fused
    history_s: float = 0.5  # how old a measurement may be


@dataclass
class FusionState:
    """The nominal state (see the module's docstring) and its error covariance."""

    t_s: float
    p: np.ndarray
    v: np.ndarray
    R_IH: np.ndarray
    b_a: np.ndarray
    b_g: np.ndarray
    scale: float
    R_VI: np.ndarray
    P: np.ndarray = field(repr=False)

    def copy(self) -> "FusionState":
        return FusionState(self.t_s, self.p.copy(), self.v.copy(), self.R_IH.copy(), self.b_a.copy(),
                           self.b_g.copy(), self.scale, self.R_VI.copy(), self.P.copy())


@dataclass(frozen=True)
class Step:
    """One IMU sample as propagated: its time, specific force and rate, and the state it left."""

    t_s: float
    accel_H: np.ndarray
    gyro_H: np.ndarray
    state: FusionState


def _inject(x: FusionState, dx: np.ndarray) -> FusionState:
    """The state moved by an error-state step (the covariance kept)."""
    return FusionState(x.t_s, x.p + dx[P], x.v + dx[V], orthonormalize(so3_exp(dx[TH]) @ x.R_IH), x.b_a + dx[BA],
                       x.b_g + dx[BG], max(x.scale + float(dx[LA]), 1e-3),
                       orthonormalize(x.R_VI @ so3_exp(np.array([dx[16], dx[17], 0.0]))), x.P)


class FusionEkf:
    """IMU-driven error-state EKF over a pose source with unknown scale and map tilt; measurements may be late."""

    def __init__(self, params: FusionParams, g_m_s2: float) -> None:
        self.params = params
        self.g = g_m_s2
        self.state: FusionState | None = None
        self.history: deque[Step] = deque()
        self.rejected = 0
        self.repropagated = 0  # IMU steps propagated again for late measurements
        self._steps = 0
        self._eye, self._eye3, self._diag = np.eye(N_ERR), np.eye(3), np.diag_indices(N_ERR)
        self._q, self._q_dt = np.zeros(N_ERR), -1.0

    @property
    def initialized(self) -> bool:
        return self.state is not None

    def initialize(self, t_s: float, z_p: np.ndarray, z_R: np.ndarray, scale: float = 1.0,
                   R_VI: np.ndarray | None = None, v: np.ndarray | None = None) -> None:
        """Start at a pose source's pose, read with a guessed scale and map rotation, at rest unless v is given.
        The position and attitude so read carry the guesses' uncertainty (p = R_VI^T z_p / scale: a wrong scale or
        tilt moves it), so the first updates do not take the scale or the tilt as known from them."""
        pr = self.params
        R_VI = np.eye(3) if R_VI is None else np.asarray(R_VI, float)
        p = R_VI.T @ np.asarray(z_p, float) / scale
        D = np.diag(np.square([pr.position_noise / scale] * 3 + [pr.initial_velocity_std] * 3
                              + [pr.attitude_noise] * 3 + [pr.initial_accel_bias_std] * 3
                              + [pr.initial_gyro_bias_std] * 3 + [pr.initial_scale_std * scale]
                              + [pr.initial_map_tilt_std] * 2))
        J = np.eye(N_ERR)  # the read position and attitude against the scale and tilt they were read with
        J[P, LA] = -p / scale
        J[P, PHI] = skew(p)[:, :2]
        J[TH, PHI] = -np.eye(3)[:, :2]
        self.state = FusionState(t_s, p, np.zeros(3) if v is None else np.asarray(v, float),
                                 R_VI.T @ np.asarray(z_R, float), np.zeros(3), np.zeros(3), scale, R_VI, J @ D @ J.T)
        self.history.clear()

    # -- propagation --------------------------------------------------------------------------------------
    def propagate(self, t_s: float, accel_H: np.ndarray, gyro_H: np.ndarray) -> None:
        """One IMU sample (the mean over the interval ending at t_s); kept for late measurements."""
        if self.state is None or t_s <= self.state.t_s:
            return
        accel_H, gyro_H = np.asarray(accel_H, float), np.asarray(gyro_H, float)
        self._propagate(self.state, t_s, accel_H, gyro_H)
        self.history.append(Step(t_s, accel_H, gyro_H, self.state.copy()))
        while self.history and self.history[0].t_s < t_s - self.params.history_s:
            self.history.popleft()

    def _propagate(self, x: FusionState, t_s: float, accel_H: np.ndarray, gyro_H: np.ndarray) -> None:
        dt = t_s - x.t_s
        w = gyro_H - x.b_g
        f = accel_H - x.b_a
        R = x.R_IH
        Rf = R @ f
        a = Rf + self.g * E_Z
        x.p = x.p + x.v * dt + 0.5 * a * dt * dt
        x.v = x.v + a * dt
        x.R_IH = R @ so3_exp(w * dt)
        self._steps += 1
        if self._steps % ORTHONORMALIZE_EVERY == 0:
            x.R_IH = orthonormalize(x.R_IH)
        F = self._eye.copy()
        F[P, V] = self._eye3 * dt
        F[V, TH] = -skew(Rf) * dt
        F[V, BA] = -R * dt
        F[TH, BG] = F[V, BA]
        F[P, TH] = 0.5 * dt * F[V, TH]
        F[P, BA] = 0.5 * dt * F[V, BA]
        x.P = F @ x.P @ F.T
        x.P[self._diag] += self._process_noise(dt, x.scale)
        x.t_s = t_s

    def _process_noise(self, dt: float, scale: float) -> np.ndarray:
        """The diagonal of Q for a step of dt (cached: the steps are one IMU period but for late poses)."""
        if dt != self._q_dt:
            pr = self.params
            q = np.zeros(N_ERR)
            q[V] = pr.accel_noise ** 2 * dt
            q[P] = q[V] * dt * dt / 3.0
            q[TH] = pr.gyro_noise ** 2 * dt
            q[BA] = pr.accel_bias_walk ** 2 * dt
            q[BG] = pr.gyro_bias_walk ** 2 * dt
            q[PHI] = pr.map_tilt_walk ** 2 * dt
            self._q, self._q_dt = q, dt
        q = self._q.copy()
        q[LA] = (self.params.scale_walk * scale) ** 2 * dt
        return q

    # -- measurement ---------------------------------------------------------------------------------------
    def update_pose(self, t_s: float, z_p: np.ndarray, z_R: np.ndarray) -> bool:
        """Fuse the source's pose captured at t_s (up to `history_s` old): at its instant, then the IMU samples
        since are propagated again. False when it was gated out, too old or the filter has not started."""
        if self.state is None:
            return False
        if t_s >= self.state.t_s or not self.history:
            return self._update(self.state, np.asarray(z_p, float), np.asarray(z_R, float))
        steps = list(self.history)
        k = next((i for i in range(len(steps) - 1, -1, -1) if steps[i].t_s <= t_s), None)
        if k is None:
            return False  # older than the history
        x = steps[k].state.copy()
        later = steps[k + 1:]
        if later and t_s > x.t_s:  # between two samples: up to t_s on the next one's values
            self._propagate(x, t_s, later[0].accel_H, later[0].gyro_H)
        accepted = self._update(x, np.asarray(z_p, float), np.asarray(z_R, float))
        if not accepted:
            return False
        kept = list(steps[:k + 1])
        for step in later:
            self._propagate(x, step.t_s, step.accel_H, step.gyro_H)
            kept.append(Step(step.t_s, step.accel_H, step.gyro_H, x.copy()))
        self.repropagated += len(later)
        self.history = deque(kept)
        self.state = x
        return True

    def _update(self, x: FusionState, z_p: np.ndarray, z_R: np.ndarray) -> bool:
        """Iterated EKF update (Gauss-Newton on the error state, `ITERATIONS` linearisations): the position is the
        product of the scale and the map's rotation with the body position, and one linearisation at a scale a
        few percent off took too much of the error into the wrong states (NEES 3x its dimension)."""
        pr = self.params
        Rn = np.diag([pr.position_noise ** 2] * 3 + [pr.attitude_noise ** 2] * 3)
        dx = np.zeros(N_ERR)
        for i in range(ITERATIONS):
            xi = _inject(x, dx) if i else x
            H, y = self._linearise(xi, z_p, z_R)
            S = H @ x.P @ H.T + Rn
            if i == 0 and float(y @ np.linalg.solve(S, y)) > pr.gate_chi2:
                self.rejected += 1
                return False
            K = np.linalg.solve(S, H @ x.P).T
            dx = K @ (y + H @ dx)
        I_KH = np.eye(N_ERR) - K @ H
        P_new = I_KH @ x.P @ I_KH.T + K @ Rn @ K.T
        updated = _inject(x, dx)
        x.p, x.v, x.R_IH, x.b_a, x.b_g = updated.p, updated.v, updated.R_IH, updated.b_a, updated.b_g
        x.scale, x.R_VI, x.P = updated.scale, updated.R_VI, P_new
        return True

    @staticmethod
    def _linearise(x: FusionState, z_p: np.ndarray, z_R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The measurement Jacobian (6 x 18) and the residual at a state."""
        lam, R_VI = x.scale, x.R_VI
        H = np.zeros((6, N_ERR))
        H[0:3, P] = lam * R_VI
        H[0:3, LA] = R_VI @ x.p
        H[0:3, PHI] = (-lam * R_VI @ skew(x.p))[:, :2]
        H[3:6, TH] = R_VI
        H[3:6, PHI] = R_VI[:, :2]
        return H, np.concatenate((z_p - lam * R_VI @ x.p, so3_log(z_R @ (R_VI @ x.R_IH).T)))

    # -- what it says -------------------------------------------------------------------------------------
    def error_of(self, p: np.ndarray, v: np.ndarray, R_IH: np.ndarray, b_a: np.ndarray, b_g: np.ndarray,
                 scale: float, R_VI: np.ndarray) -> np.ndarray:
        """The error state (18) that takes this filter's estimate to the given true state (for NEES)."""
        x = self.state
        e = np.zeros(N_ERR)
        e[P], e[V] = p - x.p, v - x.v
        e[TH] = so3_log(R_IH @ x.R_IH.T)
        e[BA], e[BG] = b_a - x.b_a, b_g - x.b_g
        e[LA] = scale - x.scale
        e[PHI] = so3_log(x.R_VI.T @ R_VI)[:2]
        return e
