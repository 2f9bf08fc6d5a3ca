"""The `executive` command: thin argparse front end; heavy modules are imported per sub-command.

One error path: bad arguments, mission files, plugins, parameters, paths and links print one line
`error: ...` on stderr and exit 1, before anything flies (every output path is checked first; a run
that fails to start removes the folders it created). Exit 0: done (landed, identical); 2: flown but
not landed, or a replay that differs; 130: interrupted. Nothing below this module reads the wall clock.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Sequence


class UsageError(Exception):
    """A command line argparse refused: reported like every other error."""


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Descriptions as written; each option's default shown unless it has none (None, False, suppressed)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if default is None or default is False or default == argparse.SUPPRESS or "%(default)" in text \
                or not action.option_strings:
            return text
        return text + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # argparse's own exits with the usage text and code 2
        raise UsageError(message)


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


# -- checks before anything flies ---------------------------------------------------------------------------
def _nearest_existing(path: Path) -> Path:
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _check_can_create_in(folder: Path, option: str, path: str) -> None:
    if not folder.is_dir():
        raise ValueError(f"{option} {path}: {folder} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise ValueError(f"{option} {path}: cannot write in {folder} ({exc.strerror or exc})") from None


def writable_dir(path: str, option: str) -> Path:
    """An output folder: an existing writable one or one that can be made; ValueError naming the option."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{option} {path}: is a file, not a directory")
    _check_can_create_in(_nearest_existing(folder), option, path)
    return folder


def replaceable_dir(path: str, option: str) -> Path:
    """An output folder written beside itself and swapped in whole (a stored map): its parent takes the new one."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{option} {path}: is a file, not a directory")
    _check_can_create_in(_nearest_existing(folder.absolute().parent), option, path)
    return folder


def writable_file(path: str, option: str) -> Path:
    """An output file that can be written (its folder made if missing); ValueError naming the option."""
    file = Path(path)
    if file.is_dir():
        raise ValueError(f"{option} {path}: is a directory, not a file")
    _check_can_create_in(_nearest_existing(file.parent), option, path)
    return file


def flight_log(path: str) -> Path:
    """A flight log to read: a file that starts with the MCAP magic; ValueError otherwise."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import InvalidMagic
    from mcap.stream_reader import read_magic

    log = Path(path)
    if log.is_dir():
        raise ValueError(f"{path}: not an MCAP flight log (a directory)")
    try:
        with log.open("rb") as f:
            read_magic(ReadDataStream(f))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the flight log ({exc.strerror or exc})") from None
    except (InvalidMagic, EOFError, ValueError):
        raise ValueError(f"{path}: not an MCAP flight log") from None
    return log


def _check_run(args: argparse.Namespace) -> list[Path]:
    """Every output and link of `executive run`, before flying; the folders the run will create."""
    from executive.gcs import LINK_SCHEMES
    from hal.backend import HalError
    from hal.wire.mavlink_signing import default_state_path, key_from_file
    from hal.wire.mavlink_transport import parse_url

    outputs = [writable_dir(args.out, "--out")]
    if args.rrd:
        outputs.append(writable_file(args.rrd, "--rrd").parent)
    if args.dataset:
        outputs.append(writable_dir(args.dataset, "--dataset"))
    if args.rerun_bind is not None and args.rerun != "serve":
        raise ValueError("--rerun-bind: only with --rerun serve")
    if args.rerun == "serve":
        _check_can_listen(args.rerun_bind or "127.0.0.1:9876", "--rerun serve")
    if args.gcs_key_file and not args.gcs:
        raise ValueError("--gcs-key-file: only with --gcs URL")
    if args.gcs:
        try:
            parse_url(args.gcs, LINK_SCHEMES)
        except HalError as exc:
            raise ValueError(f"--gcs: {exc}") from None
        if not args.gcs_key_file:
            raise ValueError("--gcs: a ground-station link needs a signing key (--gcs-key-file FILE)")
        state = default_state_path(key_from_file(args.gcs_key_file))
        writable_file(str(state), "signing state")
    return [folder for folder in (_first_missing(p) for p in outputs) if folder is not None]


