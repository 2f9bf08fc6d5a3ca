"""AscTec Pelican behind the HAL: the LL serial protocol or the ETH HL interface over a serial port.

SI units stop here: commands become stick counts (0.025 deg, 0.12 deg/s, the thrust curve's counts),
telemetry counts become ImuSample / AttitudeEstimate / volts (hal.asctec.scaling).

Two ways to run:

* ``port: emulator`` starts the device emulator (hal.asctec.emulator) in-process on a pty and opens
  the pty's slave end with pyserial. The backend's clock is then the emulator's simulated clock,
  run in lockstep (`LockstepClock`): each step first lets the emulator read every byte the backend
  wrote, service it, integrate the physics and queue its replies, then lets the backend read every
  byte the emulator wrote, decode it and send what is due (polls, command keep-alive). The byte
  counts on both sides make the exchange deterministic although the kernel moves pty bytes
  asynchronously, so a seed gives the same flight as the sim backend, much faster than real time.
  The AscTec link carries no camera: in emulator mode frames, the camera calibration and the ground
  truth (evaluation channel) come from the emulated world through a side channel; on hardware a
  separate camera driver would provide frames and there is no ground truth.
* ``port: /dev/ttyUSB0`` (any device path) uses the wall clock and a background thread that polls
  and streams at the configured rates; no camera, no evaluation channel, no fault injection.
"""

from __future__ import annotations

import logging
import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Callable

from hal.asctec import codec_hl as hl
from hal.asctec import codec_ll as ll
from hal.asctec import scaling
from hal.asctec.emulator import Emulator, EmulatorParams
from hal.asctec.scaling import ThrustCurve
from hal.lockstep import LockstepClock
from hal.backend import HalError, WallClock
from hal.linkbackend import LinkBackend
from hal.world import World
from hal.types import AttitudeCommand, AttitudeEstimate, CommandLimits, ImuSample, LinkHealth, SensorBatch
from hal.vehicle import VehicleParams
from hal.wire.transport import SerialTransport

log = logging.getLogger("hal.asctec")

LL_REPLY_BYTES = {ll.PD_LLSTATUS: 16 + 11, ll.PD_IMUCALCDATA: 92 + 11, ll.PD_RCDATA: 33 + 11}
LL_CTRL_BYTES, LL_POLL_BYTES, LL_ACK_BYTES = 17, 6, 5
HL_IMU_BYTES, HL_RC_BYTES, HL_STATUS_BYTES, HL_CMD_BYTES = 32 + 6, 24 + 6, 46 + 6, 8 + 8
SUPPORTED_BAUD = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
MAX_LINE_LOAD = 0.8  # of the line's byte rate (8N1: baud / 10)


