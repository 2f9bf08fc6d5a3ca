"""Telemetry to a ground station on its own MAVLink 2 link, and the few commands it may send back, signed only.

`GroundStationLink` is an executive observer (any backend, the simulator included). Each step it
may send, rate-limited on the executive's clock: ATTITUDE (the autopilot's attitude estimate in the
step's SensorBatch, body rates from its newest IMU sample) and LOCAL_POSITION_NED (the estimator's
pose: r_I is z-down, so x, y, z go out unchanged; the velocity is the difference of the poses sent),
and one STATUSTEXT per state transition ("source -> dest (trigger: reason)", split into 50-character
chunks with a shared id when longer). A background thread sends HEARTBEAT at `heartbeat_rate_hz` on
the wall clock and receives.

Commands (COMMAND_LONG or COMMAND_INT addressed to `system_id` / `component_id` or broadcast):

| MAVLink command                        | operator command | executive effect          |
|----------------------------------------|------------------|---------------------------|
| MAV_CMD_NAV_LAND (21)                  | "abort"          | land now                  |
| MAV_CMD_DO_PAUSE_CONTINUE (193), p1 = 0 | "pause"          | hold position (hover)     |
| MAV_CMD_DO_PAUSE_CONTINUE (193), p1 = 1 | "resume"         | continue the mission      |

Links: ``udpout:HOST:PORT`` (the usual: sends to the ground station from loopback and hears only
HOST:PORT), ``udpin:HOST:PORT``, ``tcp:HOST:PORT``, ``serial:DEVICE[,BAUD]`` (hal.wire.mavlink_transport);
any other URL is refused. Each datagram is parsed on its own (hal.wire.mavlink_reader), so junk
cannot swallow the command after it.

A command is accepted only if its MAVLink 2 signature verifies with the configured 32-byte key
and its timestamp is newer than anything seen on its stream (hal.wire.mavlink_signing), in this
run or, given `state_path`, in any earlier run with the same key (the state is saved at once after
every accepted command, else at most once a second, and at close); every signed frame that
verifies, of any type, moves its stream's timestamp on, so a signed command held back and delivered
after newer traffic counts as a replay. Then
`on_command(command, source)` is called (wire it to `Executive.operator`) and a signed COMMAND_ACK
ACCEPTED goes back (DENIED for a bad DO_PAUSE_CONTINUE param1, UNSUPPORTED for other commands,
FAILED if the callback raised). An unsigned, wrongly signed, replayed or stale command is counted
in `rejections`, logged, not acknowledged, and changes nothing.

Read-only requests are answered whether signed or not (they change nothing and tell no more than the
telemetry): PARAM_REQUEST_LIST / PARAM_REQUEST_READ with PARAM_VALUE of the mission's parameters
(executive.gcs_info; a PARAM_SET is answered with the unchanged value), MAV_CMD_GET_HOME_POSITION (410) and
MAV_CMD_REQUEST_MESSAGE (512) of HOME_POSITION with an ACK and HOME_POSITION (sent once by itself when the first
pose sets home: local x, y, z of the first pose; latitude and longitude 0, no global origin in a GPS-denied
flight); other informational commands (REQUEST_MESSAGE of anything else, SET_MESSAGE_INTERVAL, capability and
protocol requests) get an UNSUPPORTED ACK, logged at DEBUG.

HEARTBEAT: type MAV_TYPE_QUADROTOR, autopilot MAV_AUTOPILOT_PX4 with the state's PX4 flight mode (custom mode and
base-mode flags, | SAFETY_ARMED when the batch says armed; the table in executive.gcs_info), system_status STANDBY
on the ground, ACTIVE in flight, CRITICAL in safethrust / blindland, EMERGENCY in emergency. At
`status_rate_hz` on the executive's clock: SYS_STATUS (sensor bits from the health flags, battery voltage) and
BATTERY_STATUS (the voltage; current and charge unknown). The first HEARTBEAT heard from a ground station gets a
STATUSTEXT "state NAME".
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from executive.gcs_info import MAV_AUTOPILOT_PX4, heartbeat_mode, sensor_bits
from executive.records import StepRecord
from executive.vocabulary import (FAILSAFE_STATES, FAILSAFE_TRIGGERS, GROUND_STATES, OPERATOR_TRIGGERS,
                                  OperatorCommand, State)
from hal.backend import HalError
from hal.wire.mavlink_reader import MavlinkReader
from hal.wire.mavlink_signing import (SignatureVerifier, SigningState, check_key, frame_signature_fields,
                                      signing_timestamp)
from hal.wire.mavlink_transport import open_transport
from hal.wire.transport import Transport

log = logging.getLogger("executive.gcs")

MAV_TYPE_QUADROTOR = 2
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY = 3, 4, 5, 6
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_PAUSE_CONTINUE = 193
MAV_CMD_GET_HOME_POSITION, MAV_CMD_REQUEST_MESSAGE = 410, 512
INFORMATIONAL_COMMANDS = frozenset({MAV_CMD_GET_HOME_POSITION, MAV_CMD_REQUEST_MESSAGE, 511, 519, 520, 521, 522})
STATUSTEXT_CHARS = 50
LINK_SCHEMES = ("udpout", "udpin", "tcp", "serial")


def command_for(command: int, param1: float) -> tuple[OperatorCommand | None, int]:
    """(operator command or None, MAV_RESULT) of a MAVLink command: the table in the module docstring."""
    if command == MAV_CMD_NAV_LAND:
        return OperatorCommand.ABORT, mavlink.MAV_RESULT_ACCEPTED
    if command == MAV_CMD_DO_PAUSE_CONTINUE:
        if param1 == 0.0:
            return OperatorCommand.PAUSE, mavlink.MAV_RESULT_ACCEPTED
        if param1 == 1.0:
            return OperatorCommand.RESUME, mavlink.MAV_RESULT_ACCEPTED
        return None, mavlink.MAV_RESULT_DENIED
    return None, mavlink.MAV_RESULT_UNSUPPORTED


def statustext_chunks(text: str, chunk_id: int) -> list[tuple[bytes, int, int]]:
    """(text, id, chunk_seq) for STATUSTEXT: one message with id 0 when it fits, else 50-byte chunks ending
    with one shorter than 50 (an empty one if needed: a NUL ends the sequence)."""
    data = text.encode("utf-8", "replace")
    if len(data) <= STATUSTEXT_CHARS:
        return [(data, 0, 0)]
    chunks = [data[i:i + STATUSTEXT_CHARS] for i in range(0, len(data), STATUSTEXT_CHARS)]
    if len(chunks[-1]) == STATUSTEXT_CHARS:
        chunks.append(b"")
    return [(chunk, chunk_id, seq) for seq, chunk in enumerate(chunks)]


def transition_severity(trigger: str, dest: str) -> int:
    if dest == State.EMERGENCY:
        return mavlink.MAV_SEVERITY_CRITICAL
    if trigger in FAILSAFE_TRIGGERS or trigger in OPERATOR_TRIGGERS or dest in FAILSAFE_STATES:
        return mavlink.MAV_SEVERITY_WARNING
    return mavlink.MAV_SEVERITY_INFO


class _Writer:
    def __init__(self, transport: Transport) -> None:
        self._transport = transport

    def write(self, frame: bytes) -> None:
        self._transport.write(frame)


class ReadOnlyRequests:
    """The ground station's read-only requests: parameters (list, read, a refused set) and home position. `send`
    is the link's locked sender; `home` gives the home position (None before the first pose)."""

    def __init__(self, mav: mavlink.MAVLink, parameters: dict[str, float],
                 send: Callable[[Callable[[], list]], None], home: Callable[[], tuple | None]) -> None:
        self.mav, self.parameters, self.send, self.home = mav, parameters, send, home

    def param_request(self, msg: mavlink.MAVLink_message) -> None:
        """PARAM_REQUEST_LIST: every parameter; READ: the one named or indexed; SET: the unchanged value."""
        names = list(self.parameters)
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            wanted = list(range(len(names)))
        else:
            name = param_name(msg.param_id)
            index = msg.param_index if kind == "PARAM_REQUEST_READ" and msg.param_index >= 0 else None
            wanted = [index] if index is not None else [names.index(name)] if name in names else []
            if kind == "PARAM_SET" and wanted:
                log.info("ground station PARAM_SET %s refused: the mission's parameters are read-only", name)
        self.send(lambda: [self.mav.param_value_encode(names[i].encode(), float(self.parameters[names[i]]),
                                                       mavlink.MAV_PARAM_TYPE_REAL32, len(names), i)
                           for i in wanted if 0 <= i < len(names)])

    def informational(self, msg: mavlink.MAVLink_message, source_ids: tuple[int, int]) -> None:
        """GET_HOME_POSITION or REQUEST_MESSAGE(HOME_POSITION): ACK and HOME_POSITION; others: UNSUPPORTED."""
        home_asked = msg.command == MAV_CMD_GET_HOME_POSITION or (
            msg.command == MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        home = self.home()

        def ack(result: int):
            return self.mav.command_ack_encode(msg.command, result, 0, 0, *source_ids)

        if not home_asked:
            log.debug("ground station command %d (informational) not supported", msg.command)
            self.send(lambda: [ack(mavlink.MAV_RESULT_UNSUPPORTED)])
        elif home is None:
            self.send(lambda: [ack(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)])
        else:
            self.send(lambda: [ack(mavlink.MAV_RESULT_ACCEPTED), home_position(self.mav, home, None)])


class GroundStationLink:
    """Executive observer: telemetry out, signed abort / pause / resume in (see the module docstring)."""

    def __init__(self, url: str, key: bytes, on_command: Callable[[str, str], None], *, system_id: int = 1,
                 component_id: int = 191, link_id: int = 0, telemetry_rate_hz: float = 10.0,
                 heartbeat_rate_hz: float = 1.0, sign_outgoing: bool = True,
                 unix_clock: Callable[[], float] = time.time, state_path: Path | None = None,
                 parameters: dict[str, float] | None = None, status_rate_hz: float = 1.0) -> None:
        if not 1 <= system_id <= 255 or not 1 <= component_id <= 255:
            raise ValueError("system_id: system and component ids are 1..255")
        if not telemetry_rate_hz > 0 or not heartbeat_rate_hz > 0 or not status_rate_hz > 0:
            raise ValueError("telemetry_rate_hz: rates must be > 0")
        self.url = url
        self.system_id, self.component_id = system_id, component_id
        self.on_command = on_command
        self.telemetry_period_s = 1.0 / telemetry_rate_hz
        self.heartbeat_period_s = 1.0 / heartbeat_rate_hz
        self.status_period_s = 1.0 / status_rate_hz
        self.parameters = dict(parameters or {})
        if any(len(name) > 16 for name in self.parameters):
            raise ValueError("parameters: MAVLink parameter ids have at most 16 characters")
        self._unix_clock = unix_clock
        self.signing_state = SigningState(state_path, check_key(key))
        self.verifier = SignatureVerifier(key, unix_clock, self.signing_state)
        self.transport = open_transport(url, LINK_SCHEMES)
        self.mav = mavlink.MAVLink(_Writer(self.transport), system_id, component_id)
        if sign_outgoing:
            self.mav.signing.secret_key = self.verifier.key
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = max(signing_timestamp(unix_clock()), self.signing_state.tx.get(link_id, -1) + 1)
        self.requests = ReadOnlyRequests(self.mav, self.parameters, self._send_built, lambda: self.home_r_I)
        self.reader = MavlinkReader(self.transport.datagrams)  # signatures are checked by `verifier`, first
        self._state_error_logged = False
        self._lock = threading.RLock()
        self._state = str(State.PREFLIGHT)
        self._armed = False
        self._next_telemetry_t = self._next_status_t = -math.inf
        self.home_r_I: tuple[float, float, float] | None = None  # the first pose's position
        self._gcs_heard = False
        self._last_position: tuple[float, tuple[float, float, float]] | None = None
        self._chunk_id = 0
        self.command_rejections: Counter[str] = Counter()
        self.accepted: list[tuple[str, str]] = []  # (operator command, source) handed to on_command
        self.ignored = 0  # commands addressed to another system or component
        self.rx_errors = 0  # corrupted or unknown frames from the ground station
        self.last_gcs_heartbeat_s: float | None = None  # wall clock (time.monotonic) of the newest GCS HEARTBEAT
        self.sent: Counter[str] = Counter()  # messages sent, by type
        self._closed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="gcs-link", daemon=True)
        self._thread.start()

    @property
    def rejections(self) -> Counter:
        """Commands refused by the signature check, by reason: unsigned, bad_signature, replay, stale
        (`verifier.rejected` also counts refused signed frames of other types, which are not logged)."""
        return self.command_rejections

    # -- the executive observer -------------------------------------------------------------------------
    def __call__(self, record: StepRecord) -> None:
        with self._lock:
            if self._closed:
                return
            self._state = record.state
            self._armed = bool(record.batch.armed)
            for transition in record.transitions:
                self._statustext(transition_severity(transition.trigger, transition.dest),
                                 f"{transition.source} -> {transition.dest} ({transition.trigger}: "
                                 f"{transition.reason})")
            pose = record.pose
            if self.home_r_I is None and pose is not None and pose.has_pose:
                self.home_r_I = tuple(float(v) for v in pose.r_I)
                self._send(home_position(self.mav, self.home_r_I, record.t_s))
            if record.t_s >= self._next_status_t - 1e-9:
                self._next_status_t = max(self._next_status_t + self.status_period_s, record.t_s)
                for msg in status_messages(self.mav, record):
                    self._send(msg)
            if record.t_s < self._next_telemetry_t - 1e-9:
                return
            self._next_telemetry_t = max(self._next_telemetry_t + self.telemetry_period_s, record.t_s)
            self._telemetry(record)

    def _telemetry(self, record: StepRecord) -> None:
        """ATTITUDE from the autopilot's estimate, LOCAL_POSITION_NED from the estimator's pose."""
        ms = int(round(record.t_s * 1000.0)) & 0xFFFFFFFF
        att = record.batch.attitude
        if att is not None:
            rates = record.batch.imu[-1].gyro_H if record.batch.imu else (0.0, 0.0, 0.0)
            self._send(self.mav.attitude_encode(ms, att.roll_rad, att.pitch_rad, att.yaw_rad, *rates))
        pose = record.pose
        if pose is not None and pose.has_pose:
            r = tuple(float(v) for v in pose.r_I)
            v = (0.0, 0.0, 0.0)
            if self._last_position is not None and pose.t_capture_s > self._last_position[0]:
                dt = pose.t_capture_s - self._last_position[0]
                v = tuple((a - b) / dt for a, b in zip(r, self._last_position[1]))
            self._last_position = (pose.t_capture_s, r)
            self._send(self.mav.local_position_ned_encode(ms, *r, *v))

    def close(self) -> None:
        """Stop the receiver thread and release the link. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.transport.close()
        self._save_state(force=True)

    # -- sending ----------------------------------------------------------------------------------------------
    def _send(self, msg: mavlink.MAVLink_message) -> None:
        if self.mav.signing.sign_outgoing:
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, signing_timestamp(self._unix_clock()))
        self.mav.send(msg)
        self.sent[msg.get_type()] += 1
        if self.mav.signing.sign_outgoing:
            self.signing_state.note_tx(self.mav.signing.link_id, self.mav.signing.timestamp)

    def _send_built(self, build: Callable[[], list]) -> None:
        """Build and send messages under the lock, unless the link is closed."""
        with self._lock:
            if not self._closed:
                for msg in build():
                    self._send(msg)

    def _save_state(self, force: bool = False) -> None:
        """Persist the signing timestamps (written outside the lock unless the caller holds it); a failure is
        logged once and never stops the link."""
        with self._lock:
            data = self.signing_state.pending(force)
        if data is None:
            return
        try:
            self.signing_state.write(data)
        except OSError as exc:
            if not self._state_error_logged:
                log.error("ground station: cannot save the signing state %s: %s (a restart could accept "
                          "replayed frames)", self.signing_state.path, exc)
                self._state_error_logged = True

    def _statustext(self, severity: int, text: str) -> None:
        chunks = statustext_chunks(text, 0)
        if len(chunks) > 1:
            self._chunk_id = self._chunk_id % 65535 + 1
            chunks = statustext_chunks(text, self._chunk_id)
        for data, chunk_id, seq in chunks:
            self._send(self.mav.statustext_encode(severity, data, chunk_id, seq))

    def _heartbeat(self) -> None:
        state = self._state
        if state == State.EMERGENCY:
            status = MAV_STATE_EMERGENCY
        elif state in FAILSAFE_STATES:
            status = MAV_STATE_CRITICAL
        elif state in GROUND_STATES:
            status = MAV_STATE_STANDBY
        else:
            status = MAV_STATE_ACTIVE
        base, custom = heartbeat_mode(state, self._armed)
        self._send(self.mav.heartbeat_encode(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base, custom, status))

    # -- receiving --------------------------------------------------------------------------------------------
    def _loop(self) -> None:
        next_heartbeat = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_heartbeat:
                next_heartbeat = now + self.heartbeat_period_s
                with self._lock:
                    if not self._closed:
                        self._heartbeat()
            if not self.transport.alive:
                self._stop.wait(0.05)
                continue
            self.transport.wait_readable(min(0.05, max(0.0, next_heartbeat - time.monotonic())))
            for chunk in self.transport.read_chunks():
                self.receive(chunk)
            self._save_state()

    def receive(self, chunk: bytes) -> None:
        """Handle one read of the link: a whole datagram on UDP (parsed on its own), a piece of a stream else."""
        for msg in self.reader.messages(chunk):
            self._handle(msg)

    def _handle(self, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
            self.rx_errors += 1
            return
        frame = bytes(msg.get_msgbuf())
        is_command = kind in ("COMMAND_LONG", "COMMAND_INT")
        if frame_signature_fields(frame) is not None and not is_command:
            with self._lock:
                self.verifier.check(frame)  # every authentic frame moves its stream's timestamp on
        if kind == "HEARTBEAT":
            self._heard_gcs()
        if kind.startswith("PARAM_") and hasattr(msg, "target_system"):
            if self._addressed(msg):
                self.requests.param_request(msg)
            return
        if not is_command:
            return
        source_ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if not self._addressed(msg):
            self.ignored += 1
            return
        if msg.command in INFORMATIONAL_COMMANDS:
            self.requests.informational(msg, source_ids)
            return
        name = mavlink.enums["MAV_CMD"][msg.command].name if msg.command in mavlink.enums["MAV_CMD"] else \
            f"command {msg.command}"
        with self._lock:
            reason = self.verifier.check(frame)
            if reason is not None:
                self.command_rejections[reason] += 1
                log.warning("ground station %s from %d:%d rejected (%s, %d commands rejected so far): nothing changed",
                            name, *source_ids, reason, sum(self.command_rejections.values()))
                return
            self._save_state(force=True)  # before acting: a replay of this command in a later run is refused
            command, result = command_for(msg.command, float(msg.param1))
            source = f"ground station {source_ids[0]}:{source_ids[1]} ({self.url})"
            if command is not None:
                try:
                    self.on_command(command, source)
                    self.accepted.append((command, source))
                    log.warning("ground station %s accepted: %s", name, command)
                except (ValueError, HalError, RuntimeError) as exc:
                    result = mavlink.MAV_RESULT_FAILED
                    log.error("ground station %s: the executive refused %s: %s", name, command, exc)
            else:
                log.warning("ground station %s (signed) not supported: %s", name,
                            "DENIED" if result == mavlink.MAV_RESULT_DENIED else "UNSUPPORTED")
            self._send(self.mav.command_ack_encode(msg.command, result, 0, 0, *source_ids))

    # -- read-only requests --------------------------------------------------------------------------------
    def _addressed(self, msg: mavlink.MAVLink_message) -> bool:
        return msg.target_system in (0, self.system_id) and getattr(msg, "target_component", 0) in (
            0, self.component_id)

    def _heard_gcs(self) -> None:
        self.last_gcs_heartbeat_s = time.monotonic()
        with self._lock:
            if not self._gcs_heard and not self._closed:
                self._gcs_heard = True
                self._statustext(mavlink.MAV_SEVERITY_INFO, f"state {self._state}")

def param_name(raw) -> str:
    """A PARAM_* message's param_id as text (pymavlink gives str or bytes, NUL-padded)."""
    text = raw.decode("ascii", "replace") if isinstance(raw, (bytes, bytearray)) else str(raw)
    return text.split("\x00", 1)[0]


