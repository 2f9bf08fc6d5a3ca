"""The body attitude in I: gyro-propagated, yaw corrected by vision, tilt held by the gyro and gravity.

Over a planar, mostly centred set of map points (a downward camera climbing after take-off) the
visual pose confuses a tilt with a sideways shift; that error would be frozen into every new
keyframe and map point. The gyro does not make it: so tilt comes from the gyro (levelled from
gravity at rest, realigned to gravity while hovering) with only a slow pull towards vision,
while yaw, which vision observes well, follows vision quickly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hal.frames import orthonormalize, so3_exp, so3_log

E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class AttitudeGains:
    """Per-frame complementary gains of the visual correction (0: ignore vision, 1: copy it)."""

    yaw: float = 0.1
    tilt: float = 0.002


class AttitudeFilter:
    """R_IH propagated by the rates and corrected by visual attitudes."""

    ORTHONORMALIZE_EVERY = 20  # gyro steps: each product of rotations leaves ~1e-16 of round-off, an SVD costs more

    def __init__(self, R_IH: np.ndarray, t_s: float, gains: AttitudeGains) -> None:
        self.R_IH = orthonormalize(np.asarray(R_IH, float))
        self.t_s = t_s
        self.gains = gains
        self._steps = 0

    def propagate(self, t_s: float, gyro_H: np.ndarray) -> None:
        dt = t_s - self.t_s
        if dt > 0:
            self.R_IH = self.R_IH @ so3_exp(np.asarray(gyro_H, float) * dt)
            self._steps += 1
            if self._steps % self.ORTHONORMALIZE_EVERY == 0:
                self.R_IH = orthonormalize(self.R_IH)
        self.t_s = max(self.t_s, t_s)

    def correct(self, R_IH_visual: np.ndarray, frames: int = 1) -> None:
        """Pull towards a visual attitude: yaw with the yaw gain, tilt with the tilt gain, compounded over
        the `frames` since the last correction (the same time constant at a lower correction rate)."""
        delta = so3_log(R_IH_visual @ self.R_IH.T)
        yaw = float(delta @ E_Z) * E_Z
        tilt = delta - yaw
        n = max(1, int(frames))
        k_yaw, k_tilt = 1.0 - (1.0 - self.gains.yaw) ** n, 1.0 - (1.0 - self.gains.tilt) ** n
        self.R_IH = orthonormalize(so3_exp(k_yaw * yaw + k_tilt * tilt) @ self.R_IH)

    def snap_yaw(self, R_IH_visual: np.ndarray) -> None:
        """Take the visual yaw now, keep the inertial tilt (after a relocalisation)."""
        delta = so3_log(R_IH_visual @ self.R_IH.T)
        self.R_IH = orthonormalize(so3_exp(float(delta @ E_Z) * E_Z) @ self.R_IH)

    def rotate(self, R_corr: np.ndarray) -> None:
        """Apply a realign's rotation of the inertial frame estimate."""
        self.R_IH = orthonormalize(R_corr @ self.R_IH)
