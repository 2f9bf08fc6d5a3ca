"""The flight log: every step in an MCAP file (JSON messages with JSON schemas), readable by outside tools.

MCAP is appendable and self-describing (Foxglove, the `mcap` CLI and its libraries read it).
Chunks are small and the file is flushed every step, so a run killed mid-flight leaves a log
readable up to the last flushed chunk; `read_log` stops cleanly at a truncated end.

Topics (stable):
  /mission          one message: mission file text and path, seed, plugin names
  /executive/step   one per step: the sensor batch (IMU, attitude, battery, link, frame stamps),
                    the estimator's poses, flags, action, state, transitions, setpoint, command
  /sim/truth        one per step, simulator only: ground truth on its own channel
  /camera/image     optional, decimated: PNG frames (foxglove.CompressedImage layout)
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
from executive.records import StepRecord
from hal.types import AttitudeCommand, AttitudeEstimate, BaroSample, ImuSample, LinkHealth, SensorBatch

OBJECT_SCHEMA = json.dumps({"type": "object"}).encode()
IMAGE_SCHEMA = json.dumps({"type": "object", "properties": {
    "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
    "frame_id": {"type": "string"}, "format": {"type": "string"},
    "data": {"type": "string", "contentEncoding": "base64"}}}).encode()


def _ns(t_s: float) -> int:
    return max(0, int(round(t_s * 1e9)))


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
            "armed": b.armed, "frames": [[f.t_capture_s, f.seq, f.width, f.height] for f in b.frames],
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
        "estimator_error": r.estimator_error,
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
class FlightLogWriter:
    """Observer writing each StepRecord (and sim truth) to an MCAP file; flushed every step."""

    def __init__(self, path: Path, mission_info: dict, truth=None, frame_every: int = 0) -> None:
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=16 * 1024, compression=CompressionType.NONE)
        self._writer.start(profile="", library="mav-executive")
        schema = self._writer.register_schema("executive.Object", "jsonschema", OBJECT_SCHEMA)
        image_schema = self._writer.register_schema("foxglove.CompressedImage", "jsonschema", IMAGE_SCHEMA)
        self._channels = {topic: self._writer.register_channel(topic, "json", schema)
                          for topic in ("/mission", "/executive/step", "/sim/truth")}
        self._channels["/camera/image"] = self._writer.register_channel("/camera/image", "json", image_schema)
        self._truth = truth
        self._frame_every = frame_every
        self._frames_seen = 0
        self._seq = 0
        self._closed = False
        self._put("/mission", 0.0, mission_info)
        self._file.flush()

    def _put(self, topic: str, t_s: float, message: dict) -> None:
        try:
            data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        except ValueError:
            data = json.dumps(_finite(message), separators=(",", ":")).encode()
        self._writer.add_message(self._channels[topic], log_time=_ns(t_s), data=data, publish_time=_ns(t_s),
                                 sequence=self._seq)
        self._seq += 1

    def __call__(self, record: StepRecord) -> None:
        self._put("/executive/step", record.t_s, encode_step(record))
        if self._truth is not None:
            t = self._truth.latest()
            self._put("/sim/truth", record.t_s, {"t_s": t.t_s, "r_I": _vec(t.r_I), "v_I": _vec(t.v_I),
                                                 "euler_rad": _vec(t.euler_rad), "thrust_n": t.thrust_n,
                                                 "on_ground": t.on_ground, "crashed": t.crashed})
        if self._frame_every:
            for frame in record.batch.frames:
                if self._frames_seen % self._frame_every == 0:
                    self._put_frame(frame)
                self._frames_seen += 1
        self._file.flush()

    def _put_frame(self, frame) -> None:
        import cv2

        ok, png = cv2.imencode(".png", frame.image)
        sec = int(frame.t_capture_s)
        self._put("/camera/image", frame.t_capture_s, {
            "timestamp": {"sec": sec, "nsec": int(round((frame.t_capture_s - sec) * 1e9))},
            "frame_id": "camera", "format": "png", "data": base64.b64encode(png.tobytes()).decode(),
            "seq": frame.seq})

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


def read_log(path: Path) -> Iterator[LogMessage]:
    """Every message in file order; a truncated tail (killed run) ends the iteration quietly."""
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        for r in mcap_records(f):
            if isinstance(r, Channel):
                channels[r.id] = r.topic
            elif isinstance(r, Message):
                yield LogMessage(channels.get(r.channel_id, "?"), r.log_time / 1e9, json.loads(r.data))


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
    for m in read_log(path):
        if m.topic == "/mission":
            mission = m.data
        elif m.topic == "/executive/step":
            steps.append(m.data)
        elif m.topic == "/sim/truth":
            truth.append(m.data)
    return mission, steps, truth
