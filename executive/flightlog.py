"""The flight log: every step in an MCAP file (JSON messages, each channel with a JSON Schema), for outside tools.

MCAP is appendable and self-describing (Foxglove, the `mcap` CLI and its libraries read it). Chunks are
zstd-compressed and small, and the file is flushed every step, so a run killed mid-flight leaves a log readable up
to the last flushed chunk; `read_log` stops cleanly at a truncated end.

Log time is wall-clock Unix ns: the run's start (`/mission` `wall_start_ns`) plus the simulated time since
`sim_start_s`, so Foxglove shows the date of the flight; the executive's own time is inside the messages (`t_s`).

Topics (stable; the schema name in brackets):
  /mission          [executive.Mission] one message: mission file text and path, seed, plugin names, log clock
  /executive/step   [executive.Step] one per step: the sensor batch (IMU, attitude, battery, link, frame stamps),
                    the estimator's poses, flags, action, state, transitions, setpoint, command
  /sim/truth        [executive.Truth] one per step, simulator only: ground truth on its own channel
  /camera/image     [foxglove.CompressedImage] optional, decimated: PNG frames (`seq` added for replay)
  /tf               [foxglove.FrameTransform] map -> world once (z up over z down); world -> body (estimate) and
                    world -> body_truth (simulator) per step
  /pose/estimate, /pose/truth, /pose/setpoint   [foxglove.PoseInFrame] in `world`, per step
  /scene/world      [foxglove.SceneUpdate] once: walls, window rims, geofence, waypoint path
  /executive/log    [foxglove.Log] the state changes (and estimator errors) with their reasons
The JSON Schemas are in executive.logschema (own records) and executive.foxglove (Foxglove's types).
"""

from __future__ import annotations

import base64
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Iterator

import numpy as np
from mcap.reader import StreamReader
from mcap.records import Channel, Message
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from estimators.base import PoseEstimate, PoseFlag, RealignResult, TrackingQuality
from executive import foxglove
from executive.logschema import SCHEMAS as RECORD_SCHEMAS
from executive.records import StepRecord
from executive.vocabulary import FAILSAFE_TRIGGERS, OPERATOR_TRIGGERS, State
from hal.frames import R_IH
from hal.types import AttitudeCommand, AttitudeEstimate, BaroSample, ImuSample, LinkHealth, SensorBatch

CHUNK_BYTES = 64 * 1024  # compressed in memory until this size: what a kill can lose at most
TOPICS = {"/mission": "executive.Mission", "/executive/step": "executive.Step", "/sim/truth": "executive.Truth",
          "/camera/image": "foxglove.CompressedImage", "/tf": "foxglove.FrameTransform",
          "/pose/estimate": "foxglove.PoseInFrame", "/pose/truth": "foxglove.PoseInFrame",
          "/pose/setpoint": "foxglove.PoseInFrame", "/scene/world": "foxglove.SceneUpdate",
          "/executive/log": "foxglove.Log"}
SCHEMAS = {**RECORD_SCHEMAS, **foxglove.SCHEMAS}


def _vec(v) -> list[float] | None:
    return None if v is None else [float(x) for x in np.asarray(v).ravel()]


# -- encoding ------------------------------------------------------------------------------------
def encode_pose(p: PoseEstimate) -> dict:
    return {"t_capture_s": p.t_capture_s, "t_available_s": p.t_available_s, "quality": p.quality.value,
            "r_I": _vec(p.r_I), "R_IH": _vec(p.R_IH), "keyframes": p.keyframes, "points": p.points,
            "scale": p.scale, "flags": sorted(p.flags)}


def decode_pose(d: dict) -> PoseEstimate:
    return PoseEstimate(
        t_capture_s=d["t_capture_s"], t_available_s=d["t_available_s"], quality=TrackingQuality(d["quality"]),
        r_I=None if d["r_I"] is None else np.array(d["r_I"]),
        R_IH=None if d["R_IH"] is None else np.array(d["R_IH"]).reshape(3, 3),
        keyframes=d["keyframes"], points=d["points"], scale=d["scale"], flags=frozenset(map(PoseFlag, d["flags"])))


def encode_batch(b: SensorBatch) -> dict:
    att = b.attitude
    return {"t_s": b.t_s, "imu": [[s.t_s, *s.accel_H, *s.gyro_H] for s in b.imu],
            "attitude": None if att is None else [att.t_s, att.roll_rad, att.pitch_rad, att.yaw_rad],
            "battery_v": b.battery_v, "link": [b.link.connected, b.link.last_rx_s, b.link.rx_errors],
            "armed": b.armed, "frames": [[f.t_capture_s, f.seq, f.width, f.height, f.exposure_s] for f in b.frames],
            "baro": [[s.t_s, s.altitude_m] for s in b.baro]}


