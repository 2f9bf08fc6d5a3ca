"""Flight figures from the step records: per-phase RMS error to the setpoint, outcome, trajectories.

Keys of summary.json (stable; other tools read them):
  outcome: landed | safe_landed | crashed | aborted | left_geofence (a pose outside the geofence was seen)
  window_passed: true | false | null (no window in the world, or no ground truth)
  states: [[time_s, state], ...] every state entered, in order
  transitions: [[time_s, source, dest, trigger, reason], ...]
  phases: {state: {x_rms_m, y_rms_m, z_rms_m, abs_rms_m, max_m, samples}} estimate minus setpoint
  truth_phases: the same with ground truth minus setpoint (sim only)
  estimate_error: {x_rms_m, y_rms_m, z_rms_m, abs_rms_m, max_m, samples} estimate minus truth (sim only)
  max_error_m, realign_count, sim_time_s, wall_time_s, realtime_factor, estimator, backend, seed, mission
Keys judged from ground truth (executive/truth_figures.py; all null without an evaluation channel):
  truth_outcome: landed | crashed | airborne_at_end | flyaway | timeout | error (executive/truth_outcome.py)
  misreported: true when `outcome` claims what the truth contradicts (landed/safe_landed/aborted claim
    "at rest on the ground", crashed claims "vehicle lost", left_geofence "out of the fence")
  good_pose_max_error_m: largest |estimate - truth| over the poses reported GOOD (null: none reported)
  confident_wrong_pose: good_pose_max_error_m > 0.10
  tracking_rms_m: RMS of |truth - setpoint| over the controlled states (acquire, flight_*, land)
  time_lost_s: airborne time with no GOOD pose captured within failsafe.health.pose_stale_s
  max_height_m: highest truth height; crash_r_I: truth [x, y, z] at the first crashed step (or null);
  truth_end_r_I: truth [x, y, z] after the run
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from executive.records import StepRecord
from executive.vocabulary import State


@dataclass
class TruthSample:
    """Ground truth at one estimate's capture time (from the evaluation channel, sim only)."""

    t_s: float
    r_I: np.ndarray
    euler_rad: np.ndarray


@dataclass
class FlightRecorder:
    """Observer that keeps what the summary needs; with `truth`, also samples ground truth."""

    truth: object | None = None  # the backend's evaluation channel, if it has one
    records: list[StepRecord] = field(default_factory=list)
    truth_at_pose: list[TruthSample | None] = field(default_factory=list)
    truth_at_step: list[np.ndarray] = field(default_factory=list)

    def __call__(self, record: StepRecord) -> None:
        self.records.append(record)
        if self.truth is None:
            return
        self.truth_at_step.append(self.truth.latest().r_I)
        for pose in record.poses:
            if pose.has_pose:
                t = self.truth.at(pose.t_capture_s)
                self.truth_at_pose.append(TruthSample(pose.t_capture_s, t.r_I, t.euler_rad))


def error_stats(errors: np.ndarray) -> dict:
    """RMS per axis, absolute RMS and maximum of an (N, 3) array of position errors (metres)."""
    if len(errors) == 0:
        return {"x_rms_m": None, "y_rms_m": None, "z_rms_m": None, "abs_rms_m": None, "max_m": None, "samples": 0}
    rms = np.sqrt(np.mean(errors ** 2, axis=0))
    norms = np.linalg.norm(errors, axis=1)
    return {"x_rms_m": float(rms[0]), "y_rms_m": float(rms[1]), "z_rms_m": float(rms[2]),
            "abs_rms_m": float(math.sqrt(np.mean(norms ** 2))), "max_m": float(norms.max()),
            "samples": int(len(errors))}


def phase_errors(recorder: FlightRecorder, use_truth: bool) -> dict[str, dict]:
    """Error to the setpoint per state, at every step with a new pose (estimate) or every step (truth)."""
    per_phase: dict[str, list[np.ndarray]] = {}
    for i, rec in enumerate(recorder.records):
        if rec.setpoint_r_I is None or rec.state not in _CONTROLLED:
            continue
        if use_truth:
            position = recorder.truth_at_step[i]
        elif rec.pose is not None and rec.pose.has_pose:
            position = rec.pose.r_I
        else:
            continue
        per_phase.setdefault(rec.state, []).append(position - np.array(rec.setpoint_r_I))
    return {state: error_stats(np.array(errs)) for state, errs in per_phase.items()}


