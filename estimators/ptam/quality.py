"""Tracking quality with hysteresis: GOOD, POOR (usable with care) or LOST (no pose).

A frame is "strong" when its pose has many inliers at a high inlier ratio, "weak" when the pose
is still usable, "failed" otherwise. GOOD needs a run of strong frames (after a loss: a longer
probation); a single failed frame is LOST at once, so a doubtful pose is never reported as good.
"""

from __future__ import annotations

from dataclasses import dataclass

from estimators.base import TrackingQuality


@dataclass(frozen=True)
class QualityParams:
    """Thresholds of the quality signal (inlier counts are of the pose's 2D-3D correspondences)."""

    good_min_inliers: int = 60
    good_min_ratio: float = 0.6
    usable_min_inliers: int = 20
    usable_min_ratio: float = 0.4
    good_after_frames: int = 3  # consecutive strong frames for POOR -> GOOD
    probation_frames: int = 10  # consecutive strong frames for GOOD after a loss (relocalisation)
    poor_after_frames: int = 2  # consecutive weak frames for GOOD -> POOR


class QualityMonitor:
    """The hysteresis state machine over per-frame tracking statistics."""

    def __init__(self, params: QualityParams) -> None:
        self.params = params
        self.quality = TrackingQuality.LOST
        self._strong_run = 0
        self._weak_run = 0
        self._after_loss = True

    def classify(self, inliers: int, ratio: float) -> str:
        p = self.params
        if inliers >= p.good_min_inliers and ratio >= p.good_min_ratio:
            return "strong"
        if inliers >= p.usable_min_inliers and ratio >= p.usable_min_ratio:
            return "weak"
        return "failed"

    def update(self, pose_found: bool, inliers: int, ratio: float) -> TrackingQuality:
        """Feed one frame; returns the quality to report for it."""
        kind = self.classify(inliers, ratio) if pose_found else "failed"
        p = self.params
        if kind == "failed":
            self.lose()
            return self.quality
        if kind == "strong":
            self._strong_run += 1
            self._weak_run = 0
        else:
            self._strong_run = 0
            self._weak_run += 1
        needed = p.probation_frames if self._after_loss else p.good_after_frames
        if self.quality is TrackingQuality.GOOD:
            if self._weak_run >= p.poor_after_frames:
                self.quality = TrackingQuality.POOR
        elif self._strong_run >= needed:
            self.quality = TrackingQuality.GOOD
            self._after_loss = False
        else:
            self.quality = TrackingQuality.POOR
        return self.quality

    @property
    def on_probation(self) -> bool:
        """Still proving a recovery (after a loss, until the first GOOD)."""
        return self._after_loss

    def trust(self) -> None:
        """A validated new map (bootstrap or stored map): the short run is enough for GOOD."""
        self._after_loss = False

    def lose(self) -> None:
        self.quality = TrackingQuality.LOST
        self._strong_run = 0
        self._weak_run = 0
        self._after_loss = True
