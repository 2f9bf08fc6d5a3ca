"""The ETH HL interface (``asctec_mav_framework``): host <-> HL processor frames and packed structs.

Host -> HLP: ``'a' '*' '>'`` size, packet id, flag, payload, CRC16(id, flag, payload) LE; a flag with
bit 0 set asks for an ACK packet echoing the flag. HLP -> host: ``0xFF 0x09`` size, packet id,
payload, CRC16(id, payload) LE (protocol notes, section 2). Pure encode/decode; no I/O.
"""

from __future__ import annotations

import struct
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from typing import ClassVar, Union

from hal.asctec.codec_ll import RxError
from hal.asctec.crc import crc16

HOST_START = b"a*>"
DEVICE_START = b"\xff\x09"
MAX_PACKET = 256  # bytes including the header

# Packet ids (HL_interface.h).
PACKET_IMU = 0x01
PACKET_STATUS = 0x02
PACKET_RC = 0x04
PACKET_CONTROL_LL = 0x06
PACKET_MOTORS = 0x09
PACKET_BAUDRATE = 0x0A
PACKET_TIMESYNC = 0x0C
PACKET_SUBSCRIPTION = 0x0F
PACKET_ACK = 0x11
PACKET_CONFIG = 0x12

COMM_ACK = 0x01

FLIGHTMODE_ACC = 0x01
FLIGHTMODE_HEIGHT = 0x03
FLIGHTMODE_GPS = 0x07
SERIALINTERFACE_ENABLED_BIT = 0x20
SERIALINTERFACE_ACTIVE_BIT = 0x40

MODE_STATE_ESTIMATION_OFF = 0x01
MODE_POSCTRL_OFF = 0x10
MODE_POSCTRL_LL = 0x20
MODE_POSCTRL_HL = 0x40

AXIS_PITCH = 0x01
AXIS_ROLL = 0x02
AXIS_YAW = 0x04
AXIS_THRUST = 0x08
AXIS_ATTITUDE_THRUST = AXIS_PITCH | AXIS_ROLL | AXIS_YAW | AXIS_THRUST

MOTORS_OFF = -1
MOTORS_STOPPING = 0
MOTORS_STARTING = 1
MOTORS_ON = 2

CMD_MAX_PERIOD_S = 0.1  # the HLP's command watchdog window: the host must stream CONTROL_LL at >= 10 Hz


class _Packed:
    """A packed little-endian struct: a dataclass whose field order is the wire order."""

    FORMAT: ClassVar[str] = ""
    ID: ClassVar[int] = 0

    def pack(self) -> bytes:
        return struct.pack(self.FORMAT, *(getattr(self, f.name) for f in fields(self)))

    @classmethod
    def size(cls) -> int:
        return struct.calcsize(cls.FORMAT)

    @classmethod
    def unpack(cls, payload: bytes):
        return cls(*struct.unpack(cls.FORMAT, payload))


@dataclass(frozen=True)
class HliImu(_Packed):
    """HLI_IMU, 32 bytes, ENU: acc in mg, rates 0.015 deg/s, angles deg*100 (yaw 0..36000), pressure height mm.

    The layout of the HL firmware from March 2012 to 2013: HL_interface.h@0f7e30a1 ends the struct at
    ``int16_t differential_height``.
    """

    FORMAT: ClassVar[str] = "<q3h3h2hHih"
    ID: ClassVar[int] = PACKET_IMU
    timestamp: int = 0
    acc_x: int = 0
    acc_y: int = 0
    acc_z: int = 0
    ang_vel_roll: int = 0
    ang_vel_pitch: int = 0
    ang_vel_yaw: int = 0
    ang_roll: int = 0
    ang_pitch: int = 0
    ang_yaw: int = 0
    height: int = 0
    differential_height: int = 0


@dataclass(frozen=True)
class HliImuMotors(HliImu):
    """HLI_IMU, 38 bytes: the 32-byte fields, then the six motor speeds (0..200 each).

    The framework's current layout: HL_interface.h@c132196 appends ``/// motor speeds uint8_t
    motors[6];``, which sdk.c fills with ``RO_ALL_Data.motor_rpm[i]`` ("RPM measurements (0..200)",
    original_hl_sdk_2.0/sdk.h; quadrotor: front, rear, left, right, then two unused).
    """

    FORMAT: ClassVar[str] = "<q3h3h2hHih6B"
    motors: tuple[int, ...] = (0,) * 6

    def pack(self) -> bytes:
        values = [getattr(self, f.name) for f in fields(self) if f.name != "motors"]
        return struct.pack(self.FORMAT, *values, *self.motors)

    @classmethod
    def unpack(cls, payload: bytes) -> "HliImuMotors":
        values = struct.unpack(cls.FORMAT, payload)
        return cls(*values[:12], motors=tuple(values[12:]))


