"""The `executive` command: thin argparse front end; heavy modules are imported per sub-command.

Known errors (bad mission files, unknown plugins, bad parameters) print one line on stderr
and exit 1; nothing below this module reads the wall clock.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence


def _cmd_plugins(args: argparse.Namespace) -> int:
    from executive import plugins

    failed = 0
    for info in plugins.listing():
        if info.error:
            failed += 1
            print(f"{info.kind:<10} {info.name:<8} FAILED to load ({info.target}): {info.error}")
        else:
            print(f"{info.kind:<10} {info.name:<8} {info.description}")
    return 1 if failed else 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from executive.mission.model import load_mission

    mission = load_mission(args.mission)
    print(f"{args.mission}: ok ({mission.name}: backend {mission.backend.name}, "
          f"estimator {mission.estimator.name}, controller {mission.controller.name}, "
          f"{len(mission.mission.waypoints)} waypoints)")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from executive.flight import fly

    return fly(args)


def _cmd_replay(args: argparse.Namespace) -> int:
    from pathlib import Path

    from executive.progress import Progress
    from executive.replay import replay

    with Progress("replay") as bar:
        report = replay(Path(args.log), args.estimator, progress=bar.update)
    verdict = "identical" if report.identical else "DIFFERENT"
    cut = f" (log truncated at step {report.steps_logged}: the run was killed)" if report.truncated else ""
    print(f"{args.log}: decision trace {verdict} over {report.steps_replayed} of {report.steps_logged} steps{cut}")
    if report.first_difference:
        print(f"  first difference: {report.first_difference}")
    return 0 if report.identical else 2


def _cmd_plot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from executive.plot import plot_log
    from executive.progress import Progress

    with Progress("plot") as bar:
        written = plot_log(Path(args.log), Path(args.out), progress=bar.update)
    for path in written:
        print(f"wrote {path}")
    return 0


def _cmd_graph(args: argparse.Namespace) -> int:
    from executive.graph import graph_command

    return graph_command(args.png)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="executive", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("plugins", help="list registered backends, estimators and controllers")
    p.set_defaults(func=_cmd_plugins)

    p = sub.add_parser("validate", help="check a mission file (exit 0, or 1 with a one-line error)")
    p.add_argument("mission")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("run", help="fly a mission (sim backend by default) and print a summary")
    p.add_argument("mission")
    p.add_argument("--backend", help="override the mission's backend plugin")
    p.add_argument("--estimator", help="override the mission's estimator plugin")
    p.add_argument("--seed", type=int, help="override the mission's seed")
    p.add_argument("--realtime", action="store_true", help="pace the simulator to the wall clock")
    p.add_argument("--out", default="out", help="directory for the summary, trajectories and flight log")
    p.add_argument("--log-frames", type=int, default=0, metavar="N",
                   help="also log every N-th camera frame (PNG) in the flight log; 0 logs none")
    p.add_argument("--rrd", metavar="FILE", help="rerun recording file (default DIR/flight.rrd)")
    p.add_argument("--rerun", choices=["spawn", "serve"], help="stream to a live rerun viewer instead of a file")
    p.add_argument("--no-rerun", action="store_true", help="write no rerun recording")
    p.add_argument("--dataset", metavar="DIR", help="also record camera, IMU and truth in the EuRoC layout")
    p.add_argument("--gcs", metavar="URL", help="MAVLink ground-station link, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--gcs-key-file", metavar="FILE",
                   help="the vehicle's MAVLink 2 signing key: 64 hex characters, or a passphrase")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("replay", help="re-run the decisions of a flight log and compare the traces")
    p.add_argument("log")
    p.add_argument("--estimator", help="re-run this estimator on the logged frames instead of its logged outputs")
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("plot", help="PNG figures of a flight log in the style of the paper")
    p.add_argument("log")
    p.add_argument("--out", default="out/plots", help="directory for the PNG files")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("graph", help="print the state diagram (mermaid) drawn from the live machine")
    p.add_argument("--png", help="also draw it to this PNG file")
    p.set_defaults(func=_cmd_graph)

    _add_map_and_estimate(sub)
    from executive import logtools
    from executive.campaign import cli as cli_campaign

    cli_campaign.add_parser(sub)
    logtools.add_parser(sub)
    from executive.plugins import add_command_parsers

    add_command_parsers(sub)
    return parser


def _add_map_and_estimate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("map", help="fly a short survey over the takeoff patch and store the estimator's map")
    p.add_argument("mission", help="mission file: its backend, world and start are surveyed")
    p.add_argument("--out", required=True, help="map directory to write (replaced atomically)")
    p.add_argument("--estimator", default="ptam", help="the map-building estimator (default ptam)")
    p.add_argument("--height-m", type=float, default=1.0, help="survey height above the ground")
    p.add_argument("--radius-m", type=float, default=0.6, help="half side of the surveyed square")
    p.add_argument("--seed", type=int, help="override the mission's seed")
    p.set_defaults(func=_cmd_map)

    p = sub.add_parser("estimate", help="run an estimator alone on a recorded EuRoC/ASL sequence")
    p.add_argument("--dataset", required=True, help="sequence directory (DIR/mav0/cam0/...)")
    p.add_argument("--out", required=True, help="TUM trajectory to write (tracked frames only)")
    p.add_argument("--estimator", default="ptam", help="the estimator (default ptam)")
    p.add_argument("--mission", help="take the estimator's parameters from this mission file")
    p.add_argument("--no-imu", action="store_true", help="ignore mav0/imu0 (vision only, scale unknown)")
    p.add_argument("--every", type=int, default=1, help="process every N-th frame")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--map", help="start from this stored map")
    p.add_argument("--save-map", help="write the final map to this directory")
    p.set_defaults(func=_cmd_estimate)


def _cmd_map(args: argparse.Namespace) -> int:
    from pathlib import Path

    from executive.mission.model import load_mission
    from executive.survey import fly_survey

    if args.height_m <= 0 or args.radius_m < 0:
        raise ValueError("--height-m must be > 0 and --radius-m >= 0")
    mission = load_mission(args.mission)
    if mission.backend.name != "sim":
        raise ValueError(f"{args.mission}: the survey needs the sim backend (ground truth flies the pilot), "
                         f"the mission names {mission.backend.name!r}")
    result = fly_survey(mission, Path(args.out), args.height_m, args.radius_m, args.seed, mapper_name=args.estimator)
    if result.map_dir is None:
        raise ValueError(f"the survey ({result.outcome}) built no map: bootstrap failed over this ground")
    print(f"map {result.map_dir}: {result.keyframes} keyframes, {result.points} points (survey {result.outcome})")
    return 0


def _cmd_estimate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from executive.estimate import estimate_dataset

    r = estimate_dataset(args.dataset, Path(args.out), args.estimator, args.mission, not args.no_imu, args.every,
                         args.seed, args.map, args.save_map)
    if r.poses == 0:
        raise ValueError(f"{args.dataset}: no pose: the estimator tracked none of the frames ({r.lost} lost)")
    scale = "metric (IMU)" if r.imu else "unknown scale (no IMU)"
    print(f"{r.out}: {r.poses} poses, {r.lost} frames lost (not written), {r.map.keyframes} keyframes, "
          f"{r.map.points} points, {scale}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    from executive.mission.schema import MissionError
    from executive.plugins import PluginError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MissionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except (PluginError, ValueError, OSError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
