"""The mission file's model: vehicle, plugins (backend, estimator, controller), world and plan.

Units are in the key names (`_m`, `_s`, `_hz`). Heights are metres above the ground;
positions in the inertial frame I have z pointing down, as in the paper.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from pathlib import Path

from executive import plugins
from executive.estimator_faults import MAX_ESTIMATOR_FAULTS, EstimatorFault
from executive.health import Geofence
from executive.params import (FailsafeParams, HoverParams, LandParams, RealignParams, SafeThrustParams,
                              TakeoffParams)
from executive.mission.geometry import check_geometry
from executive.mission.schema import PluginSection, load_file, load_text
from hal.ranges import above, check_ranges, closed
from hal.vehicle import VehicleParams
from hal.world import World


@dataclass(frozen=True)
class Waypoint:
    """A place to fly to and hover at until the position error is small enough."""

    xy_m: tuple[float, float]
    height_m: float
    acceptance_rms_m: float = 0.10  # paper: absolute RMS error below 10 cm
    dwell_s: float = 0.0
    timeout_s: float = 30.0

    def validate(self) -> None:
        check_ranges(self, WAYPOINT_RANGES)


WAYPOINT_RANGES = {
    "xy_m": closed(-1000.0, 1000.0),
    "height_m": closed(0.3, 100.0),  # the estimators see the ground from 0.15 m; the vehicle's sphere is 0.3 m
    "acceptance_rms_m": above(0.0, 10.0),
    "dwell_s": closed(0.0, 86400.0),
    "timeout_s": above(0.0, 86400.0),
}


@dataclass(frozen=True)
class Plan:
    """What to fly: take off to a height, visit waypoints, land."""

    takeoff_height_m: float = 1.0
    waypoints: tuple[Waypoint, ...] = ()
    land: bool = True
    cruise_speed_m_s: float = 0.5  # the setpoint moves along each leg at this speed; 0 steps (paper)

    def validate(self) -> None:
        check_ranges(self, PLAN_RANGES)


PLAN_RANGES = {"takeoff_height_m": closed(0.3, 100.0), "cruise_speed_m_s": closed(0.0, 10.0)}


@dataclass(frozen=True)
class Mission:
    """A whole mission file."""

    name: str
    seed: int = 0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    backend: PluginSection = field(default_factory=lambda: PluginSection("sim"))
    estimator: PluginSection = field(default_factory=lambda: PluginSection("mocap"))
    controller: PluginSection = field(default_factory=lambda: PluginSection("lqg"))
    world: World = field(default_factory=World)
    mission: Plan = field(default_factory=Plan)
    takeoff: TakeoffParams = field(default_factory=TakeoffParams)
    hover: HoverParams = field(default_factory=HoverParams)
    realign: RealignParams = field(default_factory=RealignParams)
    land: LandParams = field(default_factory=LandParams)
    safe_thrust: SafeThrustParams = field(default_factory=SafeThrustParams)
    failsafe: FailsafeParams = field(default_factory=FailsafeParams)
    geofence: Geofence = field(default_factory=Geofence)
    max_time_s: float = 300.0
    estimator_faults: tuple[EstimatorFault, ...] = ()  # applied around the estimator (executive/estimator_faults.py)

    def validate(self) -> None:
        """Ranges, then the geometry check (every waypoint and leg inside the geofence and clear of walls)."""
        check_ranges(self, MISSION_RANGES)
        if len(self.estimator_faults) > MAX_ESTIMATOR_FAULTS:
            raise ValueError(f"estimator_faults: at most {MAX_ESTIMATOR_FAULTS} faults, got {len(self.estimator_faults)}")
        check_geometry(self)


MISSION_RANGES = {
    "seed": closed(0, 10 ** 9),  # numpy and pycolmap's RANSAC (a C int, seed + attempts) accept it
    "max_time_s": above(0.0, 86400.0),
}


@functools.lru_cache(maxsize=None)
def resolve(section: str, name: str) -> type:
    """Plugin lookup for the loader: the mission key names the plugin kind (entry points read once)."""
    return plugins.load(section, name)


def load_mission(path: str | Path) -> Mission:
    """Parse and validate a mission file; raises MissionError naming file, line, column and key."""
    return _with_plugin_defaults(load_file(path, Mission, resolve))


def load_mission_text(text: str, file: str, base_dir: Path) -> Mission:
    """The same from text (a flight log embeds its mission file)."""
    return _with_plugin_defaults(load_text(text, file, Mission, resolve, base_dir))


def _with_plugin_defaults(mission: Mission) -> Mission:
    """Fill in the parameters of plugins the file chose without giving any."""
    for section in ("backend", "estimator", "controller"):
        chosen: PluginSection = getattr(mission, section)
        params_cls = getattr(resolve(section, chosen.name), "Params", None)
        if chosen.params is None and params_cls is not None:
            mission = replace(mission, **{section: PluginSection(chosen.name, params_cls())})
    return mission
