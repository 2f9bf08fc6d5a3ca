"""Realign to gravity (paper Section 8): while hovering, the accelerometer says where "down" is.

Over a window, the mean specific force rotated into I by the estimated attitude, minus the mean
kinematic acceleration (velocity change over the window), is the estimated gravity direction;
the rotation taking it onto +z_I is the map's tilt (roll and pitch only, never yaw).

In a hover a horizontal accelerometer bias reads as a tilt (b/g: 2.5 deg for 0.43 m/s^2), and a realign on it
turns a level map off gravity (fault case 1107: GOOD poses 0.12 m off 3 m from the pivot). The ground under
the camera is a second reference: a realign that would tilt a ground that lies level (the map's drift tilts
the ground too, and a true realign levels it) is refused (`ground_disagrees`).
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


GROUND_TILT_LIMIT_RAD = np.radians(1.5)  # a realign leaving the ground tilted more than this...
GROUND_TILT_GROWTH_RAD = np.radians(1.0)  # ...and this more than before it: the accelerometer is off, not the map


def ground_normal(points_I: np.ndarray, tolerance: float = 0.1) -> np.ndarray | None:
    """Unit normal (+z_I side) of the least-squares plane through the points near their median height (within
    `tolerance` times their horizontal extent), None with fewer than 30 points on it or under 60 % of them
    (clutter, not a ground). Unlike the tracker's `dominant_plane` there is no fallback to a level plane: a
    fallback would read as "the ground is level"."""
    points_I = np.asarray(points_I, float).reshape(-1, 3)
    if len(points_I) < 30:
        return None
    z = points_I[:, 2]
    scale = max(float(np.ptp(points_I[:, :2], axis=0).max()), 1e-6)
    near = np.abs(z - np.median(z)) <= tolerance * scale
    if near.sum() < max(30, 0.6 * len(points_I)):
        return None
    on = points_I[near] - points_I[near].mean(axis=0)
    normal = np.linalg.svd(on, full_matrices=False)[2][-1]
    return normal if normal[2] >= 0 else -normal


def ground_disagrees(R_corr: np.ndarray, normal_I: np.ndarray | None) -> bool:
    """The correction would leave the ground tilted over the limit, and by the growth more than it is now."""
    if normal_I is None:
        return False
    before = float(np.arccos(np.clip(normal_I @ E_Z, -1.0, 1.0)))
    after = float(np.arccos(np.clip((R_corr @ normal_I) @ E_Z, -1.0, 1.0)))
    return after > GROUND_TILT_LIMIT_RAD and after > before + GROUND_TILT_GROWTH_RAD


def gravity_correction(accel_H: np.ndarray, R_IH: np.ndarray, v_start_I: np.ndarray, v_end_I: np.ndarray,
                       duration_s: float) -> GravityAlignment:
    """Tilt correction from samples (N, 3) of specific force with the attitude estimates (N, 3, 3)."""
    f_I = np.einsum("nij,nj->ni", R_IH, accel_H).mean(axis=0)
    a_I = (np.asarray(v_end_I) - np.asarray(v_start_I)) / duration_s if duration_s > 0 else np.zeros(3)
    gravity_I = a_I - f_I  # f = a - g e_z
    R_corr = rotation_between(gravity_I, E_Z)
    return GravityAlignment(R_corr, rotation_angle(R_corr), len(accel_H), float(np.linalg.norm(f_I)))

