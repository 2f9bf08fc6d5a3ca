"""The host side of the AscTec protocols: what to send when, and what the received bytes mean.

`LlSession` speaks the LL processor's serial interface (``>*>p`` polls on a schedule, ``>*>di``
commands with acks), `HlSession` the ETH HL interface (subscribed streams, CONTROL_LL streamed,
configuration and motors with ACK). SI units stop here (hal.asctec.scaling); the backend
(hal.asctec.backend) owns the link and the timing.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass

from hal.asctec import codec_hl as hl
from hal.asctec import codec_ll as ll
from hal.asctec import scaling
from hal.asctec.params import AscTecParams
from hal.linkbackend import LinkStats
from hal.types import AttitudeCommand, AttitudeEstimate, BaroSample, ImuSample
from hal.wire.transport import Transport

log = logging.getLogger("hal.asctec")


@dataclass
class AscTecLinkStats(LinkStats):
    """Counters of the link since it was opened, host side and as the vehicle reports them."""

    frames: int = 0
    missed_replies: int = 0  # polled frames that never came / gaps in the HL IMU stream
    acks_missing: int = 0  # HL requests sent again because no ACK came
    vehicle_rx_errors: int = 0  # LL_STATUS.chksum_error / HLI_STATUS rx_packets - rx_packets_good

    def count(self, error: ll.RxError) -> None:
        if error.kind == "crc":
            self.crc_errors += 1
        else:
            self.framing_errors += 1


class RestSignCheck:
    """Whether the telemetry's roll sign agrees with gravity, from samples taken while the motors are off.

    At rest the accelerometer reads f_y = -g sin(roll) cos(pitch) in H. Decoded with the wrong LL
    generation (or from an HL firmware older than the LL's), roll arrives mirrored and f_y has the
    other sign; pitch and acc_x flip together and cannot tell. Only a vehicle standing tilted by more
    than `MIN_TILT_RAD` decides; on level ground the check has no verdict and the configured
    generation stands.
    """

    MIN_TILT_RAD = math.radians(2.0)
    WINDOW = 100  # the newest samples at rest (1 s at the default rate)
    TOLERANCE = 0.4  # of the expected f_y: how far the mean may be from it and still agree

    def __init__(self) -> None:
        self._samples: deque[tuple[float, float, float, float]] = deque(maxlen=self.WINDOW)

    def add(self, roll_rad: float, pitch_rad: float, accel_H: tuple[float, float, float]) -> None:
        self._samples.append((roll_rad, pitch_rad, accel_H[1], accel_H[2]))

    def clear(self) -> None:
        self._samples.clear()

    def verdict(self) -> tuple[str | None, float]:
        """("agrees" / "mirrored" / None: no verdict, the mean roll in rad) over the window."""
        n = len(self._samples)
        if n < self.WINDOW // 2:
            return None, 0.0
        roll, pitch, f_y, f_z = (sum(s[i] for s in self._samples) / n for i in range(4))
        expected = f_z * math.sin(roll) * math.cos(pitch) / max(math.cos(roll) * math.cos(pitch), 1e-6)
        if abs(roll) < self.MIN_TILT_RAD:
            return None, roll
        for name, value in (("agrees", expected), ("mirrored", -expected)):
            if abs(f_y - value) <= self.TOLERANCE * abs(expected):
                return name, roll
        return None, roll


class Session(ABC):
    """The host side of one protocol: what to send when, and what the received bytes mean."""

    def __init__(self, params: AscTecParams, transport: Transport, stats: AscTecLinkStats) -> None:
        self.params = params
        self.transport = transport
        self.stats = stats
        self.imu: list[ImuSample] = []
        self.baro: list[BaroSample] = []
        self.attitude: AttitudeEstimate | None = None
        self.battery_v: float | None = None
        self.motors_on: bool | None = None
        self.serial_switch_on: bool | None = None
        self.last_rx_s: float | None = None
        self.rest = RestSignCheck()
        self._last_imu_t = -math.inf

    def stamp_imu(self, t_s: float) -> float:
        """Strictly increasing sample times (two samples decoded at one instant are 1 us apart)."""
        t_s = max(t_s, self._last_imu_t + 1e-6)
        self._last_imu_t = t_s
        return t_s

    def add_sample(self, t_s: float, accel: tuple[float, float, float], gyro: tuple[float, float, float],
                   angles: tuple[float, float, float], height_m: float) -> None:
        """One decoded IMU packet: the IMU sample, the attitude, the pressure altitude, the rest check."""
        t = self.stamp_imu(t_s)
        self.imu.append(ImuSample(t, accel, gyro))
        self.attitude = AttitudeEstimate(t, *angles)
        self.baro.append(BaroSample(t, height_m))
        if self.motors_on is False:
            self.rest.add(angles[0], angles[1], accel)
        elif self.motors_on:
            self.rest.clear()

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


class LlSession(Session):
    """LL serial protocol: ``>*>p`` polls on a schedule, ``>*>di`` commands with acks."""

    def __init__(self, params: AscTecParams, transport: Transport, stats: AscTecLinkStats) -> None:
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
            axes = scaling.LL_FIRMWARES[self.params.ll_firmware]
            angles = scaling.ll_angles_si(value.angle_nick, value.angle_roll, value.angle_yaw, axes)
            gyro = scaling.ll_rates_si(value.angvel_nick, value.angvel_roll, value.angvel_yaw, axes)
            accel = scaling.ll_acc_si(value.acc_x_calib, value.acc_y_calib, value.acc_z_calib, axes)
            # height_reference: "pressure sensor [mm]" (telemetry.h); height is the fused one
            self.add_sample(t_s, accel, gyro, angles, scaling.mm_to_m(value.height_reference))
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


class HlSession(Session):
    """ETH HL interface: CONTROL_LL streamed unacknowledged, configuration and motors with ACK."""

    def __init__(self, params: AscTecParams, transport: Transport, stats: AscTecLinkStats) -> None:
        super().__init__(params, transport, stats)
        self.parser = hl.DeviceFrameParser()
        self.acks: set[int] = set()
        self.motors_state: int | None = None
        self._flag = 0
        self._clock_offset = math.inf
        self._imu_period_us = round(1e6 / params.poll_rate_hz / 1000.0) * 1000
        self._last_imu_stamp: int | None = None
        self.imu_layout: int | None = None  # the HLI_IMU size the firmware sends (32 or 38), once seen
        self.motor_speeds: tuple[int, ...] | None = None  # HLI_IMU.motors (0..200), 38-byte firmware only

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
        if not self._layout_accepted(packet.size()):
            return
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
        accel, gyro, angles = scaling.hl_imu_si(
            (packet.acc_x, packet.acc_y, packet.acc_z), (packet.ang_vel_roll, packet.ang_vel_pitch, packet.ang_vel_yaw),
            packet.ang_roll, packet.ang_pitch, packet.ang_yaw)
        if isinstance(packet, hl.HliImuMotors):
            self.motor_speeds = packet.motors
        # height: "height from pressure sensor [mm]" (HL_interface.h), LL_1khz_attitude_data.height in sdk.c
        self.add_sample(min(t_s, stamp * 1e-6 + self._clock_offset), accel, gyro, angles,
                        scaling.mm_to_m(packet.height))

    def _layout_accepted(self, size: int) -> bool:
        """The IMU layout the firmware sends, logged once; a layout other than `hl_imu_bytes` is malformed."""
        expected = self.params.hl_imu_bytes
        if self.imu_layout != size:
            self.imu_layout = size
            level = logging.INFO if expected in (None, size) else logging.ERROR
            log.log(level, "AscTec HL: the firmware sends %d-byte HLI_IMU packets%s", size,
                    "" if expected in (None, size) else f", but hl_imu_bytes is {expected}: dropped")
        if expected not in (None, size):
            self.stats.malformed += 1
            return False
        return True
