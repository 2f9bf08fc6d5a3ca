"""The shipped missions as the backend, recording and closed-loop tests fly them: with the motion-capture
estimator, the reference. The missions themselves fly the visual estimator (ptam); its whole-mission tests
are in test_ptam.py and the campaigns."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from executive import plugins
from executive.mission.model import Mission, load_mission
from executive.mission.schema import PluginSection

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def with_mocap(mission: Mission) -> Mission:
    """The mission with the motion-capture estimator at its default parameters (the mission's own when it has it)."""
    if mission.estimator.name == "mocap":
        return mission
    return dataclasses.replace(mission, estimator=PluginSection("mocap", plugins.load("estimator", "mocap").Params()))


def mocap_mission(path: str | Path) -> Mission:
    """A mission file (a shipped one by default location) loaded and flown with motion capture."""
    path = Path(path)
    return with_mocap(load_mission(path if path.is_absolute() or path.exists() else MISSIONS / path))