def _check_can_listen(address: str, option: str) -> None:
    """HOST:PORT is free to listen on (the rerun server would otherwise fail silently in its own thread)."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{option} {address}: expected HOST:PORT with a port 1..65535")
    try:
        family = socket.getaddrinfo(host.strip("[]"), int(port), type=socket.SOCK_STREAM)[0][0]
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind((host.strip("[]"), int(port)))
    except OSError as exc:
        raise ValueError(f"{option} {address}: cannot listen there ({exc.strerror or exc})") from None


def _first_missing(folder: Path) -> Path | None:
    """The outermost folder of `folder`'s path that does not exist yet (None: it exists)."""
    missing = None
    for candidate in [folder.absolute(), *folder.absolute().parents]:
        if candidate.exists():
            break
        missing = candidate
    return missing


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

    mission = load_mission(_mission_file(args))
    print(f"{args.mission}: ok ({mission.name}: backend {mission.backend.name}, "
          f"estimator {mission.estimator.name}, controller {mission.controller.name}, "
          f"{len(mission.mission.waypoints)} waypoints)")
    return 0


def _mission_file(args: argparse.Namespace) -> str:
    """The mission file a command names: a path, or the name of a shipped mission (`emav_window`)."""
    from executive.mission.shipped import mission_file

    args.mission = str(mission_file(args.mission))
    return args.mission


def _cmd_run(args: argparse.Namespace) -> int:
    from executive.flight import fly

    _mission_file(args)
    created = _check_run(args)
    try:
        return fly(args)
    except KNOWN_ERRORS:
        for folder in created:  # the run never flew: leave no empty (or half-started) output folder
            shutil.rmtree(folder, ignore_errors=True)
        raise


def _cmd_replay(args: argparse.Namespace) -> int:
    from executive.progress import Progress
    from executive.replay import replay

    log = flight_log(args.log)
    with Progress("replay", unit="step") as bar:
        report = replay(log, args.estimator, progress=bar.update)
    verdict = "identical" if report.identical else "DIFFERENT"
    cut = f" (log truncated at step {report.steps_logged}: the run was killed)" if report.truncated else ""
    print(f"{args.log}: decision trace {verdict} over {report.steps_replayed} of {report.steps_logged} steps{cut}")
    if report.first_difference:
        print(f"  first difference: {report.first_difference}")
    return 0 if report.identical else 2


def _cmd_plot(args: argparse.Namespace) -> int:
    from executive.plot import plot_log
    from executive.progress import Progress

    log, out = flight_log(args.log), writable_dir(args.out, "--out")
    with Progress("plot", unit="figure") as bar:
        written = plot_log(log, out, progress=bar.update)
    for path in written:
        print(f"wrote {path}")
    return 0


def _cmd_graph(args: argparse.Namespace) -> int:
    from executive.graph import graph_command

    if args.png:
        from executive.graph import png_path

        writable_file(str(png_path(args.png)), "--png")
    return graph_command(args.png)


DESCRIPTION = """Mission executive for GPS-denied micro aerial vehicles (Weiss, Scaramuzza, Siegwart 2011): a state
machine flies the mission, a monocular-SLAM or motion-capture estimator gives the pose, an LQG/LTR controller
holds position, through a HAL (sim, asctec, mavlink)."""

EPILOG = """examples:
  executive run emav_window                 fly a shipped mission in simulation (or give a mission file)
  executive run missions/rect_loop.yaml --estimator ptam --out out/loop
  executive plot out/flight.mcap --out out/plots
  executive replay out/flight.mcap          re-run the decisions of a flight log
  executive COMMAND --help                  the options of one command

exit codes: 0 done (landed, identical, written); 1 error, nothing flown; 2 flown but not landed, or a replay
that differs; 130 interrupted (Ctrl-C)."""


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("mav-executive")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def _add_verbosity(parser: argparse.ArgumentParser, default) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", action="count", default=default,
                       help="more on the console: -v every INFO line of the package's loggers, -vv DEBUG")
    group.add_argument("-q", "--quiet", action="store_true", default=default,
                       help="errors only on the console: no state changes, no progress bars")