def decode_batch(d: dict) -> SensorBatch:
    """The batch as the executive saw it, without frame pixels (those are on /camera/image, if logged)."""
    att = d["attitude"]
    return SensorBatch(
        t_s=d["t_s"], imu=tuple(ImuSample(r[0], (r[1], r[2], r[3]), (r[4], r[5], r[6])) for r in d["imu"]),
        frames=(), attitude=None if att is None else AttitudeEstimate(*att), battery_v=d["battery_v"],
        link=LinkHealth(bool(d["link"][0]), d["link"][1], d["link"][2]), armed=d["armed"],
        baro=tuple(BaroSample(t, a) for t, a in d.get("baro", ())))


def encode_command(c: AttitudeCommand | None) -> list[float] | None:
    return None if c is None else [c.roll_rad, c.pitch_rad, c.yaw_rate_rad_s, c.thrust_n]


def encode_step(r: StepRecord) -> dict:
    return {
        "t_s": r.t_s, "state": r.state, "flags": list(r.flags), "action": r.action,
        "transitions": [[t.t_s, t.source, t.dest, t.trigger, t.reason] for t in r.transitions],
        "setpoint_r_I": _vec(r.setpoint_r_I), "command": encode_command(r.command), "forces_I": _vec(r.forces_I),
        "realign_count": r.realign_count, "batch": encode_batch(r.batch),
        "poses": [encode_pose(p) for p in r.poses],
        "realign": None if r.realign is None else {"applied": r.realign.applied, "rotation_rad": r.realign.rotation_rad,
                                                   "delta_r_I": _vec(r.realign.delta_r_I), "reason": r.realign.reason},
        "estimator_error": r.estimator_error, "safe_thrust_n": r.safe_thrust_n,
    }


def decode_realign(d: dict | None) -> RealignResult | None:
    if d is None:
        return None
    return RealignResult(d["applied"], d["rotation_rad"], np.array(d["delta_r_I"]), d["reason"])


