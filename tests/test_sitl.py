"""Simulation in the loop: whole missions on the sim backend with the motion-capture estimator, fixed seeds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from executive.flight import run_mission
from executive.mission.model import load_mission

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
PAPER_HOVER_RMS_M = (0.0289, 0.0302, 0.0186)  # paper Figure 12
PAPER_LOOP_RMS_M = (0.0995, 0.0748, 0.0423)  # paper Figure 16


def fly(name: str, estimator_params: dict | None = None, **plan):
    mission = load_mission(MISSIONS / name)
    if estimator_params:
        mission = dataclasses.replace(mission, estimator=dataclasses.replace(
            mission.estimator, params=dataclasses.replace(mission.estimator.params, **estimator_params)))
    if plan:
        mission = dataclasses.replace(mission, mission=dataclasses.replace(mission.mission, **plan))
    return run_mission(mission)


def entered(summary: dict) -> list[str]:
    return [state for _, state in summary["states"]]


def test_emav_takes_off_passes_the_window_and_lands():
    s = fly("emav_window.yaml").summary
    assert s["outcome"] == "landed", s["transitions"]
    assert s["window_passed"] is True
    assert entered(s)[:4] == ["preflight", "takeoff", "acquire", "flight_hover"]
    assert s["realign_count"] >= 3
    assert not any(e.startswith("crash") for _, e in s["events"])


def test_hover_60s_holds_the_papers_rms_or_better():
    """Disturbances: gusts 0.3 m/s std (1.5 s), mocap noise 2 mm, 80.6 ms delay, 10-40 Hz pose rate."""
    result = fly("hover_60s.yaml")
    s = result.summary
    assert s["outcome"] == "landed"
    for key in ("phases", "truth_phases"):
        hover = s[key]["flight_waypoint"]
        assert hover["samples"] > 900  # ~60 s of dwell
        for axis, paper in zip(("x_rms_m", "y_rms_m", "z_rms_m"), PAPER_HOVER_RMS_M):
            assert hover[axis] <= paper, (key, axis, hover[axis])


def test_a_tracking_loss_goes_through_safe_thrust_and_recovers():
    s = fly("hover_60s.yaml", estimator_params={"outages_s": ((25.0, 1.5),)}).summary
    states = entered(s)
    i = states.index("safethrust")
    assert states[i + 1] == "flight_hover"
    assert s["outcome"] == "landed"


def test_a_long_tracking_loss_ends_in_a_blind_landing_not_a_crash():
    s = fly("hover_60s.yaml", estimator_params={"outages_s": ((25.0, 60.0),)}).summary
    states = entered(s)
    assert states[-3:] == ["safethrust", "blindland", "landed"]
    assert s["outcome"] == "safe_landed"
    assert not any(e.startswith("crash") for _, e in s["events"])
