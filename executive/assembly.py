"""Builds the plugins a mission names (backend, estimator, controller); no executive code names a plugin."""

from __future__ import annotations

from executive import plugins
from executive.estimator_faults import FaultyEstimator
from executive.mission.model import Mission
from estimators.base import Estimator, EstimatorContext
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
    context = EstimatorContext(vehicle=mission.vehicle, seed=mission.seed if seed is None else seed,
                               calibration=backend.camera_calibration(), evaluation=evaluation,
                               live=not backend.clock().simulated)
    estimator = cls(_params_for(mission, "estimator", name, cls), context)
    return FaultyEstimator(estimator, mission.estimator_faults) if mission.estimator_faults else estimator
