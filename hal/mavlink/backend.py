"""A PX4 or ArduPilot autopilot behind the HAL: offboard attitude control over MAVLink 2 (pymavlink codecs).

SI units stop here: an AttitudeCommand becomes SET_ATTITUDE_TARGET (quaternion from roll*, pitch*
and the integrated yaw, yaw rate as a feed-forward where the autopilot allows it, thrust normalised
0..1 through `hover_thrust_ratio`); ATTITUDE, HIGHRES_IMU / SCALED_IMU, SYS_STATUS / BATTERY_STATUS
and HEARTBEAT become AttitudeEstimate, ImuSample, volts and the armed flag. The per-autopilot rules
(modes, masks, arming order) are in hal.mavlink.autopilot; frames in hal.mavlink.convert.

Two ways to run:

* ``url: sim`` starts the emulated vehicle (hal.mavlink.vehicle_sim) in-process on UDP 127.0.0.1 and
  runs it in lockstep (`LockstepClock`): each step the vehicle first reads every byte the backend
  has sent, handles it, integrates the physics and sends its telemetry, then the backend reads
  every byte the vehicle sent, decodes it and sends what is due (heartbeat, setpoint keep-alive).
  The byte counters make this deterministic, so a seed repeats a flight, faster than real time.
  MAVLink carries no camera: frames, calibration and ground truth come from the emulated world
  through a side channel, as for the AscTec emulator.
* any other URL (``udpin:127.0.0.1:14540``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``/dev/ttyACM0,921600``)
  uses the wall clock and a background thread that receives and streams at the configured rates;
  no camera, no ground truth, no fault injection.

Link: connected while a valid message from the autopilot arrived within `link_timeout_s` and a
HEARTBEAT within `heartbeat_timeout_s`; corrupted frames and unknown message ids count in
LinkHealth.rx_errors; read() never raises for link trouble. Commands (COMMAND_LONG) wait
`ack_timeout_s` for their COMMAND_ACK and are resent up to `command_retries` times with the
confirmation field counting up.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hal.lockstep import LockstepClock
from hal.backend import HalError, WallClock
from hal.linkbackend import LinkBackend
from hal.mavlink import autopilot as ap
from hal.mavlink.autopilot import AutopilotRules, rules_for
from hal.frames import wrap_angle
from hal.mavlink.convert import (UINT16_UNKNOWN, VehicleTime, battery_status_volts, euler_from_matrix,
                                 milli_g_to_m_s2, mrad_s_to_rad_s)
from hal.mavlink.vehicle_sim import LOOPBACK, VehiclePeer, VehicleSimParams
from hal.world import World
from hal.types import AttitudeCommand, AttitudeEstimate, CommandLimits, ImuSample, LinkHealth, SensorBatch
from hal.vehicle import VehicleParams
from hal.wire.mavlink_transport import UdpTransport, open_transport
from hal.wire.transport import Transport

if TYPE_CHECKING:
    from executive.tick import StepRecord

log = logging.getLogger("hal.mavlink")

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_COMP_ID_ONBOARD_COMPUTER = 191
HIGHRES_IMU_ACCEL_GYRO = 0b111111  # fields_updated bits of xacc..zgyro
RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED"}
SEVERITY_LEVELS = {0: logging.CRITICAL, 1: logging.CRITICAL, 2: logging.CRITICAL, 3: logging.ERROR,
                   4: logging.WARNING, 5: logging.INFO, 6: logging.INFO, 7: logging.DEBUG}


@dataclass(frozen=True)
class MavlinkParams:
    """Backend parameters, as named in a mission's `backend.params`."""

    url: str = "sim"  # "sim": the in-process emulated vehicle on 127.0.0.1 (lockstep); else a link URL
    autopilot: str = "px4"  # "px4" (OFFBOARD) or "ardupilot" (Copter GUIDED_NOGPS)
    hover_thrust_ratio: float | None = None  # normalised thrust at hover (the calibration, MPC_THR_HOVER-like);
    # None: the vehicle's m g / max_thrust_n, i.e. thrust 1.0 is the vehicle's maximum thrust
    send_vision_pose: bool = False  # forward the estimator's pose as VISION_POSITION_ESTIMATE (see vision_observer)
    system_id: int = 1  # ours: a companion computer shares the vehicle's system id...
    component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER  # ...with its own component id
    target_system: int = 1
    target_component: int = 1  # MAV_COMP_ID_AUTOPILOT1
    setpoint_rate_hz: float = 20.0  # keep-alive of the newest command (PX4 needs > 2 Hz, ArduPilot < 1 s gaps)
    heartbeat_rate_hz: float = 1.0
    imu_rate_hz: float = 200.0  # requested with MAV_CMD_SET_MESSAGE_INTERVAL (the sim's IMU rate)
    attitude_rate_hz: float = 50.0
    status_rate_hz: float = 5.0
    service_rate_hz: float = 100.0  # the I/O loop; the lockstep step
    link_timeout_s: float = 0.3  # no valid message for this long: link lost
    heartbeat_timeout_s: float = 3.0  # no HEARTBEAT for this long: link lost
    connect_timeout_s: float = 5.0  # the first HEARTBEAT must arrive within this
    ack_timeout_s: float = 0.5
    command_retries: int = 3
    state_timeout_s: float = 2.0  # the HEARTBEAT must confirm a mode or arming change within this
    offboard_warmup_s: float = 1.2  # PX4: stream setpoints this long before asking for OFFBOARD (> 1 s)
    command_hold_s: float = 1.0  # armed, a command not renewed for this long is no longer repeated
    max_yaw_lead_rad: float = 0.5  # the integrated yaw setpoint stays this close to the reported yaw
    set_thrust_option: bool = True  # ArduPilot: set GUID_OPTIONS bit 3 when it is missing (else refuse to arm)
    realtime: bool = False  # sim only: pace the lockstep to the wall clock
    emulator: VehicleSimParams = field(default_factory=VehicleSimParams)  # url 'sim' only: the emulated vehicle

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        rules_for(self.autopilot)
        if not self.url:
            raise ValueError("url: give a MAVLink URL (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, a serial "
                             "device) or 'sim'")
        if self.hover_thrust_ratio is not None and not 0.0 < self.hover_thrust_ratio < 1.0:
            raise ValueError(f"hover_thrust_ratio: must be in (0, 1), got {self.hover_thrust_ratio}")
        for name in ("setpoint_rate_hz", "heartbeat_rate_hz", "imu_rate_hz", "attitude_rate_hz", "status_rate_hz",
                     "service_rate_hz", "link_timeout_s", "heartbeat_timeout_s", "connect_timeout_s",
                     "ack_timeout_s", "state_timeout_s", "offboard_warmup_s", "command_hold_s", "max_yaw_lead_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if self.command_retries < 0:
            raise ValueError(f"command_retries: must be >= 0, got {self.command_retries}")
        if self.setpoint_rate_hz <= 2.0:
            raise ValueError(f"setpoint_rate_hz: PX4 leaves OFFBOARD below 2 Hz; stream faster, got "
                             f"{self.setpoint_rate_hz}")
        if self.autopilot == "px4" and self.offboard_warmup_s <= 1.0:
            raise ValueError(f"offboard_warmup_s: PX4 needs the stream for more than 1 s, got {self.offboard_warmup_s}")
        slowest = 1.0 / min(self.imu_rate_hz, self.attitude_rate_hz)
        if not max(2.0 * slowest, 2.0 / self.service_rate_hz) < self.link_timeout_s <= 0.5:
            raise ValueError(f"link_timeout_s: must exceed two periods of the fastest streams and be at most 0.5 s, "
                             f"got {self.link_timeout_s}")
        if self.heartbeat_timeout_s <= 1.0 / self.heartbeat_rate_hz:
            raise ValueError("heartbeat_timeout_s: must exceed the heartbeat period")
        for name in ("system_id", "component_id", "target_system", "target_component"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name}: must be 1..255, got {getattr(self, name)}")
        self.emulator.validate()


@dataclass
class LinkStats:
    """Counters of the link since it was opened."""

    messages: int = 0  # valid messages from the autopilot
    crc_errors: int = 0
    framing_errors: int = 0  # bytes that are not part of a frame
    malformed: int = 0  # a frame that does not decode (length, flags)
    unknown: int = 0  # well-formed frames of a message id the dialect does not define
    other_sources: int = 0  # valid messages from other systems/components (ignored)
    lost: int = 0  # gaps in the autopilot's sequence numbers
    acks: int = 0
    command_resends: int = 0
    imu_rejected: int = 0  # IMU messages without accelerometer/gyro fields
    setpoints_sent: int = 0

    @property
    def rx_errors(self) -> int:
        return self.crc_errors + self.framing_errors + self.malformed + self.unknown

    def count_bad(self, reason: str) -> None:
        if "CRC" in reason:
            self.crc_errors += 1
        elif "prefix" in reason:
            self.framing_errors += 1
        else:
            self.malformed += 1


class _Writer:
    """The file object pymavlink writes packed frames to."""

    def __init__(self, transport: Transport) -> None:
        self._transport = transport

    def write(self, frame: bytes) -> None:
        self._transport.write(frame)


class MavlinkBackend(LinkBackend):
    """PX4 (OFFBOARD) or ArduPilot (GUIDED_NOGPS) attitude control over MAVLink 2, real link or emulator."""

    description = "PX4 / ArduPilot over MAVLink 2: SET_ATTITUDE_TARGET offboard control (real link or emulator)"
    Params = MavlinkParams
    display_name = "MAVLink"
    real_link = "a real link"
    kill_fault = "peer_kill"

    def __init__(self, params: MavlinkParams | None = None, vehicle: VehicleParams | None = None,
                 world: World | None = None, seed: int = 0) -> None:
        self._init_link(params or MavlinkParams(), vehicle)
        params, vehicle = self.params, self.vehicle
        self.rules: AutopilotRules = rules_for(params.autopilot)
        self.hover_ratio = params.hover_thrust_ratio or vehicle.hover_thrust_n / vehicle.max_thrust_n
        self.stats = LinkStats()
        self._peer: VehiclePeer | None = None
        self.transport: Transport | None = None
        # what the autopilot told us
        self.armed: bool | None = None
        self.custom_mode: int | None = None
        self.battery_v: float | None = None
        self.params_seen: dict[str, float] = {}
        self.last_rx_s: float | None = None
        self.last_heartbeat_s: float | None = None
        self._imu: list[ImuSample] = []
        self._attitude: AttitudeEstimate | None = None
        self._yaw_reported: float | None = None
        self._imu_time, self._att_time = VehicleTime(), VehicleTime()
        self._last_imu_t = -math.inf
        self._last_read_t = -math.inf
        self._acks: dict[int, tuple[int, float]] = {}
        self._last_seq: int | None = None
        # what we send
        self._command = AttitudeCommand.idle()
        self._yaw_sp: float | None = None
        self._last_write_s = -math.inf
        self._last_setpoint_tx_s = -math.inf
        self._next_heartbeat_s = -math.inf
        self._stale_logged = False
        self._sequencing = False  # arming or mode change in progress: stream regardless of command_hold_s
        self._connected = False
        self._vision_resets = 0
        try:
            if params.url == "sim":
                self._peer = VehiclePeer(params.autopilot, params.emulator, vehicle, world, seed)
                self.transport = UdpTransport(f"udpout:{LOOPBACK}:{self._peer.port}", LOOPBACK, self._peer.port,
                                              listen=False)
                self._clock = LockstepClock(self._peer, self.transport, self._service, 1.0 / params.service_rate_hz,
                                            self._peer.sim.params.physics_rate_hz, params.realtime)
            else:
                self.transport = open_transport(params.url)
                self._clock = WallClock()
            self.mav = mavlink.MAVLink(_Writer(self.transport), params.system_id, params.component_id)
            self.parser = mavlink.MAVLink(None)
            self.parser.robust_parsing = True
            self._start_io_thread("mavlink-io")
            self._connect()
        except Exception:
            self.close()
            raise

    @property
    def emulated(self) -> VehiclePeer | None:
        return self._peer

    # -- HAL contract ---------------------------------------------------------------------------------------
    def read(self) -> SensorBatch:
        with self._lock:
            self._check_open()
            t = self._clock.now()
            imu, self._imu = tuple(self._imu), []
            att, self._attitude = self._attitude, None
            frames = self._camera_frames()
            self._last_read_t = t
            link = self.link_health(t)
            self._note_link(t)  # the log line is never later than what the caller sees
            return SensorBatch(t_s=t, imu=imu, frames=frames, attitude=att,
                               battery_v=self.battery_v if link.connected else None, link=link,
                               armed=bool(self.armed))

    def write(self, cmd: AttitudeCommand) -> None:
        with self._lock:
            self._check_open()
            t = self._clock.now()
            cmd = self.clamp(cmd)
            dt = min(max(0.0, t - self._last_write_s), 1.0 / self.params.setpoint_rate_hz * 4.0)
            self._integrate_yaw(cmd.yaw_rate_rad_s, dt)
            self._command = cmd
            self._last_write_s = t
            self._stale_logged = False
            self._send_setpoint(t)

    def arm(self) -> None:
        with self._lock:
            self._check_open()
            if not self.link_health(self._clock.now()).connected:
                raise HalError("cannot arm: no link to the autopilot")
            if self.armed and self.rules.in_control(self.custom_mode):
                return
            self._begin_sequence()
        try:
            if self.rules.thrust_option is not None:
                self._ensure_thrust_option()
            if self.rules.stream_before_mode and not self.rules.in_control(self.custom_mode):
                self._wait_until(lambda: False, self.params.offboard_warmup_s)  # the stream runs meanwhile
            if not self.rules.in_control(self.custom_mode):
                self._change(ap.MAV_CMD_DO_SET_MODE, self.rules.mode_command(),
                             lambda: self.rules.in_control(self.custom_mode),
                             f"switch to {self.rules.mode_name(self.rules.control_mode)}")
            if not self.armed:
                self._change(ap.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0, 0.0), lambda: bool(self.armed), "arm")
        finally:
            with self._lock:
                self._end_sequence()
        log.info("t=%.2f MAVLink %s armed in %s", self._clock.now(), self.rules.name,
                 self.rules.mode_name(self.custom_mode))

    def disarm(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._command = AttitudeCommand.idle()
            if self.armed is False:
                return
            if not self.link_health(self._clock.now()).connected:
                log.warning("t=%.2f MAVLink disarm with the link down: sent blind", self._clock.now())
                self._send_command_long(ap.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, float(ap.FORCE_ARM_DISARM)), 0)
                return
            self._begin_sequence()
        try:
            self._change(ap.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, float(ap.FORCE_ARM_DISARM), 0.0),
                         lambda: self.armed is False, "disarm")
            log.info("t=%.2f MAVLink %s disarmed", self._clock.now(), self.rules.name)
        except HalError as exc:
            log.error("t=%.2f MAVLink %s", self._clock.now(), exc)
        finally:
            with self._lock:
                self._end_sequence()

    def limits(self) -> CommandLimits:
        v = self.vehicle
        return CommandLimits(max_tilt_rad=v.max_tilt_rad, max_yaw_rate_rad_s=v.max_yaw_rate_rad_s,
                             max_thrust_n=min(v.max_thrust_n, v.hover_thrust_n / self.hover_ratio))

    def _inject_own_fault(self, name: str, params: dict[str, float]) -> bool:
        """unknown_messages (count): well-formed frames of message ids the dialect does not define."""
        if name != "unknown_messages":
            return False
        self._peer.unknown_next(int(params.get("count", 1)))
        return True

    # -- beyond the contract ---------------------------------------------------------------------------------
    @property
    def peer(self) -> VehiclePeer | None:
        """The in-process emulated vehicle (None on a real link)."""
        return self._peer

    def link_health(self, t_s: float) -> LinkHealth:
        last = self.last_rx_s if self.last_rx_s is not None else 0.0
        connected = (not self._closed and self.transport is not None and self.transport.alive
                     and self.last_rx_s is not None and t_s - self.last_rx_s <= self.params.link_timeout_s + 1e-9
                     and self.last_heartbeat_s is not None
                     and t_s - self.last_heartbeat_s <= self.params.heartbeat_timeout_s + 1e-9)
        return LinkHealth(connected=connected, last_rx_s=last, rx_errors=self.stats.rx_errors)

    def send_vision_pose(self, t_capture_s: float, r_I: Sequence[float], R_IH: Sequence[Sequence[float]],
                         reset: bool = False) -> None:
        """VISION_POSITION_ESTIMATE of a pose in I (z down: MAVLink's local NED frame, no conversion)."""
        with self._lock:
            self._check_open()
            if reset:
                self._vision_resets = (self._vision_resets + 1) % 256
            roll, pitch, yaw = euler_from_matrix(R_IH)
            covariance = [math.nan] + [0.0] * 20  # "If unknown, assign NaN value to first element"
            self.mav.vision_position_estimate_send(int(round(t_capture_s * 1e6)), float(r_I[0]), float(r_I[1]),
                                                   float(r_I[2]), roll, pitch, yaw, covariance, self._vision_resets)

    def vision_observer(self, record: StepRecord) -> None:
        """An executive observer: forwards each step's newest good pose when `send_vision_pose` is on."""
        pose = getattr(record, "pose", None)
        if not self.params.send_vision_pose or pose is None or not pose.has_pose or pose.R_IH is None:
            return
        realign = getattr(record, "realign", None)
        try:
            self.send_vision_pose(pose.t_capture_s, pose.r_I, pose.R_IH, reset=bool(realign and realign.applied))
        except HalError:
            pass

    # -- receiving -------------------------------------------------------------------------------------------
    def _service(self, t_s: float) -> None:
        """One I/O step at t: decode everything received, note link changes, send what is due."""
        with self._lock:
            if self._closed:
                return
            if self._peer is not None:
                data = self.transport.read_until_total(self._peer.tx_bytes, timeout_s=2.0)
            else:
                data = self.transport.read_available()
            if data:
                for msg in self.parser.parse_buffer(data) or []:
                    self._handle(msg, t_s)
            self._note_link(t_s)
            self._periodic(t_s)

    def _handle(self, msg: mavlink.MAVLink_message, t_s: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.stats.count_bad(str(getattr(msg, "reason", "")))
            return
        if kind.startswith("UNKNOWN"):
            self.stats.unknown += 1
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.params.target_system, self.params.target_component):
            self.stats.other_sources += 1
            return
        self.stats.messages += 1
        self._count_sequence(msg.get_seq())
        self.last_rx_s = t_s
        if kind == "HEARTBEAT":
            self._heartbeat(msg, t_s)
        elif kind == "ATTITUDE":
            t = self._att_time.host_time(msg.time_boot_ms * 1e-3, t_s)
            self._attitude = AttitudeEstimate(max(t, self._last_read_t + 1e-6), msg.roll, msg.pitch, msg.yaw)
            self._yaw_reported = msg.yaw
        elif kind == "HIGHRES_IMU":
            if msg.fields_updated & HIGHRES_IMU_ACCEL_GYRO != HIGHRES_IMU_ACCEL_GYRO:
                self.stats.imu_rejected += 1
                return
            self._imu_sample(msg.time_usec * 1e-6, t_s, (msg.xacc, msg.yacc, msg.zacc),
                             (msg.xgyro, msg.ygyro, msg.zgyro))
        elif kind == "SCALED_IMU":
            self._imu_sample(msg.time_boot_ms * 1e-3, t_s,
                             tuple(milli_g_to_m_s2(v) for v in (msg.xacc, msg.yacc, msg.zacc)),
                             tuple(mrad_s_to_rad_s(v) for v in (msg.xgyro, msg.ygyro, msg.zgyro)))
        elif kind == "SYS_STATUS":
            if msg.voltage_battery != UINT16_UNKNOWN:
                self.battery_v = msg.voltage_battery / 1000.0
        elif kind == "BATTERY_STATUS":
            volts = battery_status_volts(msg.voltages, getattr(msg, "voltages_ext", ()))
            if volts is not None:
                self.battery_v = volts
        elif kind == "COMMAND_ACK":
            if getattr(msg, "target_system", 0) in (0, self.params.system_id):
                self.stats.acks += 1
                self._acks[msg.command] = (msg.result, t_s)
        elif kind == "PARAM_VALUE":
            name = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
            self.params_seen[name.rstrip("\x00")] = float(msg.param_value)
        elif kind == "STATUSTEXT":
            text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else str(msg.text)
            log.log(SEVERITY_LEVELS.get(msg.severity, logging.INFO), "t=%.2f autopilot says: %s", t_s,
                    text.rstrip("\x00"))

    def _heartbeat(self, msg: mavlink.MAVLink_heartbeat_message, t_s: float) -> None:
        armed = bool(msg.base_mode & ap.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.custom_mode is not None and msg.custom_mode != self.custom_mode:
            log.info("t=%.2f MAVLink %s mode %s -> %s", t_s, self.rules.name, self.rules.mode_name(self.custom_mode),
                     self.rules.mode_name(msg.custom_mode))
        if self.armed is not None and armed != self.armed:
            log.info("t=%.2f MAVLink %s reports %s", t_s, self.rules.name, "armed" if armed else "disarmed")
        self.armed, self.custom_mode = armed, msg.custom_mode
        self.last_heartbeat_s = t_s

    def _imu_sample(self, stamp_s: float, t_rx_s: float, accel: Sequence[float], gyro: Sequence[float]) -> None:
        """Stamped on the host clock; strictly increasing and after the previous read()."""
        t = self._imu_time.host_time(stamp_s, t_rx_s)
        t = max(t, self._last_imu_t + 1e-6, self._last_read_t + 1e-6)
        self._last_imu_t = t
        self._imu.append(ImuSample(t, tuple(float(v) for v in accel), tuple(float(v) for v in gyro)))

    def _count_sequence(self, seq: int) -> None:
        if self._last_seq is not None:
            self.stats.lost += (seq - self._last_seq - 1) % 256
        self._last_seq = seq

    def _note_link(self, t_s: float) -> None:
        connected = self.link_health(t_s).connected
        if connected != self._connected:
            if connected:
                log.info("t=%.2f MAVLink link up on %s (%s)", t_s, self._link_name(), self.rules.name)
            else:
                log.warning("t=%.2f MAVLink link lost on %s: %s", t_s, self._link_name(), self._loss_reason(t_s))
            self._connected = connected

    def _loss_reason(self, t_s: float) -> str:
        if self.transport.error:
            return self.transport.error
        if self.last_rx_s is None:
            return "nothing received yet"
        if t_s - self.last_rx_s > self.params.link_timeout_s:
            return f"no message for {t_s - self.last_rx_s:.2f} s"
        return f"no heartbeat for {t_s - (self.last_heartbeat_s or 0.0):.2f} s"

    def _link_name(self) -> str:
        return f"{self.transport.url} (emulator)" if self._peer is not None else self.params.url

    # -- sending -----------------------------------------------------------------------------------------------
    def _periodic(self, t_s: float) -> None:
        if t_s >= self._next_heartbeat_s - 1e-9:
            self._next_heartbeat_s = t_s + 1.0 / self.params.heartbeat_rate_hz
            self.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
        if t_s - self._last_setpoint_tx_s >= 1.0 / self.params.setpoint_rate_hz - 1e-9:
            self._keepalive(t_s)

    def _keepalive(self, t_s: float) -> None:
        """Repeat the newest command; armed, not once the executive stopped renewing it."""
        if self.armed and not self._sequencing and t_s - self._last_write_s > self.params.command_hold_s:
            if not self._stale_logged:
                log.warning("t=%.2f MAVLink no new command for %.1f s: setpoint stream stopped, the autopilot's "
                            "failsafe takes over", t_s, self.params.command_hold_s)
                self._stale_logged = True
            return
        self._send_setpoint(t_s)

    def _integrate_yaw(self, yaw_rate_rad_s: float, dt_s: float) -> None:
        """yaw* = the autopilot's yaw + the integrated yaw-rate command, kept within max_yaw_lead_rad of it."""
        reported = self._yaw_reported
        if self._yaw_sp is None or not self.armed:
            self._yaw_sp = reported if reported is not None else 0.0
        sp = wrap_angle(self._yaw_sp + yaw_rate_rad_s * dt_s)
        if reported is not None:
            lead = wrap_angle(sp - reported)
            lead = min(self.params.max_yaw_lead_rad, max(-self.params.max_yaw_lead_rad, lead))
            sp = wrap_angle(reported + lead)
        self._yaw_sp = sp

    def _send_setpoint(self, t_s: float) -> None:
        if self._yaw_sp is None:
            self._integrate_yaw(0.0, 0.0)
        c = self._command
        sp = self.rules.setpoint(c.roll_rad, c.pitch_rad, self._yaw_sp, c.yaw_rate_rad_s, c.thrust_n,
                                 self.vehicle.hover_thrust_n, self.hover_ratio)
        self.mav.set_attitude_target_send(int(t_s * 1000.0) & 0xFFFFFFFF, self.params.target_system,
                                          self.params.target_component, sp.type_mask, sp.q, 0.0, 0.0,
                                          sp.body_yaw_rate, sp.thrust)
        self.stats.setpoints_sent += 1
        self._last_setpoint_tx_s = t_s

    def _send_command_long(self, command: int, params: tuple[float, ...], confirmation: int) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.params.target_system, self.params.target_component, command,
                                   confirmation, *p)

    def _begin_sequence(self) -> None:
        """Arming or disarming: stream the idle command, yaw at the reported yaw."""
        self._sequencing = True
        self._command = AttitudeCommand.idle()
        self._yaw_sp = None
        self._last_write_s = self._clock.now()

    def _end_sequence(self) -> None:
        self._sequencing = False
        self._command = AttitudeCommand.idle()
        self._last_write_s = self._clock.now()  # the idle command counts as renewed

    # -- commands ----------------------------------------------------------------------------------------------
    def command(self, command: int, params: tuple[float, ...] = ()) -> int | None:
        """COMMAND_LONG with retries: the final MAV_RESULT, or None when no COMMAND_ACK came."""
        result = None
        attempt = 0
        while attempt <= self.params.command_retries:
            with self._lock:
                self._check_open()
                self._acks.pop(command, None)
                self._send_command_long(command, params, attempt)
            deadline = self._clock.now() + self.params.ack_timeout_s
            while True:
                got = self._wait_until(lambda: command in self._acks, deadline - self._clock.now())
                if not got:
                    break
                with self._lock:
                    result, _ = self._acks.pop(command)
                if result != mavlink.MAV_RESULT_IN_PROGRESS:
                    break
                deadline = self._clock.now() + self.params.ack_timeout_s
            if result is not None and result not in (mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                                     mavlink.MAV_RESULT_IN_PROGRESS):
                return result
            attempt += 1
            if attempt <= self.params.command_retries:
                self.stats.command_resends += 1
                if result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                    self._wait_until(lambda: False, self.params.ack_timeout_s)
        return result

    def _change(self, command: int, params: tuple[float, ...], done: Callable[[], bool], what: str) -> None:
        """A command that must be ACCEPTED and then show in the HEARTBEAT; HalError otherwise."""
        result = self.command(command, params)
        if result is None:
            raise HalError(f"{what}: no COMMAND_ACK from the autopilot after {self.params.command_retries + 1} tries")
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise HalError(f"{what}: the autopilot answered {RESULT_NAMES.get(result, result)}")
        if not self._wait_until(done, self.params.state_timeout_s):
            raise HalError(f"{what}: accepted, but the HEARTBEAT did not show it within "
                           f"{self.params.state_timeout_s:.1f} s")

    def _ensure_thrust_option(self) -> None:
        """ArduPilot: SET_ATTITUDE_TARGET.thrust is a climb rate unless GUID_OPTIONS bit 3 is set."""
        name, bit = self.rules.thrust_option
        value = self._read_param(name)
        if value is None:
            raise HalError(f"cannot arm: no PARAM_VALUE for {name}")
        if int(value) & bit:
            return
        if not self.params.set_thrust_option:
            raise HalError(f"cannot arm: {name}={int(value)} makes SET_ATTITUDE_TARGET.thrust a climb rate; "
                           f"set bit {bit} (thrust as thrust) or enable set_thrust_option")
        for _ in range(self.params.command_retries + 1):
            with self._lock:
                self.params_seen.pop(name, None)
                self.mav.param_set_send(self.params.target_system, self.params.target_component, name.encode(),
                                        float(int(value) | bit), mavlink.MAV_PARAM_TYPE_INT32)
            if self._wait_until(lambda: name in self.params_seen, self.params.ack_timeout_s) \
                    and int(self.params_seen[name]) & bit:
                log.info("t=%.2f MAVLink set %s=%d (thrust as thrust)", self._clock.now(), name,
                         int(self.params_seen[name]))
                return
            self.stats.command_resends += 1
        raise HalError(f"cannot arm: {name} did not take bit {bit}")

    def _read_param(self, name: str) -> float | None:
        for _ in range(self.params.command_retries + 1):
            with self._lock:
                self.params_seen.pop(name, None)
                self.mav.param_request_read_send(self.params.target_system, self.params.target_component,
                                                 name.encode(), -1)
            if self._wait_until(lambda: name in self.params_seen, self.params.ack_timeout_s):
                return self.params_seen[name]
            self.stats.command_resends += 1
        return None

    # -- waiting on the link -------------------------------------------------------------------------------------
    def _wait_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Let the link run until done() or the timeout: lockstep steps, or wall-clock sleeps."""
        t_end = self._clock.now() + timeout_s
        step = 1.0 / self.params.service_rate_hz
        while True:
            with self._lock:
                if done():
                    return True
                if self._closed or self._clock.now() >= t_end - 1e-9:
                    return False
            if self._peer is not None:
                self._clock.sleep_until(min(t_end, self._clock.now() + step))
            else:
                time.sleep(min(step, max(0.0, t_end - self._clock.now())))

    def _connect(self) -> None:
        """Prove the link: a HEARTBEAT from the autopilot, then ask for the streams we read."""
        with self._lock:
            self._periodic(self._clock.now())
        if not self._wait_until(lambda: self.last_heartbeat_s is not None, self.params.connect_timeout_s):
            raise HalError(f"no HEARTBEAT from autopilot {self.params.target_system}:{self.params.target_component} "
                           f"on {self._link_name()} within {self.params.connect_timeout_s:.1f} s")
        for msg_id, rate in ((ap.MSG_ATTITUDE, self.params.attitude_rate_hz),
                             (self.rules.imu_message, self.params.imu_rate_hz),
                             (ap.MSG_SYS_STATUS, self.params.status_rate_hz)):
            result = self.command(ap.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), 1e6 / rate))
            if result != mavlink.MAV_RESULT_ACCEPTED:
                log.warning("MAVLink SET_MESSAGE_INTERVAL(%d, %.0f Hz): %s", msg_id, rate,
                            "no answer" if result is None else RESULT_NAMES.get(result, result))
        self._wait_until(lambda: self._attitude is not None, 4.0 / self.params.attitude_rate_hz)

    def _io_loop(self) -> None:
        """Wall-clock mode: service the link at the service rate until closed."""
        period = 1.0 / self.params.service_rate_hz
        while not self._stop.is_set():
            self._service(self._clock.now())
            if self.transport is None or not self.transport.alive:
                self._stop.wait(period)
            else:
                self.transport.wait_readable(period)

