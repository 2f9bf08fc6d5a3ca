"""Figures of a designed axis with python-control: margins, poles, step and disturbance responses, noise gain.

The loop is broken at the plant input; frequencies run on a dense log grid up to just below Nyquist.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import control as ct
import numpy as np

if TYPE_CHECKING:
    from executive.control.design import AxisPlant

STEP_HORIZON_S = 30.0
STEP_SIZE_M = 1.0
SETTLING_BAND = 0.05
FREQUENCY_POINTS = 4000
LOWEST_FREQUENCY_RAD_S = 1e-3



def _finite(value: float) -> float | None:
    """JSON has no inf/nan: map them to None."""
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class Pole:
    """One closed-loop pole: z, its s-plane equivalent ln(z)/dt as natural frequency and damping, its origin."""

    z: complex
    wn_rad_s: float  # inf for a pole at z = 0
    damping: float
    source: str  # "regulator", "observer" or "reference"
    delay: bool  # one of the delay-induced poles (the fastest N of each delayed subsystem)

    def to_dict(self) -> dict:
        return {"z_re": self.z.real, "z_im": self.z.imag, "wn_rad_s": _finite(self.wn_rad_s),
                "damping": _finite(self.damping), "source": self.source, "delay": self.delay}


@dataclass(frozen=True)
class AxisFigures:
    """Robustness and step figures of one axis, loop broken at the plant input."""

    phase_margin_deg: float
    gain_crossover_rad_s: float
    gain_margin_db: float  # the phase-crossover margin closest to 0 dB (as MATLAB's and python-control's margin)
    phase_crossover_rad_s: float
    gain_margin_upper_db: float  # smallest gain increase that destabilises (inf if none)
    gain_margin_lower_db: float  # largest gain decrease that destabilises, negative dB (-inf if none)
    modulus_margin: float  # min |1 + L|, the distance of the Nyquist curve to -1
    modulus_margin_rad_s: float
    disk_margin: float  # balanced (skew 0) disk margin alpha
    disk_gain_margin_db: float
    disk_phase_margin_deg: float
    poles: tuple[Pole, ...]
    t90_s: float  # first time y reaches 90 % of a 1 m step, interpolated between samples
    overshoot_pct: float
    settling_5pct_s: float
    peak_command_n: float  # max |u| during the 1 m step
    steady_state_gain: float
    disturbance_peak_m_per_n: float  # largest position deviation after a 1 N force step at the plant input
    noise_gain_n_per_m: float  # max over frequency of |K_y S|: closed-loop gain from pose noise to force command
    noise_gain_rad_s: float

    @property
    def non_delay_poles(self) -> tuple[Pole, ...]:
        return tuple(p for p in self.poles if not p.delay)

    def to_dict(self) -> dict:
        out = {k: _finite(getattr(self, k)) for k in (
            "phase_margin_deg", "gain_crossover_rad_s", "gain_margin_db", "phase_crossover_rad_s",
            "gain_margin_upper_db", "gain_margin_lower_db", "modulus_margin", "modulus_margin_rad_s",
            "disk_margin", "disk_gain_margin_db", "disk_phase_margin_deg", "t90_s", "overshoot_pct",
            "settling_5pct_s", "peak_command_n", "steady_state_gain", "disturbance_peak_m_per_n",
            "noise_gain_n_per_m", "noise_gain_rad_s")}
        out["poles"] = [p.to_dict() for p in self.poles]
        return out


def frequency_grid(dt_s: float, points: int = FREQUENCY_POINTS) -> np.ndarray:
    """Log-spaced frequencies from 1e-3 rad/s up to just below the Nyquist frequency pi/dt."""
    return np.logspace(math.log10(LOWEST_FREQUENCY_RAD_S), math.log10(0.9999 * math.pi / dt_s), points)


def label_poles(poles: np.ndarray, source: str, n_delay: int, dt: float) -> list[Pole]:
    """Pole records; the n_delay poles closest to z = 0 of a delayed subsystem are the delay poles."""
    order = np.argsort(np.abs(poles))
    delay_idx = set(order[:n_delay].tolist())
    out = []
    for i, z in enumerate(poles):
        z = complex(z)
        if abs(z) < 1e-12:
            wn, zeta = math.inf, 1.0
        else:
            s = np.log(z) / dt
            wn = abs(s)
            zeta = -s.real / wn
        out.append(Pole(z=z, wn_rad_s=float(wn), damping=float(zeta), source=source, delay=i in delay_idx))
    return out


def step_figures(closed_loop: ct.StateSpace, dt_s: float) -> dict:
    """T90 (interpolated), overshoot, 5 % settling time and peak command for a 1 m reference step, and the
    peak position deviation for a 1 N force step disturbance at the plant input."""
    t = np.arange(0.0, STEP_HORIZON_S + 0.5 * dt_s, dt_s)
    ones = np.ones_like(t)
    resp = ct.forced_response(closed_loop, t, np.vstack([STEP_SIZE_M * ones, 0.0 * ones]))
    y = np.asarray(resp.outputs[0]) / STEP_SIZE_M
    u = np.asarray(resp.outputs[1])
    final = float(np.real(np.asarray(ct.dcgain(closed_loop[0, 0])).item()))
    info = ct.step_info(y, t, final_output=final, SettlingTimeThreshold=SETTLING_BAND, RiseTimeLimits=(0.0, 0.9))
    dist = ct.forced_response(closed_loop, t, np.vstack([0.0 * ones, ones]))
    return {"t90_s": t90(t, y, final), "overshoot_pct": info["Overshoot"], "settling_5pct_s": info["SettlingTime"],
            "peak_command_n": float(np.max(np.abs(u))), "steady_state_gain": final,
            "disturbance_peak_m_per_n": float(np.max(np.abs(np.asarray(dist.outputs[0])))), "t": t, "y": y, "u": u}


def t90(t: np.ndarray, y: np.ndarray, final: float = 1.0) -> float:
    """First time y reaches 90 % of final, linearly interpolated between samples (inf if never)."""
    above = np.nonzero(y >= 0.9 * final)[0]
    if above.size == 0:
        return math.inf
    k = int(above[0])
    if k == 0:
        return float(t[0])
    frac = (0.9 * final - y[k - 1]) / (y[k] - y[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def loop_margins(loop: ct.StateSpace, dt_s: float, points: int = FREQUENCY_POINTS, disk: bool = True) -> dict:
    """Phase, gain (upper and lower), modulus and disk margins of the loop, via python-control on a dense grid.

    disk=False skips the disk margin (reported as nan), for fast evaluation inside the offline search.
    """
    omega = frequency_grid(dt_s, points)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, sm, wpc, wgc, wms = ct.stability_margins(ct.frd(loop, omega, smooth=True), returnall=True)
        dm, dgm, dpm = ct.disk_margins(loop, omega) if disk else (math.nan, math.nan, math.nan)
    gm, pm, sm = np.atleast_1d(gm), np.atleast_1d(pm), np.atleast_1d(sm)
    wpc, wgc, wms = np.atleast_1d(wpc), np.atleast_1d(wgc), np.atleast_1d(wms)
    gm_db = 20.0 * np.log10(gm) if gm.size else np.array([])
    upper = gm_db[gm_db > 0]
    lower = gm_db[gm_db < 0]
    if gm_db.size:
        i = int(np.argmin(np.abs(gm_db)))
        gm_min, w_gm = float(gm_db[i]), float(wpc[i])
    else:
        gm_min, w_gm = math.inf, math.nan
    if pm.size:
        j = int(np.argmin(np.abs(pm)))
        pm_min, w_pm = float(pm[j]), float(wgc[j])
    else:
        pm_min, w_pm = math.inf, math.nan
    if sm.size:
        k = int(np.argmin(sm))
        sm_min, w_sm = float(sm[k]), float(wms[k])
    else:
        sm_min, w_sm = math.nan, math.nan
    return {"phase_margin_deg": pm_min, "gain_crossover_rad_s": w_pm, "gain_margin_db": gm_min,
            "phase_crossover_rad_s": w_gm,
            "gain_margin_upper_db": float(upper.min()) if upper.size else math.inf,
            "gain_margin_lower_db": float(lower.max()) if lower.size else -math.inf,
            "modulus_margin": sm_min, "modulus_margin_rad_s": w_sm,
            "disk_margin": float(dm), "disk_gain_margin_db": float(dgm), "disk_phase_margin_deg": float(dpm)}


def noise_gain(plant: AxisPlant, A_c: np.ndarray, B_c: np.ndarray, C_c: np.ndarray, D_c: np.ndarray,
               points: int = FREQUENCY_POINTS) -> tuple[float, float]:
    """Peak over the grid of |K_y S| = |K_y / (1 + L)| (N of force per m of pose noise) and where it occurs."""
    K_y = ct.ss(A_c, B_c[:, :1], C_c, D_c[:, :1], plant.dt_s)
    omega = frequency_grid(plant.dt_s, points)
    k = ct.frequency_response(K_y, omega)
    p = ct.frequency_response(plant.ss(), omega)
    k_jw = np.asarray(k.magnitude).ravel() * np.exp(1j * np.asarray(k.phase).ravel())
    p_jw = np.asarray(p.magnitude).ravel() * np.exp(1j * np.asarray(p.phase).ravel())
    mag = np.abs(k_jw / (1.0 - k_jw * p_jw))
    i = int(np.argmax(mag))
    return float(mag[i]), float(omega[i])
