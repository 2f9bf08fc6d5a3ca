"""The estimator's output as the executive keeps it: the newest estimate, the newest pose, distance flown."""

from __future__ import annotations

from collections import deque

import numpy as np

from estimators.base import PoseEstimate, PoseFlag, TrackingQuality


class PoseFeed:
    """The newest estimate of any quality, the newest with a pose, and what the phases derive from them."""

    def __init__(self) -> None:
        self.latest: PoseEstimate | None = None  # newest estimate of any quality
        self.good: PoseEstimate | None = None  # newest estimate with a pose
        self.fresh = False  # a pose arrived in this step
        self.failed = False  # the estimator raised in this step
        self.distance_since_realign_m = 0.0
        self._recent: deque[tuple[float, np.ndarray]] = deque(maxlen=40)  # (t_capture, r_I) of recent poses

    def take(self, poses: list[PoseEstimate], airborne: bool) -> None:
        """The poses of one step, oldest first; the distance counts only while airborne. A pose the estimator
        flags as inconsistent with its inertial state is no pose to fly on (its quality still counts): the LQG
        took one that jumped 5.6 cm in a frame as 1.7 m/s and pitched 0.74 rad (fault case 1224)."""
        self.failed = False
        self.fresh = False
        for pose in poses:
            self.latest = pose
            if pose.has_pose and PoseFlag.INCONSISTENT_MOTION not in pose.flags:
                if self.good is not None and airborne:
                    self.distance_since_realign_m += float(np.linalg.norm(pose.r_I - self.good.r_I))
                self.good = pose
                self.fresh = True
                self._recent.append((pose.t_capture_s, pose.r_I))

    def is_good(self, now_s: float, stale_s: float) -> bool:
        """The newest estimate is GOOD and no older than `stale_s` since capture."""
        p = self.latest
        return (p is not None and p.has_pose and p.quality is TrackingQuality.GOOD
                and now_s - p.t_capture_s <= stale_s)

    def height_m(self) -> float:
        """Height of the newest pose above the ground (0 before any pose)."""
        return -float(self.good.r_I[2]) if self.good is not None else 0.0

    def velocity_sample(self, now_s: float) -> tuple[float, np.ndarray] | None:
        """(mid time, velocity) of the poses of the last 0.6 s, None without two of them 0.2 s apart."""
        recent = [(t, r) for t, r in self._recent if t >= now_s - 0.6]
        if len(recent) < 2 or recent[-1][0] - recent[0][0] < 0.2:
            return None
        (t0, r0), (t1, r1) = recent[0], recent[-1]
        return 0.5 * (t0 + t1), (r1 - r0) / (t1 - t0)

    def velocity_I(self, now_s: float) -> np.ndarray:
        """Velocity from the poses of the last 0.6 s (zero without two of them 0.2 s apart)."""
        sample = self.velocity_sample(now_s)
        return np.zeros(3) if sample is None else sample[1]