@dataclass(frozen=True)
class AscTecParams:
    """Backend parameters, as named in a mission's `backend.params`."""

    transport: str = "ll"  # "ll": LL serial protocol (polled); "hl": ETH HL interface (subscribed)
    port: str = "emulator"  # a serial device path, or "emulator" for the in-process emulator on a pty
    baud: int = 230400
    poll_rate_hz: float = 100.0  # IMU_CALCDATA polls (LL) / HLI_IMU subscription (HL); the lockstep step
    status_rate_hz: float = 20.0  # LL_STATUS polls (LL; the HL sends its status every 0.5 s)
    rc_rate_hz: float = 5.0  # RC_DATA polls / HLI_RCDATA subscription
    command_rate_hz: float = 20.0  # the newest command is repeated at least this often (HL watchdog: >= 10 Hz)
    command_hold_s: float = 1.0  # with motors on, a command not renewed for this long is no longer repeated
    link_timeout_s: float = 0.25  # no valid frame for this long: link lost
    connect_timeout_s: float = 1.5  # the HL sends its status every 0.5 s
    ack_timeout_s: float = 0.2  # HL: wait this long for an ACK before resending (5 tries)
    gesture_repeat_s: float = 0.2  # LL: the start/stop gesture is resent this often...
    gesture_timeout_s: float = 3.0  # ...until LL_STATUS shows the new motor state, at most this long
    battery_warning_v: float = 10.2  # HL: HLI_CONFIG.battery_warning_voltage
    thrust_curve: ThrustCurve = field(default_factory=ThrustCurve)
    realtime: bool = False  # emulator only: pace the lockstep to the wall clock
    emulator: EmulatorParams = field(default_factory=EmulatorParams)

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.transport not in ("ll", "hl"):
            raise ValueError(f"transport: must be 'll' or 'hl', got {self.transport!r}")
        if not self.port:
            raise ValueError("port: give a serial device path or 'emulator'")
        if self.baud not in SUPPORTED_BAUD:
            raise ValueError(f"baud: must be one of {', '.join(map(str, SUPPORTED_BAUD))}, got {self.baud}")
        for name in ("poll_rate_hz", "status_rate_hz", "rc_rate_hz", "command_rate_hz", "command_hold_s",
                     "link_timeout_s", "connect_timeout_s", "ack_timeout_s", "gesture_repeat_s",
                     "gesture_timeout_s", "battery_warning_v"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("status_rate_hz", "rc_rate_hz"):
            if getattr(self, name) > self.poll_rate_hz:
                raise ValueError(f"{name}: {getattr(self, name)} exceeds poll_rate_hz {self.poll_rate_hz}")
        if self.transport == "hl" and self.command_rate_hz < 20.0:
            raise ValueError(f"command_rate_hz: the HL watchdog needs a new CONTROL_LL in every 100 ms window; "
                             f"stream at >= 20 Hz, got {self.command_rate_hz}")
        if self.transport == "hl" and 1000.0 / self.poll_rate_hz < 1.0:
            raise ValueError(f"poll_rate_hz: HL subscriptions are whole milliseconds, got {self.poll_rate_hz}")
        if not 2.0 / self.poll_rate_hz < self.link_timeout_s <= 0.5:
            raise ValueError(f"link_timeout_s: must exceed two poll periods and be at most 0.5 s, "
                             f"got {self.link_timeout_s}")
        if self.gesture_repeat_s >= self.gesture_timeout_s:
            raise ValueError("gesture_repeat_s: must be shorter than gesture_timeout_s")
        load = max(self.line_bytes_per_s()) / (self.baud / 10.0)
        if load > MAX_LINE_LOAD:
            raise ValueError(f"baud: {self.baud} carries {self.baud // 10} bytes/s but the rates need "
                             f"{max(self.line_bytes_per_s()):.0f} ({load:.0%}); lower the rates or raise the baud")
        self.thrust_curve.validate()
        self.emulator.validate()

    def line_bytes_per_s(self) -> tuple[float, float]:
        """(host -> vehicle, vehicle -> host) bytes per second at the configured rates."""
        if self.transport == "ll":
            down = (self.poll_rate_hz * LL_REPLY_BYTES[ll.PD_IMUCALCDATA] + self.status_rate_hz
                    * LL_REPLY_BYTES[ll.PD_LLSTATUS] + self.rc_rate_hz * LL_REPLY_BYTES[ll.PD_RCDATA]
                    + self.command_rate_hz * LL_ACK_BYTES)
            return self.poll_rate_hz * LL_POLL_BYTES + self.command_rate_hz * LL_CTRL_BYTES, down
        down = self.poll_rate_hz * HL_IMU_BYTES + self.rc_rate_hz * HL_RC_BYTES + 2.0 * HL_STATUS_BYTES
        return self.command_rate_hz * HL_CMD_BYTES, down


@dataclass
class LinkStats:
    """Counters of the link since it was opened, host side and as the vehicle reports them."""

    frames: int = 0
    acks: int = 0
    crc_errors: int = 0
    framing_errors: int = 0  # bad start/stop/length, bytes that are not part of a frame
    malformed: int = 0  # CRC correct but the payload does not fit its descriptor
    missed_replies: int = 0  # polled frames that never came / gaps in the HL IMU stream
    acks_missing: int = 0  # HL requests sent again because no ACK came
    vehicle_rx_errors: int = 0  # LL_STATUS.chksum_error / HLI_STATUS rx_packets - rx_packets_good

    @property
    def rx_errors(self) -> int:
        return self.crc_errors + self.framing_errors + self.malformed

    def count(self, error: ll.RxError) -> None:
        if error.kind == "crc":
            self.crc_errors += 1
        else:
            self.framing_errors += 1


class _Session(ABC):
    """The host side of one protocol: what to send when, and what the received bytes mean."""

    def __init__(self, params: AscTecParams, transport: SerialTransport, stats: LinkStats) -> None:
        self.params = params
        self.transport = transport
        self.stats = stats
        self.imu: list[ImuSample] = []
        self.attitude: AttitudeEstimate | None = None
        self.battery_v: float | None = None
        self.motors_on: bool | None = None
        self.serial_switch_on: bool | None = None
        self.last_rx_s: float | None = None
        self._last_imu_t = -math.inf

    def stamp_imu(self, t_s: float) -> float:
        """Strictly increasing sample times (two samples decoded at one instant are 1 us apart)."""
        t_s = max(t_s, self._last_imu_t + 1e-6)
        self._last_imu_t = t_s
        return t_s

    def open(self) -> None:
        """The first bytes on a fresh link, before any poll or command."""

    @abstractmethod
    def on_bytes(self, data: bytes, t_s: float) -> None:
        """Decode received bytes as of time t."""

    @abstractmethod
    def periodic(self, t_s: float) -> None:
        """Send the polls / requests due at t."""

    @abstractmethod
    def send_counts(self, cmd: AttitudeCommand) -> bool:
        """Send one attitude command, converted to counts."""

    @abstractmethod
    def send_release(self) -> None:
        """Hand the axes back to the R/C transmitter (closing)."""


class _LlSession(_Session):
    """LL serial protocol: ``>*>p`` polls on a schedule, ``>*>di`` commands with acks."""

    def __init__(self, params: AscTecParams, transport: SerialTransport, stats: LinkStats) -> None:
        super().__init__(params, transport, stats)
        self.parser = ll.ReplyParser()
        self._poll_period = 1.0 / params.poll_rate_hz
        self._status_every = max(1, round(params.poll_rate_hz / params.status_rate_hz))
        self._rc_every = max(1, round(params.poll_rate_hz / params.rc_rate_hz))
        self._next_poll = 0.0
        self._polls = 0
        self._outstanding = {d: 0 for _, d in ll.REQUEST_DESCRIPTORS}
        self.vehicle_chksum_errors: int | None = None
        self._chksum_base: int | None = None

    def poll(self, mask: int) -> None:
        for bit, descriptor in ll.REQUEST_DESCRIPTORS:
            if mask & bit:
                if self._outstanding[descriptor] > 0:
                    self.stats.missed_replies += self._outstanding[descriptor]
                self._outstanding[descriptor] = 1
        self.transport.write(ll.encode_poll(mask))

    def periodic(self, t_s: float) -> None:
        if t_s < self._next_poll - 1e-9:
            return
        self._next_poll = max(self._next_poll + self._poll_period, t_s + 0.5 * self._poll_period)
        mask = ll.REQ_IMU_CALCDATA
        if self._polls % self._status_every == 0:
            mask |= ll.REQ_LL_STATUS
        if self._polls % self._rc_every == 0:
            mask |= ll.REQ_RC_DATA
        self._polls += 1
        self.poll(mask)

    def send_counts(self, cmd: AttitudeCommand) -> bool:
        pitch, roll, yaw, thrust = scaling.ll_command_counts(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rate_rad_s,
                                                             cmd.thrust_n, self.params.thrust_curve)
        return self.send_ctrl(ll.CtrlInput(pitch, roll, yaw, thrust, ll.CTRL_ATTITUDE_THRUST))

    def send_ctrl(self, cmd: ll.CtrlInput) -> bool:
        return self.transport.write(ll.encode_ctrl_input(cmd))

    def send_gesture(self) -> bool:
        """CCNY's toggle message: thrust 0, yaw full, yaw and thrust axes on serial."""
        return self.send_ctrl(ll.CtrlInput(0, 0, ll.STICK_GESTURE_YAW_CCNY, 0, ll.CTRL_YAW | ll.CTRL_THRUST))

    def send_release(self) -> None:
        self.send_ctrl(ll.CtrlInput(0, 0, 0, 0, 0))

    def on_bytes(self, data: bytes, t_s: float) -> None:
        for ev in self.parser.feed(data):
            if isinstance(ev, ll.RxError):
                self.stats.count(ev)
            elif isinstance(ev, ll.Ack):
                self.stats.acks += 1
                self.last_rx_s = t_s
            else:
                self._frame(ev, t_s)

    def _frame(self, frame: ll.Frame, t_s: float) -> None:
        cls = ll.STRUCTS.get(frame.descriptor)
        if cls is None:
            self.stats.malformed += 1
            return
        self.stats.frames += 1
        self.last_rx_s = t_s
        self._outstanding[frame.descriptor] = max(0, self._outstanding[frame.descriptor] - 1)
        value = cls.unpack(frame.payload)
        if isinstance(value, ll.ImuCalcData):
            roll, pitch, yaw = scaling.ll_angles_si(value.angle_nick, value.angle_roll, value.angle_yaw)
            gyro = scaling.ll_rates_si(value.angvel_nick, value.angvel_roll, value.angvel_yaw)
            accel = scaling.ll_acc_si(value.acc_x_calib, value.acc_y_calib, value.acc_z_calib)
            t = self.stamp_imu(t_s)
            self.imu.append(ImuSample(t, accel, gyro))
            self.attitude = AttitudeEstimate(t, roll, pitch, yaw)
        elif isinstance(value, ll.LlStatus):
            self.battery_v = value.battery_voltage_1 / 1000.0
            self.motors_on = bool(value.motors_on or value.flying)
            self.serial_switch_on = bool(value.flightMode & ll.FLIGHTMODE_SERIAL_ENABLED)
            self._vehicle_errors(value.chksum_error)
        else:
            self.serial_switch_on = value.serial_switch_on

    def _vehicle_errors(self, counter: int) -> None:
        """LL_STATUS.chksum_error is a wrapping char: count its increments."""
        if self._chksum_base is not None:
            self.stats.vehicle_rx_errors += (counter - self._chksum_base) % 256
        self._chksum_base = counter


class _HlSession(_Session):
    """ETH HL interface: CONTROL_LL streamed unacknowledged, configuration and motors with ACK."""

    def __init__(self, params: AscTecParams, transport: SerialTransport, stats: LinkStats) -> None:
        super().__init__(params, transport, stats)
        self.parser = hl.DeviceFrameParser()
        self.acks: set[int] = set()
        self.motors_state: int | None = None
        self._flag = 0
        self._clock_offset = math.inf
        self._imu_period_us = round(1e6 / params.poll_rate_hz / 1000.0) * 1000
        self._last_imu_stamp: int | None = None

    def open(self) -> None:
        """The autobaud character ('a': LSB 1, next bit 0) the HLP measures the baud rate on."""
        self.transport.write(b"a")

    def next_flag(self) -> int:
        """An ACK-requesting flag (LSB set) unique among the recent requests."""
        self._flag = (self._flag + 1) % 128
        return (self._flag << 1) | hl.COMM_ACK

    def send(self, packet, flag: int = 0) -> bool:
        return self.transport.write(hl.encode_packet(packet, flag))

    def subscription(self) -> hl.HliSubscription:
        return hl.HliSubscription(imu=round(1000.0 / self.params.poll_rate_hz),
                                  rcdata=round(1000.0 / self.params.rc_rate_hz))

    def config(self) -> hl.HliConfig:
        return hl.HliConfig(mode_state_estimation=hl.MODE_STATE_ESTIMATION_OFF,
                            mode_position_control=hl.MODE_POSCTRL_OFF,
                            position_control_axis_enable=hl.AXIS_ATTITUDE_THRUST,
                            battery_warning_voltage=round(self.params.battery_warning_v * 1000.0))

    def periodic(self, t_s: float) -> None:
        """The HLP streams on its own; nothing is polled."""

    def send_counts(self, cmd: AttitudeCommand) -> bool:
        x, y, yaw, z = scaling.hl_command_counts(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rate_rad_s, cmd.thrust_n,
                                                 self.params.thrust_curve)
        return self.send(hl.HliCmdLl(x, y, yaw, min(z, scaling.HL_THRUST_MAX_COUNTS)))

    def send_release(self) -> None:
        """Nothing to send: without CONTROL_LL the HLP's watchdog returns the sticks to the R/C."""

    def on_bytes(self, data: bytes, t_s: float) -> None:
        for ev in self.parser.feed(data):
            if isinstance(ev, ll.RxError):
                self.stats.count(ev)
                continue
            packet = ev.decode()
            if packet is None:
                self.stats.malformed += 1
                continue
            self.stats.frames += 1
            self.last_rx_s = t_s
            if isinstance(packet, hl.HliImu):
                self._imu(packet, t_s)
            elif isinstance(packet, hl.HliStatus):
                self.battery_v = packet.battery_voltage / 1000.0
                self.motors_state = packet.motors
                self.motors_on = packet.motors in (hl.MOTORS_ON, hl.MOTORS_STOPPING)
                self.serial_switch_on = bool(packet.flight_mode & hl.SERIALINTERFACE_ENABLED_BIT)
                self.stats.vehicle_rx_errors = packet.rx_packets - packet.rx_packets_good
            elif isinstance(packet, hl.HliRcData):
                self.serial_switch_on = packet.channel[ll.RC_SERIAL_SWITCH_CHANNEL] > ll.RC_SWITCH_THRESHOLD
            elif isinstance(packet, hl.HliAck):
                self.stats.acks += 1
                self.acks.add(packet.ack_packet)

    def _imu(self, packet: hl.HliImu, t_s: float) -> None:
        """Device timestamps mapped to host time with the smallest latency seen (a one-way time sync)."""
        stamp = packet.timestamp
        if self._last_imu_stamp is not None and stamp <= self._last_imu_stamp:
            if self._last_imu_stamp - stamp < 1_000_000:
                self.stats.malformed += 1  # a repeated or reordered sample
                return
            self._last_imu_stamp, self._clock_offset = None, math.inf  # the HLP restarted: sync again
        if self._last_imu_stamp is not None:
            gap = round((stamp - self._last_imu_stamp) / self._imu_period_us)
            self.stats.missed_replies += max(0, gap - 1)
        self._last_imu_stamp = stamp
        self._clock_offset = min(self._clock_offset, t_s - stamp * 1e-6)
        accel, gyro, (roll, pitch, yaw) = scaling.hl_imu_si(
            (packet.acc_x, packet.acc_y, packet.acc_z), (packet.ang_vel_roll, packet.ang_vel_pitch, packet.ang_vel_yaw),
            packet.ang_roll, packet.ang_pitch, packet.ang_yaw)
        t = self.stamp_imu(min(t_s, stamp * 1e-6 + self._clock_offset))
        self.imu.append(ImuSample(t, accel, gyro))
        self.attitude = AttitudeEstimate(t, roll, pitch, yaw)


class AscTecBackend(LinkBackend):
    """AscTec Pelican over the LL serial protocol or the ETH HL interface (real port or emulator)."""

    description = "AscTec Pelican: LL serial protocol or ETH HL interface, on a serial port or the pty emulator"
    Params = AscTecParams
    display_name = "AscTec"
    real_link = "a real port"
    kill_fault = "emulator_kill"

    def __init__(self, params: AscTecParams | None = None, vehicle: VehicleParams | None = None,
                 world: World | None = None, seed: int = 0) -> None:
        self._init_link(params or AscTecParams(), vehicle)
        params, vehicle = self.params, self.vehicle
        self.stats = LinkStats()
        self._emulator: Emulator | None = None
        self.transport: SerialTransport | None = None
        self.session: _Session | None = None
        self._command = AttitudeCommand.idle()
        self._last_write_s = -math.inf
        self._last_cmd_tx_s = -math.inf
        self._stale_logged = False
        self._gesture = False
        self._last_gesture_tx_s = -math.inf
        self._connected = False
        try:
            if params.port == "emulator":
                self._emulator = Emulator(params.transport, params.emulator, vehicle, world, seed,
                                          params.thrust_curve)
                self.transport = SerialTransport(self._emulator.port_path, params.baud)
                self._clock = LockstepClock(self._emulator, self.transport, self._service,
                                            1.0 / params.poll_rate_hz, self._emulator.physics_rate_hz, params.realtime)
            else:
                self.transport = SerialTransport(params.port, params.baud)
                self._clock = WallClock()
            session_cls = _LlSession if params.transport == "ll" else _HlSession
            self.session = session_cls(params, self.transport, self.stats)
            self.session.open()
            self._start_io_thread("asctec-io")
            self._connect()
        except Exception:
            self.close()
            raise

    @property
    def emulated(self) -> Emulator | None:
        return self._emulator

    # -- HAL contract -----------------------------------------------------------------------------------
    def read(self) -> SensorBatch:
        with self._lock:
            self._check_open()
            t = self._clock.now()
            s = self.session
            imu, s.imu = tuple(s.imu), []
            att, s.attitude = s.attitude, None
            frames = self._camera_frames()
            link = self.link_health(t)
            return SensorBatch(t_s=t, imu=imu, frames=frames, attitude=att,
                               battery_v=s.battery_v if link.connected else None, link=link,
                               armed=bool(s.motors_on))

    def write(self, cmd: AttitudeCommand) -> None:
        with self._lock:
            self._check_open()
            self._command = self.clamp(cmd)
            self._last_write_s = self._clock.now()
            self._stale_logged = False
            if not self._gesture:
                self._send_command(self._last_write_s)

    def arm(self) -> None:
        with self._lock:
            self._check_open()
            if not self.link_health(self._clock.now()).connected:
                raise HalError("cannot arm: no link to the vehicle")
            if self.session.serial_switch_on is False:
                raise HalError("cannot arm: the serial-interface switch on the R/C transmitter is off")
            if self.session.motors_on:
                return
            self._command = AttitudeCommand.idle()
        if not self._switch_motors(True):
            raise HalError(f"motors did not start within {self.params.gesture_timeout_s:.1f} s")
        log.info("t=%.2f AscTec motors on", self._clock.now())

    def disarm(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._command = AttitudeCommand.idle()
            if self.session.motors_on is False:
                return
            if not self.link_health(self._clock.now()).connected:
                log.warning("t=%.2f AscTec disarm with the link down: stop gesture sent blind", self._clock.now())
                self._send_stop_blind()
                return
        if self._switch_motors(False):
            log.info("t=%.2f AscTec motors off", self._clock.now())
        else:
            log.error("t=%.2f AscTec motors still reported on %.1f s after the stop request",
                      self._clock.now(), self.params.gesture_timeout_s)

    def limits(self) -> CommandLimits:
        v = self.vehicle
        return CommandLimits(
            max_tilt_rad=min(v.max_tilt_rad, scaling.stick_to_angle(scaling.STICK_MAX)),
            max_yaw_rate_rad_s=min(v.max_yaw_rate_rad_s, scaling.stick_to_yaw_rate(scaling.YAW_COMMAND_MAX)),
            max_thrust_n=min(v.max_thrust_n, self.params.thrust_curve.max_thrust_n))

    def _close_link(self) -> None:
        if self.transport is not None:
            if self.session is not None and self.transport.alive:
                self.session.send_release()
            self.transport.close()

    def _inject_own_fault(self, name: str, params: dict[str, float]) -> bool:
        """serial_switch (on=0/1): the R/C transmitter's serial-interface switch."""
        if name != "serial_switch":
            return False
        self._emulator.set_serial_switch(bool(params.get("on", 0.0)))
        return True

    # -- link state -----------------------------------------------------------------------------------
    @property
    def emulator(self) -> Emulator | None:
        """The in-process emulator (None on a real port)."""
        return self._emulator

    def link_health(self, t_s: float) -> LinkHealth:
        s = self.session
        last = s.last_rx_s if s.last_rx_s is not None else 0.0
        connected = (not self._closed and self.transport.alive and s.last_rx_s is not None
                     and t_s - s.last_rx_s <= self.params.link_timeout_s + 1e-9)
        return LinkHealth(connected=connected, last_rx_s=last, rx_errors=self.stats.rx_errors)

    def _service(self, t_s: float) -> None:
        """One I/O step at t: read and decode everything received, note link changes, send what is due."""
        with self._lock:
            if self._closed:
                return
            transport = self.transport
            if self._emulator is not None:
                data = transport.read_until_total(self._emulator.tx_bytes, timeout_s=2.0)
                data += transport.read_available()
            else:
                chunks = []
                while True:
                    chunk = transport.read_available()
                    if not chunk:
                        break
                    chunks.append(chunk)
                data = b"".join(chunks)
            if data:
                self.session.on_bytes(data, t_s)
            self._note_link(t_s)
            self.session.periodic(t_s)
            if self._gesture:
                if t_s - self._last_gesture_tx_s >= self.params.gesture_repeat_s - 1e-9:
                    self._send_gesture(t_s)
            elif t_s - self._last_cmd_tx_s >= 1.0 / self.params.command_rate_hz - 1e-9:
                self._keepalive(t_s)

    def _note_link(self, t_s: float) -> None:
        connected = self.link_health(t_s).connected
        if connected != self._connected:
            if connected:
                log.info("t=%.2f AscTec %s link up on %s", t_s, self.params.transport, self._port_name())
            else:
                reason = self.transport.error or (f"no valid frame for {t_s - (self.session.last_rx_s or 0.0):.2f} s")
                log.warning("t=%.2f AscTec %s link lost: %s", t_s, self.params.transport, reason)
            self._connected = connected

    def _port_name(self) -> str:
        return f"{self._emulator.port_path} (emulator)" if self._emulator is not None else self.params.port

    def _keepalive(self, t_s: float) -> None:
        """Repeat the newest command; with motors on, not once the executive stopped renewing it."""
        if self.session.motors_on and t_s - self._last_write_s > self.params.command_hold_s:
            if not self._stale_logged:
                log.warning("t=%.2f AscTec no new command for %.1f s: stream stopped, the vehicle's fallback "
                            "takes over", t_s, self.params.command_hold_s)
                self._stale_logged = True
            return
        self._send_command(t_s)

    def _send_command(self, t_s: float) -> None:
        self.session.send_counts(self._command)
        self._last_cmd_tx_s = t_s

    def _send_gesture(self, t_s: float) -> None:
        self.session.send_gesture()
        self._last_gesture_tx_s = t_s

    def _send_stop_blind(self) -> None:
        if isinstance(self.session, _LlSession):
            self.session.send_gesture()
        else:
            self.session.send(hl.HliMotors(0), self.session.next_flag())

    # -- waiting on the link ------------------------------------------------------------------------------
    def _wait_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Let the link run until done() or the timeout: lockstep steps, or wall-clock sleeps."""
        t_end = self._clock.now() + timeout_s
        step = 1.0 / self.params.poll_rate_hz
        while True:
            with self._lock:
                if done():
                    return True
                if self._closed or self._clock.now() >= t_end - 1e-9:
                    return False
            if self._emulator is not None:
                self._clock.sleep_until(self._clock.now() + step)
            else:
                time.sleep(step)

    def _connect(self) -> None:
        """Prove the link before returning: an LL_STATUS answer (LL) or the HL handshake and first IMU."""
        s = self.session
        if isinstance(s, _LlSession):
            with self._lock:
                s.poll(ll.REQ_LL_STATUS | ll.REQ_RC_DATA)
            if not self._wait_until(lambda: s.motors_on is not None, self.params.connect_timeout_s):
                raise HalError(f"no LL_STATUS from {self._port_name()} within {self.params.connect_timeout_s:.1f} s")
        else:
            for name, packet in (("BAUDRATE", hl.HliBaudrate(0, self.params.baud)), ("CONFIG", s.config()),
                                 ("SUBSCRIPTION", s.subscription())):
                if not self._request_with_ack(packet):
                    raise HalError(f"the HL processor on {self._port_name()} did not acknowledge {name}")
            if not self._wait_until(lambda: s.last_rx_s is not None and s.motors_on is not None,
                                    self.params.connect_timeout_s):
                raise HalError(f"no HL status from {self._port_name()} within {self.params.connect_timeout_s:.1f} s")

    def _request_with_ack(self, packet, tries: int = 5) -> bool:
        s = self.session
        for attempt in range(tries):
            with self._lock:
                flag = s.next_flag()
                s.send(packet, flag)
            if self._wait_until(lambda: flag in s.acks, self.params.ack_timeout_s):
                s.acks.discard(flag)
                return True
            self.stats.acks_missing += 1
        return False

    def _switch_motors(self, on: bool) -> bool:
        """Start or stop the motors through the stick gesture (LL) or HLI_MOTORS (HL); True once reported."""
        s = self.session
        timeout = self.params.gesture_timeout_s
        if isinstance(s, _LlSession):
            with self._lock:
                self._gesture = True
                self._send_gesture(self._clock.now())
            try:
                return self._wait_until(lambda: s.motors_on == on, timeout)
            finally:
                with self._lock:
                    self._gesture = False
                    self._command = AttitudeCommand.idle()
                    self._last_write_s = self._clock.now()  # the idle command counts as renewed
                    if not self._closed:
                        self._send_command(self._clock.now())
        t0 = self._clock.now()
        if not self._request_with_ack(hl.HliMotors(1 if on else 0)):
            return False
        remaining = max(0.0, timeout - (self._clock.now() - t0))
        want = hl.MOTORS_ON if on else hl.MOTORS_OFF
        done = self._wait_until(lambda: s.motors_state == want, remaining)
        with self._lock:
            self._command = AttitudeCommand.idle()
            self._last_write_s = self._clock.now()
        return done

    def _io_loop(self) -> None:
        """Wall-clock mode: service the port at the poll rate until closed."""
        period = 1.0 / self.params.poll_rate_hz
        next_t = self._clock.now()
        while not self._stop.is_set():
            self._service(self._clock.now())
            next_t += period
            delay = next_t - self._clock.now()
            if delay < 0:
                next_t = self._clock.now()
                delay = 0.0
            self._stop.wait(delay)

