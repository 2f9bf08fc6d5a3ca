"""Simulated IMU, onboard attitude estimate, barometer and wind: seeded noise, biases, drift, gusts.

Noise is pre-drawn in blocks from one numpy Generator per source, so every source is
deterministic for a seed and independent of how often the others are sampled.
"""

from __future__ import annotations

import math

import numpy as np

from hal.frames import wrap_angle
from hal.simparams import BaroParams, ImuParams, WindParams
from hal.types import AttitudeEstimate, BaroSample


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
        return self.wind()

    def wind(self) -> tuple[float, float, float]:
        """The total wind now (mean plus gust), without advancing."""
        m, g = self.params.mean_m_s, self.gust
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


class RotorVibration:
    """The rotors' vibration as the IMU samples it: a tone at the rotor rate and its blade-pass harmonic per axis,
    in amplitude and rate growing with thrust (rate ~ sqrt(thrust)). The sensor reports the mean over its sample
    period (a MEMS IMU's decimation filter, or delta-velocity integration), which is what keeps the blade-pass
    tone near the sample rate from aliasing to a bias: each tone is averaged exactly (sinc(f dt)). Phases are fixed
    so no random stream moves."""

    HARMONIC = 0.5  # the blade-pass tone's amplitude against the rotor tone's
    PHASES = ((0.0, 1.3), (2.1, 0.4), (4.2, 2.9))  # per axis: rotor tone, harmonic

    def __init__(self, params: ImuParams) -> None:
        scale = 1.0 / math.sqrt(0.5 * (1.0 + self.HARMONIC ** 2))  # amplitude of the rotor tone for unit RMS
        self._accel = (params.vibration_m_s2 or 0.0) * scale
        self._gyro = (params.vibration_rad_s or 0.0) * scale
        self._rotor_hz = params.rotor_hz
        self._dt = 1.0 / params.rate_hz
        self._phase = 0.0

    def sample(self, thrust_ratio: float) -> tuple[list[float], list[float]]:
        """(accel, gyro) vibration of one sample at thrust_ratio = thrust / hover thrust (0: motors off)."""
        if thrust_ratio <= 0.0 or (self._accel == 0.0 and self._gyro == 0.0):
            return [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        turn = math.pi * self._rotor_hz * math.sqrt(thrust_ratio) * self._dt  # half the rotor's turn in a sample
        self._phase += 2.0 * turn
        g1, g2 = _sinc(turn), self.HARMONIC * _sinc(2.0 * turn)
        p1, p2 = self._phase - turn, 2.0 * (self._phase - turn)  # the tones' phases mid-sample
        tones = [g1 * math.sin(p1 + a) + g2 * math.sin(p2 + b) for a, b in self.PHASES]
        return [self._accel * thrust_ratio * v for v in tones], [self._gyro * thrust_ratio * v for v in tones]


def _sinc(x: float) -> float:
    """sin(x) / x: the mean of a sinusoid over an interval in which its phase advances by 2x."""
    return math.sin(x) / x if abs(x) > 1e-9 else 1.0


class ImuModel:
    """Specific force and rates in H with white noise, random-walk biases and rotor vibration."""

    def __init__(self, params: ImuParams, rng: np.random.Generator) -> None:
        self.params = params
        dt = 1.0 / params.rate_hz
        self._sa = (params.accel_noise_density or 0.0) / math.sqrt(dt)
        self._sg = (params.gyro_noise_density or 0.0) / math.sqrt(dt)
        self._wa = (params.accel_bias_walk or 0.0) * math.sqrt(dt)
        self._wg = (params.gyro_bias_walk or 0.0) * math.sqrt(dt)
        self._noise = NormalStream(rng, 12)
        self.vibration = RotorVibration(params)
        self.accel_bias = [0.0, 0.0, 0.0]
        self.gyro_bias = [0.0, 0.0, 0.0]

    def sample(self, f_H: tuple[float, float, float], w_H: tuple[float, float, float],
               extra_accel: tuple[float, float, float], extra_gyro: tuple[float, float, float],
               thrust_ratio: float = 0.0) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """One measurement from the true specific force and rates (plus injected bias steps and vibration)."""
        n = self._noise.draw()
        ba, bg = self.accel_bias, self.gyro_bias
        va, vg = self.vibration.sample(thrust_ratio)
        for i in range(3):
            ba[i] += self._wa * n[6 + i]
            bg[i] += self._wg * n[9 + i]
        accel = tuple(f_H[i] + ba[i] + extra_accel[i] + va[i] + self._sa * n[i] for i in range(3))
        gyro = tuple(w_H[i] + bg[i] + extra_gyro[i] + vg[i] + self._sg * n[3 + i] for i in range(3))
        return accel, gyro


class OnboardAttitude:
    """The vehicle's own attitude estimate: white noise on the angles and a drifting yaw. The onboard
    filter believes the trimmed attitude is level, so it reports truth minus the trim error."""

    def __init__(self, params: ImuParams, trim_rad: tuple[float, float], rng: np.random.Generator) -> None:
        self.params = params
        self._trim = trim_rad
        self._noise = NormalStream(rng, 3)

    def estimate(self, t_s: float, s: list[float]) -> AttitudeEstimate:
        """The estimate at t of the vehicle state s (roll s[6], pitch s[8], yaw s[10])."""
        p, trim = self.params, self._trim
        n = self._noise.draw()
        return AttitudeEstimate(
            t_s=t_s, roll_rad=s[6] - trim[0] + p.attitude_noise_rad * n[0],
            pitch_rad=s[8] - trim[1] + p.attitude_noise_rad * n[1],
            yaw_rad=wrap_angle(s[10] + p.yaw_drift_rad_s * t_s + p.attitude_noise_rad * n[2]))


class Barometer:
    """Pressure altitude: the true height plus a drifting reference and white noise (seeded)."""

    def __init__(self, params: BaroParams, rng: np.random.Generator) -> None:
        self.params = params
        self._noise = NormalStream(rng, 2)
        self._drift_m = 0.0
        self._step = params.drift_m_sqrt_s * math.sqrt(1.0 / params.rate_hz)

    def sample(self, t_s: float, height_m: float) -> BaroSample:
        n = self._noise.draw()
        self._drift_m += self._step * n[0]
        p = self.params
        return BaroSample(t_s, p.reference_altitude_m + height_m + self._drift_m + p.noise_m * n[1])


class SampleSchedule:
    """When each sensor samples: at the first physics step at or after its nominal sample time."""

    def __init__(self, physics_rate_hz: float, rates_hz: tuple[float, ...]) -> None:
        self._counts = [1] * len(rates_hz)  # the next sample's number, per sensor
        self._steps_per_sample = [physics_rate_hz / rate for rate in rates_hz]
        self._due = [round(n * steps) for n, steps in zip(self._counts, self._steps_per_sample)]
        self._next_due = min(self._due)

    def due(self, k: int) -> list[int]:
        """The sensors (indices into the rates) that sample at physics step k."""
        if k < self._next_due:
            return []
        sensors = []
        for i, due in enumerate(self._due):
            if k >= due:
                self._counts[i] += 1
                self._due[i] = round(self._counts[i] * self._steps_per_sample[i])
                sensors.append(i)
        self._next_due = min(self._due)
        return sensors
