"""Sub-commands of `executive` for the PTAM estimator: `map` (survey flight -> stored map) and
`estimate` (offline run over a recorded EuRoC/ASL sequence -> TUM trajectory).

Known errors print one line on stderr and return 1; heavy modules load inside the commands.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parsers(subparsers: argparse._SubParsersAction) -> None:
    """Add `map` and `estimate` to the executive's argparse sub-commands."""
    p = subparsers.add_parser("map", help="fly a short survey over the takeoff patch and store the PTAM map")
    p.add_argument("mission", help="mission file: its backend, world and start are surveyed")
    p.add_argument("--out", required=True, help="map directory to write (replaced atomically)")
    p.add_argument("--height-m", type=float, default=1.0, help="survey height above the ground")
    p.add_argument("--radius-m", type=float, default=0.6, help="half side of the surveyed square")
    p.add_argument("--seed", type=int, help="override the mission's seed")
    p.set_defaults(func=cmd_map)

    p = subparsers.add_parser("estimate", help="run the PTAM estimator on a recorded EuRoC/ASL sequence")
    p.add_argument("--dataset", required=True, help="sequence directory (DIR/mav0/cam0/...)")
    p.add_argument("--out", required=True, help="TUM trajectory to write (tracked frames only)")
    p.add_argument("--no-imu", action="store_true", help="ignore mav0/imu0 (vision only, scale unknown)")
    p.add_argument("--every", type=int, default=1, help="process every N-th frame")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--map", help="start from this stored map")
    p.add_argument("--save-map", help="write the final map to this directory")
    p.set_defaults(func=cmd_estimate)


def _fail(message: str) -> int:
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    return 1


def cmd_map(args: argparse.Namespace) -> int:
    from executive.mission.model import load_mission
    from executive.mission.schema import MissionError
    from executive.plugins import PluginError
    from estimators.ptam.store import MapStoreError
    from estimators.ptam.survey import fly_survey

    if args.height_m <= 0 or args.radius_m < 0:
        return _fail("--height-m must be > 0 and --radius-m >= 0")
    try:
        mission = load_mission(args.mission)
        if mission.backend.name != "sim":
            return _fail(f"{args.mission}: the survey needs the sim backend (ground truth flies the pilot), "
                         f"the mission names {mission.backend.name!r}")
        result = fly_survey(mission, Path(args.out), args.height_m, args.radius_m, args.seed)
    except (MissionError, PluginError, MapStoreError, ValueError, OSError) as exc:
        return _fail(str(exc))
    if result.keyframes == 0:
        return _fail(f"the survey ({result.outcome}) built no map: bootstrap failed over this ground")
    print(f"map {result.map_dir}: {result.keyframes} keyframes, {result.points} points (survey {result.outcome})")
    return 0


def cmd_estimate(args: argparse.Namespace) -> int:
    from estimators.base import EstimatorContext
    from estimators.ptam.dataset import DatasetError, batches, load_dataset
    from estimators.ptam.estimator import PtamEstimator
    from estimators.ptam.params import PtamParams
    from estimators.ptam.store import MapStoreError
    from executive.summary import tum_lines
    from hal.vehicle import VehicleParams

    if args.every < 1:
        return _fail("--every must be >= 1")
    try:
        dataset = load_dataset(args.dataset, use_imu=not args.no_imu)
        use_imu = bool(dataset.imu) and not args.no_imu
        params = PtamParams(use_imu=use_imu, ground_check=False, process_every_n_frames=args.every,
                            map_path=args.map or "", save_map_path=args.save_map or "")
        estimator = PtamEstimator(params, EstimatorContext(VehicleParams(), args.seed, dataset.calibration))
        rows, lost = [], 0
        try:
            for batch in batches(dataset):
                for pose in estimator.update(batch):
                    if pose.has_pose:
                        rows.append((pose.t_capture_s, pose.r_I, pose.R_IH))
                    else:
                        lost += 1
        finally:
            estimator.close()
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(tum_lines(rows))
    except (DatasetError, MapStoreError, ValueError, OSError) as exc:
        return _fail(str(exc))
    scale = "metric (IMU)" if use_imu else "unknown scale (no IMU)"
    print(f"{out}: {len(rows)} poses, {lost} frames lost (not written), {estimator.map_snapshot.num_keyframes} "
          f"keyframes, {estimator.map_snapshot.num_points} points, {scale}")
    return 0
