"""Frame helpers shared by the HAL, the estimators and the executive: angle wrap, R_IH, SO(3).

Conventions (README): I is z-down, H is x forward, y right, z down; ZYX Tait-Bryan angles,
R_IH = Rz(yaw) Ry(pitch) Rx(roll). The formulas are plain floats and small numpy arrays on purpose:
scipy's `Rotation` gives the same rotations but differs in the last bits and is slower (1.5x for
the exponential, 18x for Euler angles), and these run in the simulator's and the tracker's hot
paths, where a seed must repeat a flight bit for bit.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(angle_rad: float) -> float:
    """The same angle in [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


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


def euler_from_matrix(R) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a 3x3 rotation R_IH (ZYX Tait-Bryan), the inverse of `R_IH`."""
    return (math.atan2(float(R[2][1]), float(R[2][2])),
            math.asin(max(-1.0, min(1.0, -float(R[2][0])))),
            math.atan2(float(R[1][0]), float(R[0][0])))


def R_z(yaw: float) -> np.ndarray:
    """Rotation about the z axis by yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def skew(w: np.ndarray) -> np.ndarray:
    """The cross-product matrix [w]x (hat)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation by `angle` about a unit axis."""
    K = skew(axis)
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector w."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3) + skew(w)
    return rotation_about(np.asarray(w, float) / angle, angle)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix."""
    cos_angle = max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))
    angle = math.acos(cos_angle)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return 0.5 * v
    if math.pi - angle < 1e-6:
        w, V = np.linalg.eigh(0.5 * (R + R.T))
        axis = V[:, int(np.argmax(w))]
        return axis * angle
    return v * (angle / (2.0 * math.sin(angle)))


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation matrix, radians."""
    return float(np.linalg.norm(so3_log(R)))


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction a onto direction b."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = float(np.linalg.norm(axis))
    c = float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return so3_exp(math.pi * perp / np.linalg.norm(perp))
    return so3_exp(axis / s * math.atan2(s, c))


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """The nearest rotation matrix (SVD), to stop round-off from accumulating."""
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, float(np.linalg.det(U @ Vt))])
    return U @ D @ Vt
