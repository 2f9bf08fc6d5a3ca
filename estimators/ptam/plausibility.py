"""Is a relocalised pose where the IMU says the vehicle can be? A check before a recovery is trusted.

A repetitive or self-similar ground (a texture that repeats, turned by 90 degrees, a few metres on) lets the
relocaliser verify a pose with many inliers in the wrong place; tracking from it is self-consistent, so
nothing downstream would notice. The inertial side kept going while vision was lost: its tilt (gyro,
levelled to gravity) and yaw (gyro) drift slowly and its position (the scale EKF's prediction) drifts with
the square of the time lost. A recovery must agree with all three, within bounds that grow with that time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.frames import so3_log

E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class RecoveryBounds:
    """How far a recovery may disagree with the inertial state, as a function of the time lost t:
    a + b t for the angles (capped), a + b t + c t^2 / 2 for the position."""

    tilt_deg: float = 6.0
    tilt_deg_per_s: float = 0.5
    max_tilt_deg: float = 15.0
    yaw_deg: float = 10.0
    yaw_deg_per_s: float = 3.0  # a gyro bias of 0.05 rad/s
    max_yaw_deg: float = 45.0
    position_m: float = 0.3
    velocity_error_m_s: float = 0.15  # of the inertial velocity at the loss
    accel_error_m_s2: float = 0.25  # of the open-loop acceleration (tilt, accelerometer bias) since
    min_inliers: int = 40


@dataclass(frozen=True)
class Disagreement:
    """Between a visual and an inertial body pose in I: tilt and yaw (degrees), position (m)."""

    tilt_deg: float
    yaw_deg: float
    position_m: float

    @staticmethod
    def between(r_visual: np.ndarray, R_visual: np.ndarray, r_inertial: np.ndarray,
                R_inertial: np.ndarray) -> "Disagreement":
        delta = so3_log(R_visual @ R_inertial.T)
        yaw = float(delta @ E_Z)
        return Disagreement(math.degrees(float(np.linalg.norm(delta - yaw * E_Z))), abs(math.degrees(yaw)),
                            float(np.linalg.norm(r_visual - r_inertial)))


def implausible(disagreement: Disagreement, lost_s: float, inliers: int, bounds: RecoveryBounds) -> str | None:
    """Why a recovery is not to be trusted (None: it agrees with the inertial state)."""
    t = max(lost_s, 0.0)
    b = bounds
    tilt = min(b.tilt_deg + b.tilt_deg_per_s * t, b.max_tilt_deg)
    yaw = min(b.yaw_deg + b.yaw_deg_per_s * t, b.max_yaw_deg)
    position = b.position_m + b.velocity_error_m_s * t + 0.5 * b.accel_error_m_s2 * t * t
    if inliers < b.min_inliers:
        return f"{inliers} inliers (< {b.min_inliers})"
    if disagreement.tilt_deg > tilt:
        return f"tilt {disagreement.tilt_deg:.1f} deg off the IMU's (> {tilt:.1f})"
    if disagreement.yaw_deg > yaw:
        return f"yaw {disagreement.yaw_deg:.1f} deg off the gyro's (> {yaw:.1f})"
    if disagreement.position_m > position:
        return f"{disagreement.position_m:.2f} m from the inertial position (> {position:.2f})"
    return None
