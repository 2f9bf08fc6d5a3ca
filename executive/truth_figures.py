"""Truth-based figures of one simulated flight: the truth outcome and what the estimator got wrong.

`TruthWatch` is a flight observer on the backend's evaluation channel: it keeps the truth trace the
outcome classifier judges, the error of every pose the estimator reported GOOD, the tracking error
against the setpoint and the airborne time without a fresh GOOD pose. `truth_keys` turns it into the
summary.json keys documented in executive/summary.py.
"""

from __future__ import annotations

import math

import numpy as np

from estimators.base import TrackingQuality
from executive.health import Geofence
from executive.truth_outcome import TruthTrace, classify_truth, first_crash, misreported
from executive.records import StepRecord

CONFIDENT_WRONG_M = 0.10  # a GOOD pose further than this from the truth is a confident wrong pose
_CONTROLLED = ("flight_hover", "flight_waypoint", "flight_realign", "land", "acquire")


class TruthWatch:
    """Observer: samples ground truth at every executive step (read-only, like every observer)."""

    def __init__(self, truth, pose_stale_s: float) -> None:
        self.truth = truth
        self.pose_stale_s = pose_stale_s
        self.trace = TruthTrace()
        self.good_errors: list[float] = []
        self.tracking_sq: list[float] = []
        self.time_lost_s = 0.0
        self._last_good_capture_s: float | None = None
        self._last_t_s: float | None = None

    def __call__(self, record: StepRecord) -> None:
        state = self.truth.latest()
        self.trace.append(record.t_s, state.r_I, state.on_ground, state.crashed, state.thrust_n)
        for pose in record.poses:
            if pose.has_pose and pose.quality is TrackingQuality.GOOD:
                true_r = self.truth.at(pose.t_capture_s).r_I
                self.good_errors.append(float(np.linalg.norm(pose.r_I - true_r)))
                self._last_good_capture_s = pose.t_capture_s
        if record.setpoint_r_I is not None and record.state in _CONTROLLED:
            self.tracking_sq.append(float(np.sum((state.r_I - np.array(record.setpoint_r_I)) ** 2)))
        if self._last_t_s is not None and not state.on_ground and not state.crashed:
            last = self._last_good_capture_s
            if last is None or record.t_s - last > self.pose_stale_s:
                self.time_lost_s += record.t_s - self._last_t_s
        self._last_t_s = record.t_s

    def finish(self) -> None:
        """One more sample after the run: the state the vehicle was left in."""
        state = self.truth.latest()
        self.trace.append(state.t_s, state.r_I, state.on_ground, state.crashed, state.thrust_n)


def truth_keys(watch: TruthWatch | None, executive_outcome: str | None, fence: Geofence,
               max_time_s: float | None) -> dict:
    """The summary keys of the truth outcome and the estimator's errors (None without ground truth);
    `max_time_s` is the mission time limit, counted from the first step."""
    if watch is None:
        return {key: None for key in TRUTH_KEYS}
    watch.finish()
    trace = watch.trace
    time_limit_s = trace.t_s[0] + max_time_s if max_time_s is not None and len(trace) > 1 else None
    outcome = classify_truth(trace, fence, time_limit_s)
    crash = first_crash(trace)
    worst = max(watch.good_errors, default=None)
    heights = [-r[2] for r in trace.r_I]
    return {
        "truth_outcome": outcome,
        "misreported": misreported(executive_outcome, outcome),
        "good_pose_max_error_m": worst,
        "confident_wrong_pose": worst is not None and worst > CONFIDENT_WRONG_M,
        "tracking_rms_m": math.sqrt(float(np.mean(watch.tracking_sq))) if watch.tracking_sq else None,
        "time_lost_s": round(watch.time_lost_s, 3),
        "max_height_m": max(heights, default=None),
        "crash_r_I": list(trace.r_I[crash]) if crash is not None else None,
        "truth_end_r_I": list(trace.r_I[-1]) if len(trace) else None,
    }


TRUTH_KEYS = ("truth_outcome", "misreported", "good_pose_max_error_m", "confident_wrong_pose", "tracking_rms_m",
              "time_lost_s", "max_height_m", "crash_r_I", "truth_end_r_I")
