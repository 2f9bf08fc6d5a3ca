"""`executive map`: a short survey flight over the takeoff patch that leaves a stored map behind.

The motion-capture estimator flies the vehicle (it needs the simulator's ground truth); the PTAM
estimator rides along on the same sensor batches, sees only camera frames, IMU and calibration,
builds the map (metric from its IMU-aided bootstrap) and saves it when the flight ends.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from estimators.base import Estimator, EstimatorContext, PoseEstimate, RealignResult
from estimators.ptam.estimator import PtamEstimator
from estimators.ptam.params import PtamParams
from hal.types import SensorBatch


class SurveyEstimator(Estimator):
    """The pilot's poses go to the executive; the mapper only listens."""

    description = "survey: a pilot estimator flies, the PTAM estimator maps from the same sensor batches"

    def __init__(self, pilot: Estimator, mapper: PtamEstimator) -> None:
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
    map_dir: Path
    keyframes: int
    points: int
    outcome: str


def survey_plan(mission, height_m: float, radius_m: float):
    """Take off over the start, visit a small square around it at the survey height, land."""
    from executive.mission.model import Plan, Waypoint

    x0, y0 = _start_xy(mission)
    corners = [(x0 + radius_m, y0), (x0 + radius_m, y0 + radius_m), (x0 - radius_m, y0 + radius_m),
               (x0 - radius_m, y0 - radius_m), (x0 + radius_m, y0 - radius_m), (x0, y0)]
    waypoints = tuple(Waypoint(xy_m=c, height_m=height_m) for c in corners)
    return Plan(takeoff_height_m=height_m, waypoints=waypoints, land=True, cruise_speed_m_s=0.3)


def _start_xy(mission) -> tuple[float, float]:
    params = mission.backend.params
    return tuple(getattr(params, "start_xy_m", (0.0, 0.0)))


def fly_survey(mission, out_dir: Path, height_m: float, radius_m: float, seed: int | None = None) -> SurveyResult:
    """Fly the survey on the mission's backend and world; the map is written to out_dir."""
    from estimators.mocap.estimator import MocapEstimator
    from executive.assembly import make_backend
    from executive.flight import executive_params, make_controller, waypoint_targets
    from executive.tick import Executive
    from executive.summary import outcome

    mission = dataclasses.replace(mission, mission=survey_plan(mission, height_m, radius_m))
    seed = mission.seed if seed is None else seed
    backend = make_backend(mission, "sim", seed)
    ptam_params = mission.estimator.params if mission.estimator.name == "ptam" else PtamParams()
    x0, y0 = _start_xy(mission)
    ptam_params = dataclasses.replace(ptam_params, map_path="", save_map_path=str(out_dir),
                                      start_xy_m=(x0, y0))
    calibration = backend.camera_calibration()
    pilot = MocapEstimator(None, EstimatorContext(mission.vehicle, seed, calibration, backend.evaluation_channel()))
    mapper = PtamEstimator(ptam_params, EstimatorContext(mission.vehicle, seed, calibration))
    estimator = SurveyEstimator(pilot, mapper)
    executive = Executive(backend, estimator, make_controller(mission), mission.vehicle, executive_params(mission),
                          waypoint_targets(mission))
    try:
        executive.run(mission.max_time_s)
    finally:
        estimator.close()
        backend.close()
    truth = backend.evaluation_channel().latest()
    snapshot = mapper.map_snapshot
    return SurveyResult(out_dir, snapshot.num_keyframes, snapshot.num_points,
                        outcome(executive.state, executive.degraded, truth.crashed))
