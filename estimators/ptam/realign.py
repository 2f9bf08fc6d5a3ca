"""Realign to gravity (paper Section 8): while hovering, the accelerometer says where "down" is.

Over a window, the mean specific force rotated into I by the estimated attitude, minus the mean
kinematic acceleration (velocity change over the window), is the estimated gravity direction;
the rotation taking it onto +z_I is the map's tilt (roll and pitch only, never yaw).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hal.frames import rotation_angle, rotation_between

E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class GravityAlignment:
    """The correction R_corr (apply on the left of R_IM) and what it was estimated from."""

    R_corr: np.ndarray
    angle_rad: float
    samples: int
    specific_force_m_s2: float


def gravity_correction(accel_H: np.ndarray, R_IH: np.ndarray, v_start_I: np.ndarray, v_end_I: np.ndarray,
                       duration_s: float) -> GravityAlignment:
    """Tilt correction from samples (N, 3) of specific force with the attitude estimates (N, 3, 3)."""
    f_I = np.einsum("nij,nj->ni", R_IH, accel_H).mean(axis=0)
    a_I = (np.asarray(v_end_I) - np.asarray(v_start_I)) / duration_s if duration_s > 0 else np.zeros(3)
    gravity_I = a_I - f_I  # f = a - g e_z
    R_corr = rotation_between(gravity_I, E_Z)
    return GravityAlignment(R_corr, rotation_angle(R_corr), len(accel_H), float(np.linalg.norm(f_I)))

