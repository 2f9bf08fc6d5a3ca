"""`executive estimate`: run an estimator alone over a recorded EuRoC / ASL sequence, write a TUM trajectory.

Any estimator that needs no ground truth works; its parameters come from a mission file that names it
(`--mission`), else its defaults. A dataset does not start on the ground, so no ground check applies.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from estimators.base import Estimator, EstimatorContext, MapInfo
from executive import plugins
from executive.euroc import batches, load_dataset
from executive.progress import tracking_change
from executive.summary import tum_lines
from hal.vehicle import VehicleParams


@dataclass(frozen=True)
class EstimateResult:
    out: Path
    poses: int  # frames with a pose, written
    lost: int  # frames without one, not written
    map: MapInfo
    imu: bool  # the IMU was used (metric scale)
    known_height: bool = False  # a known start height gave the scale


def build_estimator(name: str, mission_path: str | None, calibration, seed: int, has_imu: bool,
                    known_height_m: float | None = None) -> Estimator:
    """The named estimator with the mission's parameters for it (or its defaults), on an offline context;
    `known_height_m` (camera height at the first bootstrap frame) gives a vision-only run its metric scale."""
    cls = plugins.load("estimator", name)
    if getattr(cls, "needs_evaluation_channel", False):
        raise ValueError(f"estimator {name!r} needs ground truth, which a recorded dataset cannot give")
    params, vehicle = None, VehicleParams()
    if mission_path:
        from executive.mission.model import load_mission

        mission = load_mission(mission_path)
        vehicle = mission.vehicle
        params = mission.estimator.params if mission.estimator.name == name else None
    if params is None and getattr(cls, "Params", None) is not None:
        params = cls.Params()
    if known_height_m is not None:
        if params is None or "known_height_m" not in {f.name for f in dataclasses.fields(params)}:
            raise ValueError(f"--known-height-m: estimator {name!r} takes no known height")
        if not 0.0 < known_height_m <= 100.0:
            raise ValueError(f"--known-height-m: {known_height_m} is not a height in (0, 100] m")
        params = dataclasses.replace(params, known_height_m=known_height_m)
    context = EstimatorContext(vehicle=vehicle, seed=seed, calibration=calibration, has_imu=has_imu,
                               starts_on_ground=False)
    return cls(params, context)


def estimate_dataset(dataset_dir: str, out: Path, name: str = "ptam", mission_path: str | None = None,
                     use_imu: bool = True, every: int = 1, seed: int = 0, map_dir: str | None = None,
                     save_map_dir: str | None = None, progress=None, known_height_m: float | None = None
                     ) -> EstimateResult:
    """Feed every `every`-th image (and all IMU samples) to the estimator; write its poses. `progress(done, total)`
    is called per image; each change of the tracking quality is one console line."""
    if every < 1:
        raise ValueError("--every must be >= 1")
    dataset = load_dataset(dataset_dir, use_imu=use_imu)
    imu = bool(dataset.imu) and use_imu
    estimator = build_estimator(name, mission_path, dataset.calibration, seed, imu, known_height_m)
    rows, lost, quality = [], 0, None
    try:
        if map_dir:
            estimator.load_map(Path(map_dir))
        for i, batch in enumerate(batches(dataset)):
            if i % every:
                batch = dataclasses.replace(batch, frames=())
            for pose in estimator.update(batch):
                if pose.quality.value != quality:
                    tracking_change(pose.t_capture_s, quality, pose.quality.value)
                    quality = pose.quality.value
                if pose.has_pose:
                    rows.append((pose.t_capture_s, pose.r_I, pose.R_IH))
                else:
                    lost += 1
            if progress is not None:
                progress(i + 1, len(dataset.image_paths))
        info = estimator.map_info()
        if save_map_dir and info.keyframes:
            estimator.save_map(Path(save_map_dir))
    finally:
        estimator.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(tum_lines(rows))
    return EstimateResult(out, len(rows), lost, info, imu, known_height_m is not None)