def home_position(mav: mavlink.MAVLink, r_I: tuple[float, float, float], t_s: float | None) -> mavlink.MAVLink_message:
    """HOME_POSITION in the local frame (I is north-east-down-like: x, y, z out unchanged), no global position."""
    usec = 0 if t_s is None else int(round(t_s * 1e6))
    return mav.home_position_encode(0, 0, 0, *r_I, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, usec)


def status_messages(mav: mavlink.MAVLink, record: StepRecord) -> list[mavlink.MAVLink_message]:
    """SYS_STATUS and BATTERY_STATUS of a step (battery voltage in mV, unknown values as the spec's -1 / max)."""
    present, enabled, healthy = sensor_bits(record.state, record.flags, bool(record.batch.armed), len(record.batch.imu))
    volts = record.batch.battery_v
    mv = int(round(volts * 1000)) if volts is not None and math.isfinite(volts) and 0 < volts < 65.0 else None
    errors = record.batch.link.rx_errors & 0xFFFF
    status = mav.sys_status_encode(present, enabled, healthy, 0, mv if mv is not None else 0xFFFF, -1, -1, 0, errors,
                                   0, 0, 0, 0)
    cells = [mv if mv is not None else 0xFFFF] + [0xFFFF] * 9
    battery = mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 0x7FFF,
                                        cells, -1, -1, -1, -1)
    return [status, battery]
