"""The body attitude in I: gyro-propagated, yaw corrected by vision, tilt held by the gyro and gravity.

Over a planar, mostly centred set of map points (a downward camera climbing after take-off) the
visual pose confuses a tilt with a sideways shift; that error would be frozen into every new
keyframe and map point. The gyro does not make it: so tilt comes from the gyro (levelled from
gravity at rest, realigned to gravity while hovering) with only a slow pull towards vision,
while yaw, which vision observes well, follows vision quickly.

A gyro bias (a step in flight, or the turn-on bias) would turn the held tilt into a drift that
new keyframes then freeze into the map, so vision alone cannot undo it. The filter therefore
estimates the bias (Mahony's integral term) from vision's corrections and, independently of the
map, from each realign: the tilt a realign removes, over the time since the tilt was last known,
is the tilt-axis bias. Vision's corrections teach the bias only once a realign has tied the map's
attitude to gravity: a map distorted at its bootstrap (depths wrong across the view) is off by degrees
in tilt and yaw until then, and the integral took that for a bias (nominal campaign case 86: 10 mrad/s
about x, 5 about z; the vision-following yaw then drifted and the map turned 3.5 deg with it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimators.ptam.imu import MAX_IMU_GAP_S
from hal.frames import orthonormalize, so3_exp, so3_log

E_Z = np.array([0.0, 0.0, 1.0])
MAX_CORRECTION_GAP_S = 0.5  # the bias integrates no longer gap than this (after a loss: one frame's error, not seconds)
UNSETTLED_YAW_RAD = np.radians(0.1)  # vision this far off the filter in yaw (nominal: under 0.03 deg)...
UNSETTLED_TILT_RAD = np.radians(0.3)  # ...or in tilt (nominal: under 0.1, 0.4 about a realign)...
UNSETTLED_FOR_S = 1.0  # ...within this long: the gyro's bias is not known (a bias step)


@dataclass(frozen=True)
class AttitudeGains:
    """Per-frame complementary gains of the visual correction (0: ignore vision, 1: copy it)."""

    yaw: float = 0.1
    tilt: float = 0.002
    bias_yaw: float = 1.0  # integral gain of the gyro bias on vision's yaw error, 1/s^2 (damping 1 with the yaw gain)
    bias_tilt: float = 0.3  # ...on its tilt error; underdamped at the slow tilt gain (see AttitudeFilter.correct)
    bias_realign: float = 0.8  # fraction of a realign's implied bias rate taken into the bias
    max_bias_rad_s: float = 0.1  # no MEMS gyro of a MAV drifts faster (bias steps of 0.05 rad/s are extreme)
    drift_rad_s: float = 0.05  # the tilt drift a realign may remove per second since the last (the bias to handle)


class AttitudeFilter:
    """R_IH propagated by the rates and corrected by visual attitudes."""

    ORTHONORMALIZE_EVERY = 20  # gyro steps: each product of rotations leaves ~1e-16 of round-off, an SVD costs more

    def __init__(self, R_IH: np.ndarray, t_s: float, gains: AttitudeGains) -> None:
        self.R_IH = orthonormalize(np.asarray(R_IH, float))
        self.t_s = t_s
        self.gains = gains
        self.bias_H = np.zeros(3)
        self.tilt_known_t_s = t_s  # when the tilt was last set from gravity (levelling, realign)
        self.map_levelled = False  # a realign has tied the map's attitude to gravity: vision may teach the bias
        self._corrected_t_s = t_s
        self._steps = 0
        self._unsettled_t_s: float | None = None  # the last correction that disagreed (see `unsettled`)
        self.stale = False  # a gap in the gyro's samples: the attitude is unknown until vision sets it (`snap`)

    def propagate(self, t_s: float, gyro_H: np.ndarray) -> None:
        """Integrate one gyro sample; not across a gap in the samples (one sample's rate is not the rotation of
        seconds: vision's corrections bring the attitude back)."""
        dt = t_s - self.t_s
        if dt > MAX_IMU_GAP_S:
            self.stale = True
        elif dt > 0:
            self.R_IH = self.R_IH @ so3_exp((np.asarray(gyro_H, float) - self.bias_H) * dt)
            self._steps += 1
            if self._steps % self.ORTHONORMALIZE_EVERY == 0:
                self.R_IH = orthonormalize(self.R_IH)
        self.t_s = max(self.t_s, t_s)

    def correct(self, R_IH_visual: np.ndarray, frames: int = 1, t_s: float | None = None) -> None:
        """Pull towards a visual attitude: yaw with the yaw gain, tilt with the tilt gain, compounded over
        the `frames` since the last correction (the same time constant at a lower correction rate);
        the bias integrates the error over the time since the last correction. The tilt integral is
        underdamped at the slow tilt gain (a visual tilt held 2 deg wrong swings the tilt 0.6-3.6 deg,
        period 11 s, until a realign); it is kept because the alternatives measured worse: learning the
        tilt bias from vision's rotation rate against the gyro's took nominal GOOD-pose errors from 4 to
        29 cm (the visual rotations are noisy frame to frame), and from the realigns alone the gyro-bias
        cases crashed (the tilt builds up for seconds between realigns). A stale attitude takes vision's whole."""
        if self.stale:
            self.snap(R_IH_visual)
            return
        delta = so3_log(R_IH_visual @ self.R_IH.T)
        yaw = float(delta @ E_Z) * E_Z
        tilt = delta - yaw
        if t_s is not None and (abs(float(delta @ E_Z)) > UNSETTLED_YAW_RAD
                                or float(np.linalg.norm(tilt)) > UNSETTLED_TILT_RAD):
            self._unsettled_t_s = t_s
        g = self.gains
        # Learning a bias (vision is the pose's rotation then): the tilt follows vision as the yaw does
        unsettled = t_s is not None and self.unsettled(t_s)
        tilt_gain, bias_tilt = (g.yaw, g.bias_yaw) if unsettled else (g.tilt, g.bias_tilt)
        n = max(1, int(frames))
        k_yaw, k_tilt = 1.0 - (1.0 - g.yaw) ** n, 1.0 - (1.0 - tilt_gain) ** n
        if t_s is not None:
            dt = min(max(t_s - self._corrected_t_s, 0.0), MAX_CORRECTION_GAP_S)
            self._corrected_t_s = t_s
            if self.map_levelled:
                self._learn(-dt * (self.R_IH.T @ (g.bias_yaw * yaw + bias_tilt * tilt)))
        self.R_IH = orthonormalize(so3_exp(k_yaw * yaw + k_tilt * tilt) @ self.R_IH)

    def unsettled(self, t_s: float) -> bool:
        """Vision disagreed with the gyro's attitude lately, once the map is tied to gravity: the bias is
        being learnt, and the tracker takes vision's rotation meanwhile. Held to the gyro's, each keyframe took
        its error into the map and vision's correction (the only thing that teaches the bias) followed it
        there: after a 28 mrad/s yaw bias step the map turned 7.7 deg with the filter in 15 s (fault case
        1239, GOOD poses 0.39 m off)."""
        return (self.map_levelled and self._unsettled_t_s is not None
                and t_s - self._unsettled_t_s <= UNSETTLED_FOR_S)

    def _learn(self, step_H: np.ndarray) -> None:
        self.bias_H = self.bias_H + step_H
        norm = float(np.linalg.norm(self.bias_H))
        if norm > self.gains.max_bias_rad_s:
            self.bias_H *= self.gains.max_bias_rad_s / norm

    def max_tilt_drift_rad(self, t_s: float) -> float:
        """The tilt a bias of `drift_rad_s` can have built up since the tilt was last known."""
        return self.gains.drift_rad_s * max(t_s - self.tilt_known_t_s, 0.0)

    def snap(self, R_IH_visual: np.ndarray) -> None:
        """Take vision's attitude whole (the gyro's was lost in a gap)."""
        self.R_IH = orthonormalize(np.asarray(R_IH_visual, float))
        self.stale = False

    def snap_yaw(self, R_IH_visual: np.ndarray) -> None:
        """Take the visual yaw now, keep the inertial tilt (after a relocalisation); all of it when stale."""
        if self.stale:
            self.snap(R_IH_visual)
            return
        delta = so3_log(R_IH_visual @ self.R_IH.T)
        self.R_IH = orthonormalize(so3_exp(float(delta @ E_Z) * E_Z) @ self.R_IH)

    def rotate(self, R_corr: np.ndarray, t_s: float | None = None) -> None:
        """Apply a realign's rotation of the inertial frame estimate; at t_s it sets the tilt from gravity,
        and the tilt it removes over the time since the tilt was last known is bias the gyro has."""
        if t_s is not None:
            elapsed = t_s - self.tilt_known_t_s
            if elapsed > 1.0:
                self._learn(-self.gains.bias_realign * (self.R_IH.T @ so3_log(R_corr)) / elapsed)
            self.tilt_known_t_s = t_s
            self.map_levelled = True
        self.R_IH = orthonormalize(R_corr @ self.R_IH)
