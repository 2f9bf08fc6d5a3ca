"""Builds what a mission names: the plugins (backend, estimator, controller) and the executive's parameters.

No executive code names a plugin: they are looked up by the names in the mission or on the command line.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from estimators.base import Estimator, EstimatorContext
from executive import plugins
from executive.controller import PositionController
from executive.estimator_faults import FaultyEstimator
from executive.mission.geometry import vehicle_radius_m
from executive.mission.model import Mission
from executive.params import ExecutiveParams, WaypointTarget
from hal.backend import NotSupported, VehicleBackend


def _params_for(mission: Mission, kind: str, name: str, cls: type):
    """The mission's parameters when it chose this plugin, else what the plugin adopts of the mission's
    choice (a protocol backend takes a sim mission's world), else the plugin's defaults."""
    section = getattr(mission, kind)
    if section.name == name:
        return section.params
    adopted = cls.adopt_params(section.params) if hasattr(cls, "adopt_params") else None
    if adopted is not None:
        return adopted
    params_cls = getattr(cls, "Params", None)
    return params_cls() if params_cls is not None else None


def make_backend(mission: Mission, name: str | None = None, seed: int | None = None) -> VehicleBackend:
    name = name or mission.backend.name
    cls = plugins.load("backend", name)
    params = _params_for(mission, "backend", name, cls)
    return cls(params, mission.vehicle, mission.world, mission.seed if seed is None else seed)


def make_estimator(mission: Mission, backend: VehicleBackend, name: str | None = None,
                   seed: int | None = None) -> Estimator:
    name = name or mission.estimator.name
    cls = plugins.load("estimator", name)
    evaluation = None
    if getattr(cls, "needs_evaluation_channel", False):
        try:
            evaluation = backend.evaluation_channel()
        except NotSupported as exc:
            raise plugins.PluginError(f"estimator {name!r} needs ground truth: {exc}") from None
    start = backend.start_pose()
    context = EstimatorContext(vehicle=mission.vehicle, seed=mission.seed if seed is None else seed,
                               calibration=backend.camera_calibration(), evaluation=evaluation,
                               live=not backend.clock().simulated, start_xy_m=None if start is None else start[0],
                               start_yaw_rad=None if start is None else start[1])
    estimator = cls(_params_for(mission, "estimator", name, cls), context)
    return FaultyEstimator(estimator, mission.estimator_faults) if mission.estimator_faults else estimator


def make_controller(mission: Mission) -> PositionController:
    cls = plugins.load("controller", mission.controller.name)
    params = mission.controller.params
    kwargs = dataclasses.asdict(params) if params is not None else {}
    return cls(mission.vehicle, **kwargs)


def executive_params(mission: Mission) -> ExecutiveParams:
    return ExecutiveParams(takeoff_height_m=mission.mission.takeoff_height_m, takeoff=mission.takeoff,
                           hover=mission.hover, realign=mission.realign, land=mission.land,
                           safe_thrust=mission.safe_thrust, failsafe=mission.failsafe,
                           geofence=mission.geofence, land_at_end=mission.mission.land,
                           cruise_speed_m_s=mission.mission.cruise_speed_m_s, world=mission.world,
                           vehicle_radius_m=vehicle_radius_m(mission))


def waypoint_targets(mission: Mission) -> list[WaypointTarget]:
    return [WaypointTarget(r_I=np.array([w.xy_m[0], w.xy_m[1], -w.height_m]), acceptance_rms_m=w.acceptance_rms_m,
                           dwell_s=w.dwell_s, timeout_s=w.timeout_s) for w in mission.mission.waypoints]