def _finish_subparsers(parser: argparse.ArgumentParser) -> None:
    """Every sub-command (nested ones too) takes -v / -q after its name and describes itself with its help."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, child in action.choices.items():
                child.description = child.description or helps.get(name)
                _add_verbosity(child, argparse.SUPPRESS)
                _finish_subparsers(child)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="executive", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    _add_verbosity(parser, None)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", title="commands")

    p = sub.add_parser("plugins", help="list registered backends, estimators and controllers")
    p.set_defaults(func=_cmd_plugins)

    p = sub.add_parser("validate", help="check a mission file (exit 0, or 1 with a one-line error)")
    p.add_argument("mission", help="mission file, or the name of a shipped mission")
    p.set_defaults(func=_cmd_validate)

    _add_run(sub)

    p = sub.add_parser("replay", help="re-run the decisions of a flight log and compare the traces")
    p.add_argument("log")
    p.add_argument("--estimator", help="re-run this estimator on the logged frames instead of its logged outputs")
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("plot", help="PNG figures of a flight log in the style of the paper")
    p.add_argument("log")
    p.add_argument("--out", default="out/plots", help="directory for the PNG files")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("graph", help="print the state diagram (mermaid) drawn from the live machine")
    p.add_argument("--png", metavar="FILE", help="also draw it to this PNG file (an existing directory: "
                   "DIR/state_machine.png); needs graphviz's dot")
    p.set_defaults(func=_cmd_graph)

    _add_map_and_estimate(sub)
    from executive import logtools
    from executive.campaign import cli as cli_campaign

    cli_campaign.add_parser(sub)
    logtools.add_parser(sub)
    from executive.plugins import add_command_parsers

    add_command_parsers(sub)
    _finish_subparsers(parser)
    return parser


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="fly a mission (sim backend by default) and print a summary")
    p.add_argument("mission", help="mission file, or the name of a shipped mission (emav_window, hover_60s, rect_loop)")
    p.add_argument("--backend", help="override the mission's backend plugin")
    p.add_argument("--estimator", help="override the mission's estimator plugin")
    p.add_argument("--seed", type=int, help="override the mission's seed")
    p.add_argument("--realtime", action="store_true", help="pace the simulator to the wall clock")
    p.add_argument("--out", default="out", help="directory for the summary, trajectories and flight log")
    p.add_argument("--log-frames", type=_non_negative_int, default=0, metavar="N",
                   help="also log every N-th camera frame (PNG) in the flight log; 0 logs none")
    rerun = p.add_mutually_exclusive_group()
    rerun.add_argument("--rrd", metavar="FILE", help="rerun recording file (default: OUT/flight.rrd)")
    rerun.add_argument("--rerun", choices=["spawn", "serve"], help="stream to a live rerun viewer instead of a file")
    rerun.add_argument("--no-rerun", action="store_true", help="write no rerun recording")
    p.add_argument("--rerun-bind", metavar="HOST:PORT",
                   help="where --rerun serve listens (default 127.0.0.1:9876; 0.0.0.0:9876 opens it to the network)")
    p.add_argument("--dataset", metavar="DIR", help="also record camera, IMU and truth in the EuRoC layout")
    p.add_argument("--gcs", metavar="URL", help="MAVLink ground-station link: udpout:HOST:PORT (e.g. "
                   "udpout:127.0.0.1:14550; beyond loopback add ?bind=ADDR), udpin:HOST:PORT, tcp:HOST:PORT, "
                   "serial:DEVICE[,BAUD]")
    p.add_argument("--gcs-key-file", metavar="FILE",
                   help="the vehicle's MAVLink 2 signing key: 64 hex characters, or a passphrase (>= 16 characters)")
    p.set_defaults(func=_cmd_run)


def _add_map_and_estimate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("map", help="fly a short survey over the takeoff patch and store the estimator's map")
    p.add_argument("mission", help="mission file (or shipped mission name): its backend, world and start are surveyed")
    p.add_argument("--out", required=True, help="map directory to write (replaced atomically)")
    p.add_argument("--estimator", default="ptam", help="the map-building estimator")
    p.add_argument("--height-m", type=float, default=1.0, help="survey height above the ground")
    p.add_argument("--radius-m", type=float, default=0.6, help="half side of the surveyed square")
    p.add_argument("--seed", type=int, help="override the mission's seed")
    p.set_defaults(func=_cmd_map)

    p = sub.add_parser("estimate", help="run an estimator alone on a recorded EuRoC/ASL sequence")
    p.add_argument("--dataset", required=True, help="sequence directory (DIR/mav0/cam0/...)")
    p.add_argument("--out", required=True, help="TUM trajectory to write (tracked frames only)")
    p.add_argument("--estimator", default="ptam", help="the estimator")
    p.add_argument("--mission", help="take the estimator's parameters from this mission file")
    p.add_argument("--no-imu", action="store_true", help="ignore mav0/imu0 (vision only, scale unknown)")
    p.add_argument("--known-height-m", type=float, metavar="M",
                   help="camera height above the ground at the first bootstrap frame: metric scale without an IMU")
    p.add_argument("--every", type=int, default=1, help="process every N-th frame")
    p.add_argument("--seed", type=int, default=0, help="the estimator's random seed")
    p.add_argument("--map", help="start from this stored map")
    p.add_argument("--save-map", help="write the final map to this directory")
    p.set_defaults(func=_cmd_estimate)


def _cmd_map(args: argparse.Namespace) -> int:
    from executive.mission.model import load_mission
    from executive.survey import fly_survey, survey_plan

    if args.height_m <= 0 or args.radius_m < 0:
        raise ValueError("--height-m must be > 0 and --radius-m >= 0")
    replaceable_dir(args.out, "--out")
    mission = load_mission(_mission_file(args))
    if mission.backend.name != "sim":
        raise ValueError(f"{args.mission}: the survey needs the sim backend (ground truth flies the pilot), "
                         f"the mission names {mission.backend.name!r}")
    from executive.progress import FlightProgress, StateChangeLog

    with FlightProgress(f"map {mission.name}", len(survey_plan(mission, args.height_m, args.radius_m).waypoints)) \
            as bar:
        result = fly_survey(mission, Path(args.out), args.height_m, args.radius_m, args.seed,
                            mapper_name=args.estimator, observers=[StateChangeLog(), bar])
    if result.map_dir is None:
        raise ValueError(f"the survey ({result.outcome}) built no map: bootstrap failed over this ground")
    print(f"map {result.map_dir}: {result.keyframes} keyframes, {result.points} points (survey {result.outcome})")
    return 0


def _cmd_estimate(args: argparse.Namespace) -> int:
    from executive.estimate import estimate_dataset

    writable_file(args.out, "--out")
    if args.mission:
        _mission_file(args)
    if args.save_map:
        replaceable_dir(args.save_map, "--save-map")
    from executive.progress import Progress

    with Progress("estimate", unit="frame") as bar:
        r = estimate_dataset(args.dataset, Path(args.out), args.estimator, args.mission, not args.no_imu, args.every,
                             args.seed, args.map, args.save_map, progress=bar.update,
                             known_height_m=args.known_height_m)
    if r.poses == 0:
        raise ValueError(f"{args.dataset}: no pose: the estimator tracked none of the frames ({r.lost} lost)")
    scale = "metric (IMU)" if r.imu else "metric (known height)" if r.known_height else "unknown scale (no IMU)"
    print(f"{r.out}: {r.poses} poses, {r.lost} frames lost (not written), {r.map.keyframes} keyframes, "
          f"{r.map.points} points, {scale}")
    return 0


def _known_errors() -> tuple[type[BaseException], ...]:
    from executive.mission.schema import MissionError
    from executive.plugins import PluginError
    from hal.backend import HalError

    return UsageError, MissionError, PluginError, HalError, ValueError, OSError


KNOWN_ERRORS = _known_errors()


def _verbosity(args: argparse.Namespace) -> int:
    if getattr(args, "quiet", None):
        return -1
    return int(getattr(args, "verbose", None) or 0)


def main(argv: Sequence[str] | None = None) -> int:
    from executive.logs import configure_console
    from executive.mission.schema import MissionError

    try:
        args = build_parser().parse_args(argv)
        configure_console(_verbosity(args))
        return int(args.func(args) or 0)
    except MissionError as exc:  # already one line naming file, line, column and key
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KNOWN_ERRORS as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
