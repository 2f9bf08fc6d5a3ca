"""Rigid transforms and the frames the estimator uses: map M, inertial I, body H, camera C.

A keyframe or frame pose is stored as ``cam_from_world`` (R_CM, t_CM: x_C = R_CM x_M + t_CM),
pycolmap's convention. The body pose in I follows from the camera mount (R_HC, t_H_cam) and
the map-to-inertial similarity (scale, R_IM, t_IM) kept by the estimator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``b_from_a``: x_b = R x_a + t (e.g. cam_from_world: R_CM, t_CM)."""

    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity() -> "Pose":
        return Pose(np.eye(3), np.zeros(3))

    def inverse(self) -> "Pose":
        return Pose(self.R.T, -self.R.T @ self.t)

    def compose(self, other: "Pose") -> "Pose":
        """self * other: apply other first."""
        return Pose(self.R @ other.R, self.R @ other.t + self.t)

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Transform (N, 3) or (3,) points."""
        return X @ self.R.T + self.t

    @property
    def center(self) -> np.ndarray:
        """Origin of frame b expressed in frame a (the camera centre for cam_from_world)."""
        return -self.R.T @ self.t

    def matrix3x4(self) -> np.ndarray:
        return np.column_stack((self.R, self.t))

    @staticmethod
    def from_center(R_ba: np.ndarray, center_a: np.ndarray) -> "Pose":
        """b_from_a from its rotation and the origin of b in a."""
        return Pose(R_ba, -R_ba @ center_a)


@dataclass(frozen=True)
class Mount:
    """The camera on the body: R_HC (camera axes in H) and t_H_cam (camera centre in H, metres)."""

    R_HC: np.ndarray
    t_H_cam: np.ndarray

    def body_from_camera(self, R_IC: np.ndarray, p_C_I: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r_I, R_IH) of the body from the camera's rotation and centre in I."""
        R_IH = R_IC @ self.R_HC.T
        return p_C_I - R_IH @ self.t_H_cam, R_IH

    def camera_from_body(self, r_I: np.ndarray, R_IH: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_IC, p_C_I) of the camera from the body pose in I."""
        return R_IH @ self.R_HC, r_I + R_IH @ self.t_H_cam


@dataclass(frozen=True)
class MapAlignment:
    """The similarity from the map frame M to the inertial frame I: x_I = scale R_IM x_M + t_IM."""

    scale: float
    R_IM: np.ndarray
    t_IM: np.ndarray

    @staticmethod
    def identity() -> "MapAlignment":
        return MapAlignment(1.0, np.eye(3), np.zeros(3))

    def point_to_I(self, x_M: np.ndarray) -> np.ndarray:
        return self.scale * (x_M @ self.R_IM.T) + self.t_IM

    def camera_in_I(self, cam_from_map: Pose) -> tuple[np.ndarray, np.ndarray]:
        """(R_IC, p_C_I) of a camera with pose cam_from_world in M."""
        return self.R_IM @ cam_from_map.R.T, self.point_to_I(cam_from_map.center)

    def camera_in_M(self, R_IC: np.ndarray, p_C_I: np.ndarray) -> Pose:
        """cam_from_world in M of a camera given in I."""
        R_MC = self.R_IM.T @ R_IC
        center_M = self.R_IM.T @ (p_C_I - self.t_IM) / self.scale
        return Pose.from_center(R_MC.T, center_M)

    def rotated_about(self, R_corr: np.ndarray, pivot_I: np.ndarray) -> "MapAlignment":
        """The alignment after rotating the map's image in I by R_corr about pivot_I (pivot stays put)."""
        return MapAlignment(self.scale, R_corr @ self.R_IM, R_corr @ (self.t_IM - pivot_I) + pivot_I)
