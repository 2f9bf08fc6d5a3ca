"""Fly one case into its run folder: mission.yaml, executive.log, summary.json (flight.mcap if asked);
the result is one results row. No rerun recording and no camera frames are written.

An exception that escapes the run is the `error` truth outcome, never a failed campaign.
"""

from __future__ import annotations

import json
import logging
import math
import time
import traceback
from pathlib import Path

from executive.campaign.sampler import Case
from executive.logs import run_log


def case_row(campaign_name: str, mission_name: str, case: Case, summary: dict | None, error: str | None,
             wall_s: float, run_dir: Path) -> dict:
    """The results row of a flown case (results.py lists the columns)."""
    s = summary or {}
    fault = case.fault
    crash = s.get("crash_r_I") or (None, None)
    return {
        "campaign": campaign_name, "case_id": case.case_id, "mission": mission_name,
        "estimator": case.estimator.name, "backend": case.backend, "seed": case.seed,
        "ground": case.ground or "", "fault_kind": fault.label if fault else "none",
        "fault_magnitude": fault.magnitude if fault else math.nan,
        "fault_start_s": fault.start_s if fault else math.nan,
        "fault_duration_s": fault.duration_s if fault and fault.duration_s is not None else math.nan,
        "outcome": s.get("outcome"), "truth_outcome": "error" if error else s.get("truth_outcome"),
        "misreported": bool(s.get("misreported")), "final_state": s.get("final_state"),
        "window_passed": s.get("window_passed"), "good_pose_max_error_m": s.get("good_pose_max_error_m"),
        "confident_wrong_pose": bool(s.get("confident_wrong_pose")), "tracking_rms_m": s.get("tracking_rms_m"),
        "time_lost_s": s.get("time_lost_s"), "max_height_m": s.get("max_height_m"),
        "crash_x_m": crash[0], "crash_y_m": crash[1],
        "sim_time_s": s.get("sim_time_s"), "wall_time_s": round(wall_s, 3),
        "error": error, "run_dir": str(run_dir),
    }


def fly_case(campaign_name: str, mission_name: str, case: Case, mission_text: str, run_dir: Path,
             flight_log: bool = False) -> dict:
    """Write the case's mission file, fly it, write its summary; returns the results row."""
    import cv2

    from executive.flight import Outputs, run_mission
    from executive.mission.model import load_mission

    cv2.setNumThreads(1)
    run_dir.mkdir(parents=True, exist_ok=True)
    mission_path = run_dir / "mission.yaml"
    mission_path.write_text(mission_text)
    summary, error = None, None
    wall0 = time.perf_counter()
    with run_log(run_dir / "executive.log"):
        try:
            mission = load_mission(mission_path)
            outputs = Outputs(log_path=run_dir / "flight.mcap" if flight_log else None)
            summary = run_mission(mission, outputs=outputs, mission_path=mission_path).summary
        except Exception as exc:  # the run failed: that is the case's outcome, the campaign goes on
            error = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            logging.getLogger("executive").error("the run raised %s\n%s", error, traceback.format_exc())
    wall = time.perf_counter() - wall0
    written = summary if summary is not None else {"mission": mission_name, "truth_outcome": "error", "error": error}
    (run_dir / "summary.json").write_text(json.dumps(written, indent=2) + "\n")
    return case_row(campaign_name, mission_name, case, summary, error, wall, run_dir)
