"""Input transformation of the paper's Eqs. (4)-(6): net forces in I <-> roll*, pitch*, thrust*.

The vehicle model every position controller and the executive's blind phases use.

Frame I has z pointing down, Tait-Bryan ZYX angles (R_IH = Rz(psi) Ry(theta) Rx(phi)); the net force
F* is m times the commanded acceleration, so hover is F* = 0 and I_Fz > 0 pushes towards the ground.
"""

from __future__ import annotations

import math

import numpy as np

from hal.frames import wrap_angle
from hal.vehicle import VehicleParams


def limit_forces(F_I: np.ndarray, vehicle: VehicleParams, max_tilt_rad: float | None = None) -> np.ndarray:
    """Net force after the thrust floor I_Fz <= m g / 2 (paper), the thrust ceiling and the tilt limit.

    The horizontal part is scaled (direction kept) so the tilt stays within max_tilt_rad and the total
    thrust within vehicle.max_thrust_n; the vertical part has priority, as it keeps x, y controllable.
    """
    fx, fy, fz = float(F_I[0]), float(F_I[1]), float(F_I[2])
    mg = vehicle.mass_kg * vehicle.g_m_s2
    tilt = vehicle.max_tilt_rad if max_tilt_rad is None else max_tilt_rad
    fz = min(fz, 0.5 * mg)
    fz = max(fz, mg - vehicle.max_thrust_n)
    vertical = mg - fz
    h_max = min(vertical * math.tan(tilt), math.sqrt(max(vehicle.max_thrust_n ** 2 - vertical ** 2, 0.0)))
    h = math.hypot(fx, fy)
    if h > h_max:
        scale = h_max / h
        fx *= scale
        fy *= scale
    return np.array([fx, fy, fz])


def forces_to_attitude(F_I: np.ndarray, yaw_rad: float, vehicle: VehicleParams,
                       max_tilt_rad: float | None = None, limit: bool = True) -> tuple[float, float, float]:
    """Eqs. (5)-(6): commanded net forces and the estimated yaw to (roll*, pitch*, thrust*).

    With limit=True the forces first pass limit_forces (thrust floor, tilt limit); with limit=False the
    caller guarantees I_Fz < m g.
    """
    fx, fy, fz = limit_forces(F_I, vehicle, max_tilt_rad) if limit else (float(F_I[0]), float(F_I[1]), float(F_I[2]))
    mg = vehicle.mass_kg * vehicle.g_m_s2
    c_psi, s_psi = math.cos(yaw_rad), math.sin(yaw_rad)
    denominator = fz - mg
    pitch = math.atan((c_psi * fx + s_psi * fy) / denominator)
    c_theta = math.cos(pitch)
    roll = math.atan(c_theta * (s_psi * fx - c_psi * fy) / denominator)
    thrust = (mg - fz) / (c_theta * math.cos(roll))
    return roll, pitch, thrust


def attitude_to_forces(roll_rad: float, pitch_rad: float, yaw_rad: float, thrust_n: float,
                       vehicle: VehicleParams) -> np.ndarray:
    """Eq. (4): net force in I produced by thrust T along -z_H at the given attitude, plus gravity."""
    c_phi, s_phi = math.cos(roll_rad), math.sin(roll_rad)
    c_theta, s_theta = math.cos(pitch_rad), math.sin(pitch_rad)
    c_psi, s_psi = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        -thrust_n * (c_psi * s_theta * c_phi + s_psi * s_phi),
        -thrust_n * (s_psi * s_theta * c_phi - c_psi * s_phi),
        -thrust_n * c_theta * c_phi + vehicle.mass_kg * vehicle.g_m_s2,
    ])


def yaw_rate_command(yaw_err_rad: float, rate_rad_s: float, threshold_rad: float) -> float:
    """Paper's yaw law: a constant yaw rate towards the reference while |yaw error| exceeds the threshold."""
    err = wrap_angle(yaw_err_rad)
    if abs(err) > threshold_rad:
        return math.copysign(rate_rad_s, err)
    return 0.0
