"""Controller plugin "lqg": three LQG/LTR axes, the Eq. (4)-(6) input transform and the paper's yaw law."""

from __future__ import annotations

import math

import numpy as np

from executive.control.errors import ControlDesignError
from executive.input_transform import forces_to_attitude, limit_forces, yaw_rate_command
from executive.control.runtime import AxisController
from executive.controller import PositionController
from hal.frames import wrap_angle
from hal.types import AttitudeCommand
from hal.vehicle import VehicleParams


class LqgController(PositionController):
    """Position controller of paper Section 6; step() is numpy-only, the design happens once at construction."""

    description = "discrete LQG/LTR position control per axis with integrator, feed-forward and Eq. (4)-(6) input transform"

    def __init__(self, vehicle: VehicleParams, profile: str = "default", rate_hz: float = 20.0,
                 delay_s: float | None = None, yaw_rate_rad_s: float = 0.5, yaw_threshold_rad: float = 0.05) -> None:
        from executive.control.design import check_rate_and_delay, design_all

        delay = vehicle.loop_delay_s if delay_s is None else delay_s
        n_delay = check_rate_and_delay(rate_hz, delay)
        if not (math.isfinite(yaw_rate_rad_s) and 0 < yaw_rate_rad_s <= vehicle.max_yaw_rate_rad_s):
            raise ControlDesignError(
                f"yaw rate must be in (0, {vehicle.max_yaw_rate_rad_s:g}] rad/s, got {yaw_rate_rad_s!r}")
        if not (math.isfinite(yaw_threshold_rad) and 0 < yaw_threshold_rad < math.pi):
            raise ControlDesignError(f"yaw threshold must be in (0, pi) rad, got {yaw_threshold_rad!r}")
        yaw_lag_s = n_delay / rate_hz + 1.0 / rate_hz
        if yaw_rate_rad_s * yaw_lag_s >= 2.0 * yaw_threshold_rad:
            raise ControlDesignError(
                f"yaw rate {yaw_rate_rad_s:g} rad/s turns {yaw_rate_rad_s * yaw_lag_s:.3f} rad within the "
                f"{yaw_lag_s:.3f} s loop lag, more than twice the threshold {yaw_threshold_rad:g} rad: it would "
                "limit-cycle; lower the rate or raise the threshold")
        self.vehicle = vehicle
        self.profile = profile
        self.rate_hz = float(rate_hz)
        self.delay_s = float(delay)
        self.yaw_rate_rad_s = float(yaw_rate_rad_s)
        self.yaw_threshold_rad = float(yaw_threshold_rad)
        self.designs = design_all(vehicle, profile, float(rate_hz), float(delay))
        self.axes = [AxisController(self.designs[a].runtime_gains()) for a in ("x", "y", "z")]
        self.last_forces_I = np.zeros(3)
        self.last_forces_applied_I = np.zeros(3)
        self.last_yaw_rate_rad_s = 0.0
        self.yaw_estimate_rad = 0.0
        self._initialised = False

    @property
    def dt_s(self) -> float:
        """Control period, s."""
        return 1.0 / self.rate_hz

    def reset(self, r_I: np.ndarray, yaw_rad: float) -> None:
        """Known position at rest: observers there, integrators zero, references at r_I."""
        for axis, value in zip(self.axes, r_I):
            axis.reset(float(value))
        self.yaw_estimate_rad = float(yaw_rad)
        self.last_forces_I = np.zeros(3)
        self.last_forces_applied_I = np.zeros(3)
        self.last_yaw_rate_rad_s = 0.0
        self._initialised = True

    def step(self, r_I_meas: np.ndarray | None, yaw_meas: float | None, r_I_ref: np.ndarray,
             yaw_ref: float) -> AttitudeCommand:
        """One control period: forces from the three axes, limits, Eqs. (5)-(6) with the estimated yaw, yaw law.

        r_I_meas None means no new pose (observers predict only); without reset() the first call
        initialises at the measurement (or the reference if there is none).
        """
        if not self._initialised:
            start = r_I_ref if r_I_meas is None else r_I_meas
            self.reset(np.asarray(start, dtype=float), yaw_ref if yaw_meas is None else yaw_meas)
        if yaw_meas is not None:
            self.yaw_estimate_rad = float(yaw_meas)
        x, y, z = self.axes
        if r_I_meas is None:
            demand = np.array([x.demand(None, float(r_I_ref[0])), y.demand(None, float(r_I_ref[1])),
                               z.demand(None, float(r_I_ref[2]))])
        else:
            demand = np.array([x.demand(float(r_I_meas[0]), float(r_I_ref[0])),
                               y.demand(float(r_I_meas[1]), float(r_I_ref[1])),
                               z.demand(float(r_I_meas[2]), float(r_I_ref[2]))])
        applied = limit_forces(demand, self.vehicle)
        roll, pitch, thrust = forces_to_attitude(applied, self.yaw_estimate_rad, self.vehicle, limit=False)
        x.commit(float(applied[0]))
        y.commit(float(applied[1]))
        z.commit(float(applied[2]))
        thrust = self._thrust_at_actual_tilt(float(applied[2]), thrust)
        yaw_rate = yaw_rate_command(yaw_ref - self.yaw_estimate_rad, self.yaw_rate_rad_s, self.yaw_threshold_rad)
        self.yaw_estimate_rad = wrap_angle(self.yaw_estimate_rad + yaw_rate * self.dt_s)
        self.last_forces_I = demand
        self.last_forces_applied_I = applied
        self.last_yaw_rate_rad_s = yaw_rate
        return AttitudeCommand(roll_rad=roll, pitch_rad=pitch, yaw_rate_rad_s=yaw_rate, thrust_n=thrust)

    def _thrust_at_actual_tilt(self, fz_n: float, thrust_n: float) -> float:
        """Eq. (6) divides by the commanded tilt, but the attitude loop lags it: tilting up, the real tilt is
        smaller and the vehicle climbs (20 cm in a 30 deg step). The vertical force comes out right with the
        tilt the observers' force states say the vehicle has over this period."""
        fx, fy = self.axes[0].actual_force(), self.axes[1].actual_force()
        if fx is None or fy is None:
            return thrust_n
        vertical = self.vehicle.mass_kg * self.vehicle.g_m_s2 - fz_n
        return min(math.hypot(vertical, fx, fy), self.vehicle.max_thrust_n)

    def resync(self, r_I: np.ndarray, yaw_rad: float) -> None:
        """Observers and references at the measured pose, integrators kept (after a link drop)."""
        for axis, value in zip(self.axes, r_I):
            axis.resync(float(value))
        self.yaw_estimate_rad = float(yaw_rad)
        self._initialised = True

    def shift(self, delta_r_I: np.ndarray) -> None:
        """The estimator's frame jumped (new = old + delta): shift references, estimates, shift registers."""
        for axis, value in zip(self.axes, delta_r_I):
            axis.shift(float(value))

    def hold(self, hold: bool) -> None:
        """Freeze (True) or release (False) the output-error integrators, e.g. while on the ground."""
        for axis in self.axes:
            axis.hold = bool(hold)

    @property
    def integrators(self) -> np.ndarray:
        """Output-error integrator states (m s) of x, y, z, for logging and tests."""
        return np.array([a.xi for a in self.axes])
