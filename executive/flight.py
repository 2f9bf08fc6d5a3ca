"""`executive run`: build the mission's plugins, fly, write the summary and trajectories.

The only place besides the CLI that reads the wall clock: to report `wall_time_s`, and to date the flight log.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path


from executive.assembly import executive_params, make_backend, make_controller, make_estimator, waypoint_targets
from executive.flightlog import FlightLogWriter, LogClock, Scene
from executive.logs import run_log
from executive.mission.model import Mission, load_mission
from executive.progress import FlightProgress, StateChangeLog
from executive.summary import FlightRecorder, estimate_rows, flight_summary, truth_rows, tum_lines
from executive.tick import Executive
from executive.truth_figures import TruthWatch, truth_keys
from hal.backend import NotSupported


@dataclasses.dataclass
class FlightResult:
    summary: dict
    recorder: FlightRecorder
    executive: Executive
    served: object | None = None  # the rerun observer still serving its stream (`--rerun serve`), if any


def mission_info(mission: Mission, mission_path: Path | None, backend, seed: int, names: tuple[str, str]) -> dict:
    """What a flight log needs to rebuild the executive for a replay."""
    calibration = backend.camera_calibration()
    return {"mission_path": str(mission_path.resolve()) if mission_path else "",
            "mission_text": mission_path.read_text() if mission_path else "",
            "seed": seed, "backend": names[0], "estimator": names[1], "controller": mission.controller.name,
            "calibration": dataclasses.asdict(calibration) if calibration is not None else None,
            "limits": dataclasses.asdict(backend.limits())}


@dataclasses.dataclass(frozen=True)
class Outputs:
    """What a run leaves behind besides its summary: flight log, rerun recording, EuRoC dataset."""

    log_path: Path | None = None
    log_frames_every: int = 0
    rerun_mode: str | None = None  # "save", "spawn" or "serve"
    rerun_target: str | None = None  # the .rrd file for "save", HOST:PORT to listen on for "serve" (None: loopback)
    dataset_dir: Path | None = None
    gcs_url: str | None = None  # a MAVLink ground-station link (telemetry, signed commands)
    gcs_key: bytes | None = None  # the vehicle's 32-byte MAVLink 2 signing key
    gcs_state: Path | None = None  # where the key's signing timestamps outlive the run (None: in memory)


def _output_observers(outputs: Outputs, mission: Mission, mission_path: Path | None, backend, truth, seed: int,
                      names: tuple[str, str]) -> list:
    observers = []
    if outputs.log_path is not None:
        scene = Scene(mission.world, mission.geofence, tuple(w.r_I for w in waypoint_targets(mission)))
        clock = LogClock(time.time_ns(), backend.clock().now())
        observers.append(FlightLogWriter(outputs.log_path, mission_info(mission, mission_path, backend, seed, names),
                                         truth, frame_every=outputs.log_frames_every, clock=clock, scene=scene))
    if outputs.rerun_mode is not None:
        from executive.viz_rerun import RerunObserver

        observers.append(RerunObserver(outputs.rerun_mode, outputs.rerun_target, mission.world,
                                       [w.r_I for w in waypoint_targets(mission)], truth,
                                       calibration=backend.camera_calibration()))
        if observers[-1].url:
            print(f"rerun: serving on {observers[-1].url} (open it with: rerun {observers[-1].url})", flush=True)
    if outputs.dataset_dir is not None:
        from executive.dataset import EurocWriter

        params = mission.backend.params
        camera_hz = getattr(getattr(params, "camera", None), "rate_hz", 30.0)
        imu_hz = getattr(getattr(params, "imu", None), "rate_hz", 200.0)
        observers.append(EurocWriter(outputs.dataset_dir, backend.camera_calibration(), camera_hz, imu_hz, truth))
    return observers


def _paced(mission: Mission) -> Mission:
    """The mission with its (simulated) backend paced to the wall clock."""
    params = mission.backend.params
    if params is None or not hasattr(params, "realtime"):
        raise ValueError(f"backend {mission.backend.name!r} has no real-time pacing option")
    return dataclasses.replace(mission, backend=dataclasses.replace(
        mission.backend, params=dataclasses.replace(params, realtime=True)))


def _ground_station(outputs: Outputs, executive: Executive, mission: Mission) -> list:
    """The ground-station link as an observer and operator-command source, when asked for."""
    if outputs.gcs_url is None:
        return []
    from executive.gcs import GroundStationLink
    from executive.gcs_info import mission_parameters

    if outputs.gcs_key is None:
        raise ValueError("a ground-station link needs a signing key (--gcs-key-file)")
    link = GroundStationLink(outputs.gcs_url, outputs.gcs_key, on_command=executive.operator,
                             state_path=outputs.gcs_state, parameters=mission_parameters(mission))
    executive.observers.append(link)
    return [link]


def run_mission(mission: Mission, backend_name: str | None = None, estimator_name: str | None = None,
                seed: int | None = None, realtime: bool = False, observers: list | None = None,
                outputs: Outputs = Outputs(), mission_path: Path | None = None) -> FlightResult:
    """Fly one mission to the end and return its figures; raises only on bad set-up."""
    seed = mission.seed if seed is None else seed
    mission = _paced(mission) if realtime else mission
    backend = make_backend(mission, backend_name, seed)
    try:
        truth = backend.evaluation_channel()
    except NotSupported:
        truth = None
    estimator = make_estimator(mission, backend, estimator_name, seed)
    controller = make_controller(mission)
    recorder = FlightRecorder(truth=truth)
    names = (backend_name or mission.backend.name, estimator_name or mission.estimator.name)
    closing = _output_observers(outputs, mission, mission_path, backend, truth, seed, names)
    executive = Executive(backend, estimator, controller, mission.vehicle, executive_params(mission),
                          waypoint_targets(mission), observers=[recorder] + list(observers or []) + closing,
                          snapshots=outputs.rerun_mode is not None)
    watch = TruthWatch(truth, mission.failsafe.health.pose_stale_s) if truth is not None else None
    if watch is not None:
        executive.observers.append(watch)
    wall0 = time.perf_counter()
    try:
        closing += _ground_station(outputs, executive, mission)  # inside: a link that fails to open closes the rest
        executive.run(mission.max_time_s)
    finally:
        estimator.close()
        backend.close()
        for observer in closing:
            observer.close()
    summary = flight_summary(mission, executive, recorder, truth, names, seed, time.perf_counter() - wall0)
    summary.update(truth_keys(watch, summary["outcome"], mission.geofence, mission.max_time_s))
    served = next((o for o in closing if getattr(o, "serving", False)), None)
    return FlightResult(summary, recorder, executive, served)


def write_outputs(result: FlightResult, out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
    (out_dir / "trajectory_estimate.tum").write_text(tum_lines(estimate_rows(result.recorder)))
    if result.recorder.truth is not None:
        (out_dir / "trajectory_truth.tum").write_text(tum_lines(truth_rows(result.recorder)))


def print_summary(s: dict, out_dir: Path, args: argparse.Namespace) -> None:
    window = {True: "passed", False: "NOT passed", None: "n/a"}[s["window_passed"]]
    print(f"mission {s['mission']}: {s['outcome']} (final state {s['final_state']}), window {window}")
    if s["truth_outcome"] is not None:
        print(f"  truth: {s['truth_outcome']}" + (" (MISREPORTED by the executive)" if s["misreported"] else ""))
    print(f"  {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.1f} s wall ({s['realtime_factor']}x), "
          f"{s['realign_count']} realigns, backend {s['backend']}, estimator {s['estimator']}, seed {s['seed']}")
    print("  states: " + " -> ".join(state for _, state in s["states"]))
    for state, e in s["phases"].items():
        if e["samples"]:
            print(f"  {state:<16} RMS x {e['x_rms_m'] * 100:5.2f}  y {e['y_rms_m'] * 100:5.2f}  "
                  f"z {e['z_rms_m'] * 100:5.2f}  abs {e['abs_rms_m'] * 100:5.2f} cm  max {e['max_m'] * 100:5.1f} cm")
    if s["estimate_error"] and s["estimate_error"]["samples"]:
        e = s["estimate_error"]
        print(f"  estimate vs truth: abs RMS {e['abs_rms_m'] * 100:.2f} cm, max {e['max_m'] * 100:.1f} cm")
    print(f"  wrote {out_dir}/summary.json, trajectory_*.tum, flight.mcap, executive.log"
          + ("" if args.no_rerun or args.rerun else f", {args.rrd or out_dir / 'flight.rrd'}"))


def fly(args: argparse.Namespace) -> int:
    """`executive run`, its paths and links already checked by the CLI."""
    from hal.wire.mavlink_signing import default_state_path, key_from_file

    mission_path = Path(args.mission)
    mission = load_mission(mission_path)
    key = key_from_file(args.gcs_key_file) if args.gcs_key_file else None
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.rrd:
        Path(args.rrd).parent.mkdir(parents=True, exist_ok=True)
    with run_log(out_dir / "executive.log"), FlightProgress(f"run {mission.name}", len(mission.mission.waypoints)) as bar:
        rerun_mode, rerun_target = ("save", args.rrd or str(out_dir / "flight.rrd"))
        if args.rerun:
            rerun_mode, rerun_target = args.rerun, args.rerun_bind
        outputs = Outputs(log_path=out_dir / "flight.mcap", log_frames_every=args.log_frames,
                          rerun_mode=None if args.no_rerun else rerun_mode, rerun_target=rerun_target,
                          dataset_dir=Path(args.dataset) if args.dataset else None, gcs_url=args.gcs, gcs_key=key,
                          gcs_state=default_state_path(key) if key is not None else None)
        result = run_mission(mission, args.backend, args.estimator, args.seed, args.realtime,
                             observers=[StateChangeLog(), bar], outputs=outputs, mission_path=mission_path)
    write_outputs(result, out_dir)
    print_summary(result.summary, out_dir, args)
    if result.served is not None:
        keep_serving(result.served)
    return 0 if result.summary["outcome"] in ("landed", "safe_landed") else 2


def keep_serving(observer) -> None:
    """`--rerun serve`: the stream stays up after the flight for late viewers, until Ctrl-C."""
    print(f"rerun: still serving the flight on {observer.url} (open it with: rerun {observer.url}); "
          "Ctrl-C to stop", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        print("rerun: stopped serving", flush=True)
    finally:
        observer.shutdown()