def _finite(obj: Any) -> Any:
    """JSON has no inf/nan: write them as strings so outside tools can still parse every message."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


# -- writing -------------------------------------------------------------------------------------
def transition_level(trigger: str, dest: str) -> str:
    """The log level of a state change: ERROR into emergency, WARNING for failsafe and operator ones, else INFO."""
    if dest == State.EMERGENCY:
        return "ERROR"
    if trigger in FAILSAFE_TRIGGERS or trigger in OPERATOR_TRIGGERS:
        return "WARNING"
    return "INFO"


@dataclass(frozen=True)
class LogClock:
    """Log time of the executive's time t_s: `wall_start_ns` at `sim_start_s`, then the executive's clock."""

    wall_start_ns: int = 0
    sim_start_s: float = 0.0

    def ns(self, t_s: float) -> int:
        return max(0, self.wall_start_ns + int(round((t_s - self.sim_start_s) * 1e9)))


@dataclass(frozen=True)
class Scene:
    """The static world for /scene/world: walls with their openings, the geofence, the waypoint positions."""

    world: Any = None
    geofence: Any = None
    waypoints: tuple = ()


class FlightLogWriter:
    """Observer writing each StepRecord (and sim truth) to an MCAP file; flushed every step."""

    def __init__(self, path: Path, mission_info: dict, truth=None, frame_every: int = 0,
                 clock: LogClock = LogClock(), scene: Scene | None = None) -> None:
        self.path = Path(path)
        self.clock = clock
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="mav-executive")
        schema_ids = {name: self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
                      for name, schema in SCHEMAS.items()}
        self._channels = {topic: self._writer.register_channel(topic, "json", schema_ids[name])
                          for topic, name in TOPICS.items()}
        self._truth = truth
        self._frame_every = frame_every
        self._frames_seen = 0
        self._seq = 0
        self._closed = False
        t0 = clock.sim_start_s
        self._put("/mission", t0, {**mission_info, "wall_start_ns": clock.wall_start_ns, "sim_start_s": t0})
        self._put("/tf", t0, foxglove.map_to_world(clock.ns(t0)))
        if scene is not None and scene.world is not None:
            self._put("/scene/world", t0, foxglove.world_scene(clock.ns(t0), scene.world, scene.geofence,
                                                               list(scene.waypoints)))
        self._file.flush()

    def _put(self, topic: str, t_s: float, message: dict) -> None:
        try:
            data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        except ValueError:
            data = json.dumps(_finite(message), separators=(",", ":")).encode()
        ns = self.clock.ns(t_s)
        self._writer.add_message(self._channels[topic], log_time=ns, data=data, publish_time=ns, sequence=self._seq)
        self._seq += 1

    def __call__(self, record: StepRecord) -> None:
        t, ns = record.t_s, self.clock.ns(record.t_s)
        self._put("/executive/step", t, encode_step(record))
        for tr in record.transitions:
            self._put("/executive/log", t, foxglove.log(ns, transition_level(tr.trigger, tr.dest), f"t={tr.t_s:.2f} s "
                      f"{tr.source} -> {tr.dest} ({tr.trigger}: {tr.reason})", "executive"))
        if record.estimator_error:
            self._put("/executive/log", t, foxglove.log(ns, "ERROR", record.estimator_error, "estimator"))
        pose = record.pose
        if pose is not None and pose.has_pose:
            self._put("/pose/estimate", t, foxglove.pose_in_frame(ns, pose.r_I, pose.R_IH))
            self._put("/tf", t, foxglove.frame_transform(ns, foxglove.WORLD, "body", pose.r_I, pose.R_IH))
        if record.setpoint_r_I is not None:
            self._put("/pose/setpoint", t, foxglove.pose_in_frame(ns, record.setpoint_r_I))
        if self._truth is not None:
            self._put_truth(t, ns, self._truth.latest())
        if self._frame_every:
            for frame in record.batch.frames:
                if self._frames_seen % self._frame_every == 0:
                    self._put_frame(frame)
                self._frames_seen += 1
        self._file.flush()

    def _put_truth(self, t: float, ns: int, truth) -> None:
        self._put("/sim/truth", t, {"t_s": truth.t_s, "r_I": _vec(truth.r_I), "v_I": _vec(truth.v_I),
                                    "euler_rad": _vec(truth.euler_rad), "thrust_n": truth.thrust_n,
                                    "on_ground": truth.on_ground, "crashed": truth.crashed})
        R = R_IH(*(float(a) for a in truth.euler_rad))
        self._put("/pose/truth", t, foxglove.pose_in_frame(ns, truth.r_I, R))
        self._put("/tf", t, foxglove.frame_transform(ns, foxglove.WORLD, "body_truth", truth.r_I, R))

    def _put_frame(self, frame) -> None:
        import cv2

        ok, png = cv2.imencode(".png", frame.image)
        if not ok:
            return
        message = foxglove.compressed_image(self.clock.ns(frame.t_capture_s), "camera",
                                            base64.b64encode(png.tobytes()).decode(), "png")
        self._put("/camera/image", frame.t_capture_s, {**message, "seq": frame.seq})

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._file.close()


# -- reading -------------------------------------------------------------------------------------
@dataclass
class LogMessage:
    topic: str
    t_s: float
    data: dict


def mcap_records(f: BinaryIO) -> Iterator[Any]:
    """Every record of an MCAP stream in file order (chunks opened into their records); a truncated tail
    (a killed run's log) ends the iteration quietly."""
    records = StreamReader(f).records
    while True:
        try:
            r = next(records)
        except StopIteration:
            return
        except Exception:  # a partial record at the end of a killed run's log
            return
        yield r


def read_log(path: Path, topics: frozenset[str] | None = None) -> Iterator[LogMessage]:
    """Every message in file order (only those of `topics`, if given: the others are not decoded); a truncated
    tail (killed run) ends the iteration quietly. `t_s` is the log time in seconds: Unix time, or the executive's
    time on logs of the earlier format (no `wall_start_ns` in /mission)."""
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        for r in mcap_records(f):
            if isinstance(r, Channel):
                channels[r.id] = r.topic
            elif isinstance(r, Message):
                topic = channels.get(r.channel_id, "?")
                if topics is None or topic in topics:
                    yield LogMessage(topic, r.log_time / 1e9, json.loads(r.data))


def log_is_complete(path: Path) -> bool:
    """True when the log ends with the MCAP closing magic, which the writer adds when it finishes: a log cut
    by a kill does not (only a stream reader reads it; `executive log recover` makes an indexed copy)."""
    with open(path, "rb") as f:
        if f.seek(0, os.SEEK_END) < 2 * len(MCAP0_MAGIC):
            return False
        f.seek(-len(MCAP0_MAGIC), os.SEEK_END)
        return f.read() == MCAP0_MAGIC


def load_steps(path: Path) -> tuple[dict, list[dict], list[dict]]:
    """(mission info, step messages, truth messages) of a flight log."""
    mission: dict = {}
    steps, truth = [], []
    for m in read_log(path, frozenset({"/mission", "/executive/step", "/sim/truth"})):
        if m.topic == "/mission":
            mission = m.data
        elif m.topic == "/executive/step":
            steps.append(m.data)
        elif m.topic == "/sim/truth":
            truth.append(m.data)
    return mission, steps, truth
