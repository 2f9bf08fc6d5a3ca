"""The normalised hover thrust the MAVLink backend maps newtons through: the vehicle's own parameter as the
prior, corrected online from the accelerometer, within a bound of the prior.

The autopilot's thrust is normalised (0..1); the executive commands newtons. The backend sends
u = ratio * T / (m g), so `ratio` is the normalised thrust at hover. Its prior is the vehicle's
MPC_THR_HOVER / MOT_THST_HOVER (or the mission's value, or m g / max_thrust_n). In flight the
accelerometer measures the thrust per mass along -z_H (f_z = -T_true / m, drag aside), so a vehicle
that needs `ratio_true` at hover produces |f_z| = g u / ratio_true, and every airborne sample gives
ratio_true = ratio * T_cmd / (m |f_z|). The estimate low-passes that with time constant `tau_s` and
never leaves prior * (1 +- bound): a wrong parameter is corrected, a wild sample cannot fly the
vehicle away. It is the same quantity the executive averages for Eq. (7), seen from the motors' side.
"""

from __future__ import annotations

import logging

log = logging.getLogger("hal.mavlink")

LIFTOFF_EXCESS = 0.04  # |f_z| above g by this fraction: the vehicle accelerates up, so it is airborne
SATURATION = 0.995  # normalised thrust at or above this is clipped: the sample says nothing


class HoverThrustEstimate:
    """ratio: the normalised hover thrust in use; `update()` feeds one IMU sample with the command then."""

    def __init__(self, prior: float, bound: float, tau_s: float, mass_kg: float, g_m_s2: float) -> None:
        self.prior = prior
        self.ratio = prior
        self.bound = bound
        self.tau_s = tau_s
        self.mass_kg = mass_kg
        self.g_m_s2 = g_m_s2
        self.airborne = False
        self.samples = 0
        self._last_t: float | None = None
        self._at_bound_logged = False

    @property
    def limits(self) -> tuple[float, float]:
        return self.prior * (1.0 - self.bound), self.prior * (1.0 + self.bound)

    def reset_flight(self) -> None:
        """Armed or disarmed: on the ground until a liftoff shows in the accelerometer."""
        self.airborne = False
        self._last_t = None

    def update(self, t_s: float, thrust_cmd_n: float, normalised: float, f_z_m_s2: float) -> None:
        """One accelerometer sample (f_z in H, m/s^2) while the command `thrust_cmd_n` (sent as `normalised`) holds."""
        if self.bound <= 0.0:
            return
        force = -f_z_m_s2
        if not self.airborne:
            self.airborne = force > self.g_m_s2 * (1.0 + LIFTOFF_EXCESS)
        dt = 0.0 if self._last_t is None else max(0.0, t_s - self._last_t)
        self._last_t = t_s
        if not self.airborne or force <= 0.2 * self.g_m_s2 or not 0.0 < normalised < SATURATION or dt <= 0.0:
            return
        observed = self.ratio * thrust_cmd_n / (self.mass_kg * force)
        lo, hi = self.limits
        self.ratio = min(hi, max(lo, self.ratio + min(1.0, dt / self.tau_s) * (observed - self.ratio)))
        self.samples += 1
        if self.ratio in (lo, hi) and not self._at_bound_logged:
            log.warning("t=%.2f MAVLink hover thrust estimate at its bound %.3f (prior %.3f +- %.0f %%): the "
                        "vehicle's hover parameter may be wrong", t_s, self.ratio, self.prior, 100.0 * self.bound)
            self._at_bound_logged = True
