"""`executive map`: a short survey flight over the takeoff patch that leaves a stored map behind.

A pilot estimator flies the vehicle (motion capture by default: it needs the simulator's ground
truth); the map-building estimator (any with `builds_maps`, `ptam` by default) rides along on the
same sensor batches, sees only camera frames, IMU and calibration, and its map is stored at the end.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from estimators.base import Estimator, PoseEstimate, RealignResult
from executive import plugins
from executive.assembly import executive_params, make_backend, make_controller, make_estimator, waypoint_targets
from executive.mission.model import Mission, Plan, Waypoint
from executive.summary import outcome
from executive.tick import Executive
from hal.types import SensorBatch


class SurveyEstimator(Estimator):
    """The pilot's poses go to the executive; the mapper only listens."""

    description = "survey: a pilot estimator flies, a map-building estimator maps from the same sensor batches"

    def __init__(self, pilot: Estimator, mapper: Estimator) -> None:
        self.pilot = pilot
        self.mapper = mapper
        self.mapper_poses: list[PoseEstimate] = []

    def update(self, batch: SensorBatch) -> list[PoseEstimate]:
        self.mapper_poses.extend(self.mapper.update(batch))
        return self.pilot.update(batch)

    def realign(self) -> RealignResult:
        self.mapper.realign()
        return self.pilot.realign()

    def close(self) -> None:
        self.pilot.close()
        self.mapper.close()


@dataclass(frozen=True)
class SurveyResult:
    map_dir: Path | None  # None: no map was built, so none was stored
    keyframes: int
    points: int
    outcome: str


def survey_plan(mission: Mission, height_m: float, radius_m: float) -> Plan:
    """Take off over the start, visit a small square around it at the survey height, land."""
    x0, y0 = _start_xy(mission)
    corners = [(x0 + radius_m, y0), (x0 + radius_m, y0 + radius_m), (x0 - radius_m, y0 + radius_m),
               (x0 - radius_m, y0 - radius_m), (x0 + radius_m, y0 - radius_m), (x0, y0)]
    waypoints = tuple(Waypoint(xy_m=c, height_m=height_m) for c in corners)
    return Plan(takeoff_height_m=height_m, waypoints=waypoints, land=True, cruise_speed_m_s=0.3)


def _start_xy(mission: Mission) -> tuple[float, float]:
    params = mission.backend.params
    return tuple(getattr(params, "start_xy_m", (0.0, 0.0)))


def fly_survey(mission: Mission, out_dir: Path, height_m: float, radius_m: float, seed: int | None = None,
               mapper_name: str = "ptam", pilot_name: str = "mocap", observers: list | None = None) -> SurveyResult:
    """Fly the survey on the mission's backend and world; the mapper's map is written to out_dir. `observers` see
    every step (the console's state changes and progress bar)."""
    if not getattr(plugins.load("estimator", mapper_name), "builds_maps", False):
        raise ValueError(f"estimator {mapper_name!r} builds no map to store")
    mission = dataclasses.replace(mission, mission=survey_plan(mission, height_m, radius_m))
    seed = mission.seed if seed is None else seed
    backend = make_backend(mission, "sim", seed)
    pilot = make_estimator(mission, backend, pilot_name, seed)
    mapper = make_estimator(mission, backend, mapper_name, seed)
    estimator = SurveyEstimator(pilot, mapper)
    executive = Executive(backend, estimator, make_controller(mission), mission.vehicle, executive_params(mission),
                          waypoint_targets(mission), observers=observers)
    try:
        executive.run(mission.max_time_s)
        info = mapper.map_info()
        map_dir = mapper.save_map(out_dir) if info.keyframes else None
    finally:
        estimator.close()
        backend.close()
    truth = backend.evaluation_channel().latest()
    return SurveyResult(map_dir, info.keyframes, info.points,
                        outcome(executive.state, executive.ctx.progress.degraded, truth.crashed))
