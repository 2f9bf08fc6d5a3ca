"""Whole missions with the motion-capture estimator: sim seconds per wall second (target >= 50x, one core).

Last line: one JSON object with keys benchmark, missions {name: {sim_time_s, wall_time_s,
realtime_factor, outcome}}, median_realtime_factor, target_realtime_factor.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

import cv2

from executive.flight import run_mission
from executive.mission.model import load_mission

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def main() -> None:
    cv2.setNumThreads(1)
    names = sys.argv[1:] or ["emav_window.yaml", "hover_60s.yaml", "rect_loop.yaml"]
    results = {}
    for name in names:
        s = run_mission(load_mission(MISSIONS / name)).summary
        results[name] = {k: s[k] for k in ("sim_time_s", "wall_time_s", "realtime_factor", "outcome")}
        print(f"{name:<20} {s['outcome']:<12} {s['sim_time_s']:7.1f} s sim in {s['wall_time_s']:6.2f} s wall: "
              f"{s['realtime_factor']}x")
    median = statistics.median(r["realtime_factor"] for r in results.values())
    print(json.dumps({"benchmark": "mission_speed", "missions": results, "median_realtime_factor": median,
                      "target_realtime_factor": 50.0}))


if __name__ == "__main__":
    main()
