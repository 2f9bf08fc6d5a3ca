"""The map's scale measured from a deliberate vertical excitation (the executive bobs the hover setpoint).

In a still hover the scale is unobservable: the scale EKF keeps what the bootstrap gave it, 2-4 % off after a
low bootstrap (campaign cases 1102, 1140, 1239, 1275: GOOD poses 10-13 cm off), and creeps. A vertical
sinusoid of about 1 m/s^2 makes it observable in seconds: the IMU's double integral of the vertical
acceleration and the visual height (map units) over the same window differ by the scale. Each is fitted by
the bob's sinusoid plus a quadratic (the unknown start height and velocity and a constant accelerometer bias
are exactly that), and the scale is the ratio of the two sinusoids: the random walk of the integrated
accelerometer noise lies mostly below the bob's frequency and stays out of it.

A bias that steps inside a window is not quadratic. A large step leaves a residual; a small one does not, but
it moves that window's sinusoid by a few percent. So the last two windows are fitted apart and the scale is
taken only when they agree: a step inside either makes them disagree, a step between them is a constant in
each. An EKF left free over the excitation instead put such a step into the scale (case 1152: a 0.115 m/s^2
step, GOOD poses 0.19 m off).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from estimators.ptam.imu import MAX_IMU_GAP_S


@dataclass(frozen=True)
class ScaleFitParams:
    """The excitation asked for and when its fitted scale is trusted."""

    amplitude_m: float = 0.1  # of the setpoint's bob
    frequency_hz: float = 0.5  # about 1 m/s^2 of vertical acceleration at 0.1 m
    window_s: float = 4.0  # each of the two windows fitted apart (two bob cycles)
    min_excitation_m: float = 0.04  # amplitude of the inertial sinusoid: less is a hover, not an excitation
    max_residual_ratio: float = 0.05  # RMS of what sinusoid and quadratic leave, over the amplitude
    max_phase_deg: float = 3.0  # between the inertial and the visual sinusoid
    max_disagreement: float = 0.015  # between the two windows' scales (synthetic: worst accepted error 1.2 %)
    measured_scale_std: float = 0.005  # the EKF's scale std once seated on an accepted fit
    fit_every_s: float = 0.5
    min_visual_rate_hz: float = 10.0  # a window with fewer visual positions per second (tracking lost) is not fitted


@dataclass(frozen=True)
class ScaleFit:
    """A fitted scale (metres per map unit) and whether it may be used."""

    scale: float
    excitation_m: float  # amplitude of the inertial vertical sinusoid
    residual_m: float  # RMS of what sinusoid and quadratic leave in the inertial height, metres
    accepted: bool
    reason: str  # why not, "" when accepted


def _sinusoid(t_s: np.ndarray, values: np.ndarray, omega: float) -> tuple[complex, np.ndarray]:
    """Least squares of sin, cos and a quadratic in time: the sinusoid as a complex amplitude, and the residual."""
    centred = t_s - t_s.mean()
    X = np.column_stack((np.sin(omega * t_s), np.cos(omega * t_s), np.ones_like(t_s), centred, centred ** 2))
    beta, *_ = np.linalg.lstsq(X, values, rcond=None)
    return complex(beta[0], beta[1]), values - X @ beta


def inertial_height(t_imu_s: np.ndarray, a_down_m_s2: np.ndarray) -> np.ndarray:
    """The double integral (trapezoidal) of the vertical acceleration in I (z down, gravity removed), from 0."""
    dt = np.diff(t_imu_s)
    v = np.concatenate(([0.0], np.cumsum(0.5 * (a_down_m_s2[1:] + a_down_m_s2[:-1]) * dt)))
    return np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)))


def fit_scale(t_imu_s: np.ndarray, a_down_m_s2: np.ndarray, t_visual_s: np.ndarray, z_visual_map: np.ndarray,
              params: ScaleFitParams = ScaleFitParams()) -> ScaleFit:
    """The scale that maps the visual vertical positions (map units, I axes) onto the inertial ones over the
    span both cover, for a bob at `params.frequency_hz`, with the residual and phase checks."""
    t_imu_s, a = np.asarray(t_imu_s, float), np.asarray(a_down_m_s2, float)
    t_vis, z = np.asarray(t_visual_s, float), np.asarray(z_visual_map, float)
    if len(t_imu_s) < 2:
        return ScaleFit(math.nan, 0.0, 0.0, False, "no inertial data")
    inside = (t_vis >= t_imu_s[0]) & (t_vis <= t_imu_s[-1])
    t_vis, z = t_vis[inside], z[inside]
    span = float(t_vis[-1] - t_vis[0]) if len(t_vis) else 0.0
    if span * params.frequency_hz < 1.5 or len(t_vis) < params.min_visual_rate_hz * span:
        return ScaleFit(math.nan, 0.0, 0.0, False, "too few visual positions in the window")
    omega = 2.0 * math.pi * params.frequency_hz
    A_h, residual = _sinusoid(t_vis, np.interp(t_vis, t_imu_s, inertial_height(t_imu_s, a)), omega)
    A_z, _ = _sinusoid(t_vis, z, omega)
    excitation = abs(A_h)
    if excitation < params.min_excitation_m or abs(A_z) == 0.0:
        return ScaleFit(math.nan, excitation, 0.0, False, f"excitation {excitation:.3f} m is too small")
    scale = abs(A_h) / abs(A_z)
    rms = float(np.sqrt(np.mean(residual ** 2)))
    phase = abs(math.degrees(np.angle(A_h / A_z)))
    if rms > params.max_residual_ratio * excitation or phase > params.max_phase_deg:
        return ScaleFit(scale, excitation, rms, False, f"residual {rms:.4f} m of {excitation:.3f} m, phase "
                                                       f"{phase:.1f} deg: not a scale (a bias step?)")
    return ScaleFit(scale, excitation, rms, True, "")


def fit_two_windows(t_imu_s: np.ndarray, a_down_m_s2: np.ndarray, t_visual_s: np.ndarray,
                    z_visual_map: np.ndarray, t_end_s: float, params: ScaleFitParams = ScaleFitParams()) -> ScaleFit:
    """The scale from the two windows ending at t_end_s, each fitted apart: their mean when both are
    accepted and agree within `max_disagreement`, else refused with the reason."""
    t_imu, a = np.asarray(t_imu_s, float), np.asarray(a_down_m_s2, float)
    t_vis, z = np.asarray(t_visual_s, float), np.asarray(z_visual_map, float)
    fits = []
    for start in (t_end_s - 2.0 * params.window_s, t_end_s - params.window_s):
        imu = (t_imu >= start) & (t_imu <= start + params.window_s)
        vis = (t_vis >= start) & (t_vis <= start + params.window_s)
        fit = fit_scale(t_imu[imu], a[imu], t_vis[vis], z[vis], params)
        if not fit.accepted:
            return fit
        fits.append(fit)
    first, second = fits
    scale = 0.5 * (first.scale + second.scale)
    residual = max(first.residual_m, second.residual_m)
    excitation = min(first.excitation_m, second.excitation_m)
    if abs(first.scale / second.scale - 1.0) > params.max_disagreement:
        return ScaleFit(scale, excitation, residual, False, f"the two windows disagree ({first.scale:.4f}, "
                                                           f"{second.scale:.4f}): a bias step?")
    return ScaleFit(scale, excitation, residual, True, "")


class ExcitationRecorder:
    """The vertical inertial acceleration and visual height over the last two windows; fits them now and then.

    Any break in either signal (a relocalisation, a realign, an IMU gap, a new map) clears it: the windows
    must hold one continuous motion."""

    def __init__(self, params: ScaleFitParams) -> None:
        self.params = params
        self.imu: deque[tuple[float, float]] = deque()
        self.visual: deque[tuple[float, float]] = deque()
        self.next_fit_s = -math.inf
        self.last: ScaleFit | None = None

    def clear(self) -> None:
        self.imu.clear()
        self.visual.clear()
        self.next_fit_s = -math.inf

    def add_imu(self, t_s: float, a_down_m_s2: float) -> None:
        if self.imu and t_s - self.imu[-1][0] > MAX_IMU_GAP_S:  # samples lost: the integral breaks
            self.clear()
        self.imu.append((t_s, a_down_m_s2))
        self._trim(self.imu, t_s)

    def add_visual(self, t_s: float, z_map: float) -> None:
        self.visual.append((t_s, z_map))
        self._trim(self.visual, t_s)

    def _trim(self, samples: deque[tuple[float, float]], t_s: float) -> None:
        horizon = t_s - 2.0 * self.params.window_s - 0.5
        while samples and samples[0][0] < horizon:
            samples.popleft()

    def fit(self, t_s: float) -> ScaleFit | None:
        """A fit over the two windows ending at t_s, when both are covered and one is due (else None)."""
        if t_s < self.next_fit_s or not self.imu or not self.visual:
            return None
        start = t_s - 2.0 * self.params.window_s
        if self.imu[0][0] > start or self.visual[0][0] > start + 0.1:
            return None
        self.next_fit_s = t_s + self.params.fit_every_s
        imu, visual = np.array(self.imu), np.array(self.visual)
        self.last = fit_two_windows(imu[:, 0], imu[:, 1], visual[:, 0], visual[:, 1], t_s, self.params)
        return self.last
