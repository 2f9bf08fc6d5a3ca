"""Simulated IMU, onboard attitude estimate and wind: seeded noise, biases, gusts.

Noise is pre-drawn in blocks from one numpy Generator per source, so every source is
deterministic for a seed and independent of how often the others are sampled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.ranges import above, check_ranges, closed


@dataclass(frozen=True)
class ImuParams:
    """MEMS IMU at 200 Hz: white noise densities and bias random walks (continuous-time)."""

    rate_hz: float = 200.0
    accel_noise_density: float = 0.003  # m/s^2/sqrt(Hz)
    gyro_noise_density: float = 0.0003  # rad/s/sqrt(Hz)
    accel_bias_walk: float = 1e-4  # m/s^3/sqrt(Hz)
    gyro_bias_walk: float = 2e-5  # rad/s^2/sqrt(Hz)
    attitude_rate_hz: float = 100.0  # onboard attitude estimate output rate
    attitude_noise_rad: float = 0.003
    yaw_drift_rad_s: float = 0.0005  # the onboard yaw estimate integrates gyro drift

    def validate(self) -> None:
        check_ranges(self, IMU_RANGES)


IMU_RANGES = {
    "rate_hz": above(0.0, 2000.0),
    "accel_noise_density": closed(0.0, 1.0),
    "gyro_noise_density": closed(0.0, 1.0),
    "accel_bias_walk": closed(0.0, 1.0),
    "gyro_bias_walk": closed(0.0, 1.0),
    "attitude_rate_hz": above(0.0, 1000.0),
    "attitude_noise_rad": closed(0.0, 0.5),
    "yaw_drift_rad_s": closed(0.0, 0.1),
}


@dataclass(frozen=True)
class WindParams:
    """Constant wind plus first-order Gauss-Markov gusts per axis."""

    mean_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.3
    gust_tau_s: float = 1.5

    def validate(self) -> None:
        check_ranges(self, WIND_RANGES)


WIND_RANGES = {"mean_m_s": closed(-20.0, 20.0), "gust_std_m_s": closed(0.0, 10.0), "gust_tau_s": above(0.0, 600.0)}


class NormalStream:
    """Standard normal draws in blocks from a seeded Generator."""

    def __init__(self, rng: np.random.Generator, width: int, block: int = 4096) -> None:
        self._rng = rng
        self._width = width
        self._block = block
        self._buf = rng.standard_normal((block, width)).tolist()
        self._i = 0

    def draw(self) -> list[float]:
        if self._i == self._block:
            self._buf = self._rng.standard_normal((self._block, self._width)).tolist()
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return row


class Gusts:
    """Gauss-Markov gust velocity, exact discretisation: w' = a w + s sqrt(1 - a^2) n."""

    def __init__(self, params: WindParams, dt_s: float, rng: np.random.Generator) -> None:
        self.params = params
        self._a = math.exp(-dt_s / params.gust_tau_s)
        self._b = math.sqrt(1.0 - self._a * self._a)
        self._noise = NormalStream(rng, 3)
        self.gust = [0.0, 0.0, 0.0]

    def step(self, std_m_s: float) -> tuple[float, float, float]:
        """Advance one physics step; returns the total wind (mean plus gust)."""
        n = self._noise.draw()
        a, b = self._a, self._b * std_m_s
        g = self.gust
        g[0] = a * g[0] + b * n[0]
        g[1] = a * g[1] + b * n[1]
        g[2] = a * g[2] + 0.3 * b * n[2]  # vertical gusts are weaker near the ground
        m = self.params.mean_m_s
        return (m[0] + g[0], m[1] + g[1], m[2] + g[2])


def body_rates(roll: float, pitch: float, roll_dot: float, pitch_dot: float, yaw_dot: float) -> tuple[float, float, float]:
    """Body rates (p, q, r) from ZYX Euler angle rates."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    return (roll_dot - yaw_dot * sp,
            pitch_dot * cr + yaw_dot * cp * sr,
            -pitch_dot * sr + yaw_dot * cp * cr)


def specific_force_H(roll: float, pitch: float, yaw: float, f_I: tuple[float, float, float]
                     ) -> tuple[float, float, float]:
    """R_IH^T f_I in scalar arithmetic (the IMU runs at 200 Hz: numpy overhead would dominate)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    x, y, z = f_I
    return (cy * cp * x + sy * cp * y - sp * z,
            (cy * sp * sr - sy * cr) * x + (sy * sp * sr + cy * cr) * y + cp * sr * z,
            (cy * sp * cr + sy * sr) * x + (sy * sp * cr - cy * sr) * y + cp * cr * z)


def R_IH(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation from the body frame H to the inertial frame I: Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


class ImuModel:
    """Specific force and rates in H with white noise and random-walk biases."""

    def __init__(self, params: ImuParams, rng: np.random.Generator) -> None:
        self.params = params
        dt = 1.0 / params.rate_hz
        self._sa = params.accel_noise_density / math.sqrt(dt)
        self._sg = params.gyro_noise_density / math.sqrt(dt)
        self._wa = params.accel_bias_walk * math.sqrt(dt)
        self._wg = params.gyro_bias_walk * math.sqrt(dt)
        self._noise = NormalStream(rng, 12)
        self.accel_bias = [0.0, 0.0, 0.0]
        self.gyro_bias = [0.0, 0.0, 0.0]

    def sample(self, f_H: tuple[float, float, float], w_H: tuple[float, float, float],
               extra_accel: tuple[float, float, float], extra_gyro: tuple[float, float, float]
               ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """One measurement from the true specific force and rates (plus injected bias steps)."""
        n = self._noise.draw()
        ba, bg = self.accel_bias, self.gyro_bias
        for i in range(3):
            ba[i] += self._wa * n[6 + i]
            bg[i] += self._wg * n[9 + i]
        accel = tuple(f_H[i] + ba[i] + extra_accel[i] + self._sa * n[i] for i in range(3))
        gyro = tuple(w_H[i] + bg[i] + extra_gyro[i] + self._sg * n[3 + i] for i in range(3))
        return accel, gyro