_CONTROLLED = (State.HOVER, State.WAYPOINT, State.REALIGN, State.LAND, State.ACQUIRE)


def estimate_error(recorder: FlightRecorder) -> dict:
    poses = [p for rec in recorder.records for p in rec.poses if p.has_pose]
    if not recorder.truth_at_pose:
        return error_stats(np.zeros((0, 3)))
    errors = np.array([p.r_I - t.r_I for p, t in zip(poses, recorder.truth_at_pose)])
    return error_stats(errors)


def outcome(final_state: str, degraded: bool, crashed: bool | None, fence_breached: bool = False) -> str:
    """What the executive says of the flight; a geofence breach it saw is said, however the flight ended."""
    if crashed or final_state == State.EMERGENCY:
        return "crashed"
    if fence_breached:
        return "left_geofence"
    if final_state == State.ABORT:
        return "aborted"
    if final_state == State.LANDED:
        return "safe_landed" if degraded else "landed"
    return "aborted"


def tum_lines(rows: list[tuple[float, np.ndarray, np.ndarray]]) -> str:
    """TUM trajectory text: t x y z qx qy qz qw, from (t, r_I, R_IH) rows."""
    lines = []
    for t, r, R in rows:
        q = Rotation.from_matrix(R).as_quat()  # x, y, z, w
        lines.append(f"{t:.6f} {r[0]:.6f} {r[1]:.6f} {r[2]:.6f} {q[0]:.7f} {q[1]:.7f} {q[2]:.7f} {q[3]:.7f}")
    return "\n".join(lines) + ("\n" if lines else "")


def estimate_rows(recorder: FlightRecorder) -> list[tuple[float, np.ndarray, np.ndarray]]:
    return [(p.t_capture_s, p.r_I, p.R_IH) for rec in recorder.records for p in rec.poses if p.has_pose]


def truth_rows(recorder: FlightRecorder) -> list[tuple[float, np.ndarray, np.ndarray]]:
    return [(t.t_s, t.r_I, Rotation.from_euler("ZYX", t.euler_rad[::-1]).as_matrix())
            for t in recorder.truth_at_pose]


def flight_summary(mission, executive, recorder: FlightRecorder, truth, names: tuple[str, str], seed: int,
                   wall_s: float) -> dict:
    """summary.json of a flown mission (the keys in the module docstring)."""
    sim_time = executive.now_s
    crashed = window_passed = None
    if truth is not None:
        crashed = truth.latest().crashed
        if any(w.openings for w in mission.world.walls):
            window_passed = any(e.startswith("passed opening") for _, e in truth.events)
    transitions = [t for rec in recorder.records for t in rec.transitions]
    phases = phase_errors(recorder, use_truth=False)
    return {
        "mission": mission.name,
        "outcome": outcome(executive.state, executive.ctx.progress.degraded, crashed,
                           any("geofence_breach" in rec.flags for rec in recorder.records)),
        "window_passed": window_passed,
        "final_state": executive.state,
        "states": [[0.0, str(State.PREFLIGHT)]] + [[round(t.t_s, 3), t.dest] for t in transitions],
        "transitions": [[round(t.t_s, 3), t.source, t.dest, t.trigger, t.reason] for t in transitions],
        "phases": phases,
        "truth_phases": phase_errors(recorder, use_truth=True) if truth is not None else None,
        "estimate_error": estimate_error(recorder) if truth is not None else None,
        "max_error_m": max((p["max_m"] for p in phases.values() if p["max_m"] is not None), default=None),
        "realign_count": executive.ctx.progress.realign_count,
        "sim_time_s": round(sim_time, 3),
        "wall_time_s": round(wall_s, 3),
        "realtime_factor": round(sim_time / wall_s, 1) if wall_s > 0 else None,
        "estimator": names[1],
        "backend": names[0],
        "seed": seed,
        "events": [[round(t, 3), e] for t, e in truth.events] if truth is not None else [],
    }