HLI_IMU_LAYOUTS: dict[int, type[HliImu]] = {HliImu.size(): HliImu, HliImuMotors.size(): HliImuMotors}


@dataclass(frozen=True)
class HliStatus(_Packed):
    """HLI_STATUS, 46 bytes: battery mV, modes, flight mode bits, motor state (-1 off .. 2 on), packet counters."""

    FORMAT: ClassVar[str] = "<qh5H2ib2Ibq"
    ID: ClassVar[int] = PACKET_STATUS
    timestamp: int = 0
    battery_voltage: int = 0
    state_estimation: int = 0
    position_control: int = 0
    flight_mode: int = 0
    flight_time: int = 0
    cpu_load: int = 0
    debug1: int = 0
    debug2: int = 0
    motors: int = MOTORS_OFF
    rx_packets: int = 0
    rx_packets_good: int = 0
    have_SSDK_parameters: int = 0
    timesync_offset: int = 0


@dataclass(frozen=True)
class HliRcData(_Packed):
    """HLI_RCDATA, 24 bytes: 0 pitch, 1 roll, 2 thrust, 3 yaw, 4 serial switch, 5 mode; each 0..4095."""

    FORMAT: ClassVar[str] = "<q8H"
    ID: ClassVar[int] = PACKET_RC
    timestamp: int = 0
    channel: tuple[int, ...] = (0,) * 8

    def pack(self) -> bytes:
        return struct.pack(self.FORMAT, self.timestamp, *self.channel)

    @classmethod
    def unpack(cls, payload: bytes) -> "HliRcData":
        values = struct.unpack(cls.FORMAT, payload)
        return cls(values[0], tuple(values[1:]))


@dataclass(frozen=True)
class HliCmdLl(_Packed):
    """HLI_CMD_LL (CONTROL_LL), 8 bytes, ENU: x pitch, y roll, yaw rate (sticks +-2047), z thrust 0..4096."""

    FORMAT: ClassVar[str] = "<4h"
    ID: ClassVar[int] = PACKET_CONTROL_LL
    x: int = 0
    y: int = 0
    yaw: int = 0
    z: int = 0

    def range_error(self) -> str | None:
        """Why the HLP refuses these values, or None when they are in range."""
        for name in ("x", "y", "yaw"):
            if not -2047 <= getattr(self, name) <= 2047:
                return f"{name} {getattr(self, name)} outside -2047..2047"
        if not 0 <= self.z <= 4096:
            return f"z {self.z} outside 0..4096"
        return None


@dataclass(frozen=True)
class HliMotors(_Packed):
    FORMAT: ClassVar[str] = "<B"
    ID: ClassVar[int] = PACKET_MOTORS
    motors: int = 0  # 0 stop, 1 start


@dataclass(frozen=True)
class HliConfig(_Packed):
    FORMAT: ClassVar[str] = "<4H"
    ID: ClassVar[int] = PACKET_CONFIG
    mode_state_estimation: int = MODE_STATE_ESTIMATION_OFF
    mode_position_control: int = MODE_POSCTRL_OFF
    position_control_axis_enable: int = 0
    battery_warning_voltage: int = 0  # mV


@dataclass(frozen=True)
class HliSubscription(_Packed):
    """Stream periods in ms, 0 = off."""

    FORMAT: ClassVar[str] = "<6H"
    ID: ClassVar[int] = PACKET_SUBSCRIPTION
    imu: int = 20
    rcdata: int = 100
    ssdk_debug: int = 0
    gps: int = 0
    ekf_state: int = 0
    mag: int = 0


@dataclass(frozen=True)
class HliBaudrate(_Packed):
    FORMAT: ClassVar[str] = "<2I"
    ID: ClassVar[int] = PACKET_BAUDRATE
    state: int = 0
    baudrate: int = 0


@dataclass(frozen=True)
class HliAck(_Packed):
    FORMAT: ClassVar[str] = "<B"
    ID: ClassVar[int] = PACKET_ACK
    ack_packet: int = 0


