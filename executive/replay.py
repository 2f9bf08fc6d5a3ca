"""`executive replay LOG`: re-run the executive's decisions on a flight log and compare the traces.

The logged sensor batches and estimator outputs are played back through a replay backend and a
replay estimator; health checks, failsafe policy, state machine and controller run for real. With
an estimator name, that estimator re-runs on the logged camera frames and IMU instead.
"""

from __future__ import annotations

import base64
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from estimators.base import Estimator, EstimatorContext, PoseEstimate, RealignResult
from executive import plugins
from executive.flightlog import (decode_batch, decode_pose, decode_realign, encode_command, load_steps,
                                 log_is_complete, read_log)
from executive.mission.model import load_mission_text
from executive.records import StepRecord
from executive.tick import Executive
from hal.backend import Clock, VehicleBackend
from hal.types import AttitudeCommand, CameraCalibration, CameraFrame, CommandLimits, SensorBatch


class ReplayClock(Clock):
    """Steps through the logged tick times."""

    def __init__(self, times: list[float]) -> None:
        self.times = times
        self.index = 0

    def now(self) -> float:
        return self.times[min(self.index, len(self.times) - 1)]

    def sleep_until(self, t_s: float) -> None:
        while self.index < len(self.times) and self.times[self.index] < t_s - 1e-9:
            self.index += 1

    @property
    def exhausted(self) -> bool:
        return self.index >= len(self.times)


class ReplayBackend(VehicleBackend):
    """Returns the logged batch of the current step; remembers what the executive asks of it."""

    description = "replay of a flight log"

    def __init__(self, steps: list[dict], limits: CommandLimits, calibration: CameraCalibration | None,
                 frames: dict[int, np.ndarray] | None = None) -> None:
        self._steps = steps
        self._clock = ReplayClock([s["t_s"] for s in steps])
        self._limits = limits
        self._calibration = calibration
        self._frames = frames or {}
        self.writes: list[AttitudeCommand] = []

    def clock(self) -> Clock:
        return self._clock

    def read(self) -> SensorBatch:
        step = self._steps[min(self._clock.index, len(self._steps) - 1)]
        batch = decode_batch(step["batch"])
        if self._frames:
            frames = tuple(CameraFrame(t, seq, w, h, image=self._frames[seq], exposure_s=exposure[0] if exposure else 0.0)
                           for t, seq, w, h, *exposure in step["batch"]["frames"] if seq in self._frames)
            batch = dataclasses.replace(batch, frames=frames)
        return batch

    def write(self, cmd: AttitudeCommand) -> None:
        self.writes.append(cmd)

    def arm(self) -> None:
        pass

    def disarm(self) -> None:
        pass

    def limits(self) -> CommandLimits:
        return self._limits

    def camera_calibration(self) -> CameraCalibration | None:
        return self._calibration

    def close(self) -> None:
        pass


class ReplayEstimator(Estimator):
    """Hands back the logged poses, exceptions and realign answers, step by step."""

    description = "replay of logged estimator outputs"

    def __init__(self, steps: list[dict], clock: ReplayClock) -> None:
        self._steps = steps
        self._clock = clock

    def _step(self) -> dict:
        return self._steps[min(self._clock.index, len(self._steps) - 1)]

    def update(self, batch: SensorBatch) -> list[PoseEstimate]:
        step = self._step()
        if step["estimator_error"]:
            raise RuntimeError(step["estimator_error"])
        return [decode_pose(p) for p in step["poses"]]

    def realign(self) -> RealignResult:
        result = decode_realign(self._step()["realign"])
        if result is None:
            return RealignResult(False, 0.0, np.zeros(3), "no realign in the log at this step")
        return result


@dataclass
class ReplayReport:
    identical: bool
    steps_logged: int
    steps_replayed: int
    first_difference: str | None
    truncated: bool = False  # the log was cut by a kill: the trace covers the steps written before it


def decision(step: dict) -> tuple:
    """What the decision trace compares: state, action, command and transitions of a step."""
    return (step["t_s"], step["state"], step["action"], step["command"],
            [t[1:4] for t in step["transitions"]])


def record_decision(r: StepRecord) -> tuple:
    return (r.t_s, r.state, r.action, encode_command(r.command),
            [[t.source, t.dest, t.trigger] for t in r.transitions])


def load_frames(path: Path) -> dict[int, np.ndarray]:
    frames = {}
    for m in read_log(path, frozenset({"/camera/image"})):
        if m.topic == "/camera/image":
            png = np.frombuffer(base64.b64decode(m.data["data"]), np.uint8)
            frames[m.data["seq"]] = cv2.imdecode(png, cv2.IMREAD_GRAYSCALE)
    return frames


def replay(path: Path, estimator_name: str | None = None, progress=None) -> ReplayReport:
    """Re-run the decisions of a logged flight; compare them step by step with the log."""
    info, steps, _ = load_steps(path)
    if not info or not steps:
        raise ValueError(f"{path}: not a flight log (no /mission or no steps)")
    from executive.assembly import executive_params, make_controller, waypoint_targets

    mission = load_mission_text(info["mission_text"], info["mission_path"], Path(info["mission_path"]).parent)
    mission = dataclasses.replace(mission, seed=info["seed"])
    calibration = CameraCalibration(**_tuples(info["calibration"])) if info.get("calibration") else None
    limits = CommandLimits(**info["limits"])
    frames = load_frames(path) if estimator_name else None
    if estimator_name and not frames:
        raise ValueError(f"{path}: no camera frames in the log; record with --log-frames to re-run an estimator")
    backend = ReplayBackend(steps, limits, calibration, frames)
    if estimator_name:
        cls = plugins.load("estimator", estimator_name)
        if getattr(cls, "needs_evaluation_channel", False):
            raise ValueError(f"estimator {estimator_name!r} needs ground truth, which a log replay cannot give")
        context = EstimatorContext(vehicle=mission.vehicle, seed=info["seed"], calibration=calibration)
        params_cls = getattr(cls, "Params", None)
        section = mission.estimator
        params = section.params if section.name == estimator_name else (params_cls() if params_cls else None)
        estimator = cls(params, context)
    else:
        estimator = ReplayEstimator(steps, backend.clock())
    replayed: list[StepRecord] = []
    executive = Executive(backend, estimator, make_controller(mission), mission.vehicle, executive_params(mission),
                          waypoint_targets(mission), observers=[replayed.append])
    clock = backend.clock()
    t_end = executive.now_s + mission.max_time_s
    for i in range(len(steps)):
        executive.step(t_end)
        if progress is not None:
            progress(i + 1, len(steps))
        if clock.exhausted:
            break
    first = None
    for i, (logged, again) in enumerate(zip(steps, replayed)):
        if decision(logged) != record_decision(again):
            first = f"step {i} at t={logged['t_s']:.3f} s: logged {decision(logged)[1:4]} vs replayed " \
                    f"{record_decision(again)[1:4]}"
            break
    if first is None and len(replayed) != len(steps):
        first = f"the replay ran {len(replayed)} steps of {len(steps)}"
    return ReplayReport(first is None, len(steps), len(replayed), first, truncated=not log_is_complete(path))


def _tuples(d: dict) -> dict:
    """JSON lists back to the tuples the calibration dataclass holds."""
    return {k: tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v
            for k, v in d.items()}