STRUCTS: dict[int, type] = {cls.ID: cls for cls in (HliImu, HliStatus, HliRcData, HliCmdLl, HliMotors, HliConfig,
                                                      HliSubscription, HliBaudrate, HliAck)}
LAYOUTS: dict[int, dict[int, type]] = {packet_id: {cls.size(): cls} for packet_id, cls in STRUCTS.items()}
LAYOUTS[PACKET_IMU] = dict(HLI_IMU_LAYOUTS)  # identified by its length: 32 or 38 bytes


# -- encoding -----------------------------------------------------------------------------------------
def encode_host_frame(packet_id: int, payload: bytes, flag: int = 0) -> bytes:
    """Host -> HLP frame; CRC16 over id, flag and payload (init 0xFF)."""
    if not 1 <= len(payload) <= MAX_PACKET - 8:
        raise ValueError(f"payload of {len(payload)} bytes does not fit an HL packet")
    body = bytes([packet_id & 0xFF, flag & 0xFF]) + payload
    return HOST_START + bytes([len(payload)]) + body + struct.pack("<H", crc16(body))


def encode_device_frame(packet_id: int, payload: bytes) -> bytes:
    """HLP -> host frame; CRC16 over id and payload (init 0xFF)."""
    body = bytes([packet_id & 0xFF]) + payload
    return DEVICE_START + bytes([len(payload)]) + body + struct.pack("<H", crc16(body))


def encode_packet(packet, flag: int = 0) -> bytes:
    """A struct from this module as a host frame."""
    return encode_host_frame(packet.ID, packet.pack(), flag)


# -- parsing ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Packet:
    packet_id: int
    payload: bytes
    flag: int = 0  # host frames only

    def decode(self):
        """The struct for a known id in the layout its size names, else None."""
        cls = LAYOUTS.get(self.packet_id, {}).get(len(self.payload))
        return None if cls is None else cls.unpack(self.payload)


PacketEvent = Union[Packet, RxError]


class _FrameParser(ABC):
    """Common state machine: preamble, size, header bytes, payload, CRC; resynchronises on any error."""

    def __init__(self, start: bytes, header_after_size: int) -> None:
        self._start = start
        self._extra = header_after_size  # id (+ flag)
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[PacketEvent]:
        self._buf += data
        buf = self._buf
        out: list[PacketEvent] = []
        i = 0
        skipped = 0
        n0 = len(self._start)
        while True:
            j = buf.find(self._start, i)
            if j < 0:
                keep = max(i, len(buf) - (n0 - 1))
                skipped += keep - i
                i = keep
                break
            skipped += j - i
            i = j
            head = n0 + 1 + self._extra
            if len(buf) - i < head:
                break
            size = buf[i + n0]
            if size < 1 or size + head + 2 > MAX_PACKET:
                skipped, out = self._garbage(out, skipped)
                out.append(RxError("length", f"size {size}"))
                i += 1
                continue
            end = i + head + size + 2
            if len(buf) < end:
                break
            body = bytes(buf[i + n0 + 1:end - 2])
            (crc,) = struct.unpack_from("<H", buf, end - 2)
            skipped, out = self._garbage(out, skipped)
            if crc != crc16(body):
                out.append(RxError("crc", f"packet 0x{body[0]:02x}"))
                i += 1
                continue
            out.append(self._packet(body))
            i = end
        if skipped:
            out.append(RxError("garbage", f"{skipped} bytes skipped"))
        del buf[:i]
        return out

    @staticmethod
    def _garbage(out: list[PacketEvent], skipped: int) -> tuple[int, list[PacketEvent]]:
        if skipped:
            out.append(RxError("garbage", f"{skipped} bytes skipped"))
        return 0, out

    @abstractmethod
    def _packet(self, body: bytes) -> Packet:
        """The packet of a frame body (id, [flag,] payload) whose CRC matched."""


class HostFrameParser(_FrameParser):
    """What the HLP firmware's ``parseRxFifo`` does with the host's bytes."""

    def __init__(self) -> None:
        super().__init__(HOST_START, 2)

    def _packet(self, body: bytes) -> Packet:
        return Packet(body[0], body[2:], flag=body[1])


class DeviceFrameParser(_FrameParser):
    """What the host's state machine does with the HLP's bytes."""

    def __init__(self) -> None:
        super().__init__(DEVICE_START, 1)

    def _packet(self, body: bytes) -> Packet:
        return Packet(body[0], body[1:])
