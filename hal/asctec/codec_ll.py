"""The AscTec LL serial protocol (``LL_serial_0``): command strings, framed replies and their structs.

Host -> vehicle: ``>*>p`` + uint16 request mask (poll), ``>*>di`` + CTRL_INPUT (12 bytes, checksum
0xAAAA + sum), ``>*>me`` (emergency stop), ``>*>w?`` (waypoints, not used indoors). Vehicle -> host:
``>*>`` uint16 length, uint8 descriptor, payload, uint16 CRC16(payload), ``<#<``; commands are
acknowledged with ``>a`` descriptor ``a<``. Little-endian, packed (protocol notes, section 1).
Pure encode/decode functions and byte-stream parsers; no I/O.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, fields
from typing import ClassVar, Union

from hal.asctec.crc import crc16

START = b">*>"
STOP = b"<#<"
ACK_START = b">a"
ACK_STOP = b"a<"
MAX_PAYLOAD = 250  # ASCTEC_PACKET_MAX_SIZE (UPenn driver)

# Packet descriptors (telemetry.h).
PD_IMURAWDATA = 0x01
PD_LLSTATUS = 0x02
PD_IMUCALCDATA = 0x03
PD_CTRLOUT = 0x11
PD_RCDATA = 0x15
PD_CTRLINPUT = 0x17

# Request mask bits for ">*>p" (telemetry.cpp).
REQ_LL_STATUS = 0x0001
REQ_IMU_RAWDATA = 0x0002
REQ_IMU_CALCDATA = 0x0004
REQ_RC_DATA = 0x0008
REQ_CONTROLLER_OUTPUT = 0x0010

# CTRL_INPUT.ctrl axis bits: an axis whose bit is 0 stays on the R/C sticks.
CTRL_PITCH = 0x01
CTRL_ROLL = 0x02
CTRL_YAW = 0x04
CTRL_THRUST = 0x08
CTRL_HEIGHT = 0x10
CTRL_GPS = 0x20
CTRL_ATTITUDE_THRUST = CTRL_PITCH | CTRL_ROLL | CTRL_YAW | CTRL_THRUST
CTRL_VALID_BITS = 0x3F

# LL_STATUS.flightMode bits (HL_interface.h values; 97 = 0x61 is "SERIAL LINK ACTIVE").
FLIGHTMODE_ACC = 0x01
FLIGHTMODE_SERIAL_ENABLED = 0x20
FLIGHTMODE_SERIAL_ACTIVE = 0x40

RC_SERIAL_SWITCH_CHANNEL = 4  # channel[4] > 2048: serial interface enabled
RC_SWITCH_THRESHOLD = 2048

CHECKSUM_SEED = 0xAAAA

# The motor start/stop gesture: thrust at the bottom, yaw stick at full deflection (a toggle).
STICK_GESTURE_YAW = 2047  # ETH's HL firmware (sdk.c)
STICK_GESTURE_YAW_CCNY = -2047  # CCNY's toggle message (asctec_proc.cpp)


def _int16(value: int) -> int:
    value &= 0xFFFF
    return value - 0x10000 if value & 0x8000 else value


class _Struct:
    """A little-endian packed C struct: a dataclass whose field order is the wire order."""

    FORMAT: ClassVar[str] = ""

    def pack(self) -> bytes:
        return struct.pack(self.FORMAT, *(getattr(self, f.name) for f in fields(self)))

    @classmethod
    def size(cls) -> int:
        return struct.calcsize(cls.FORMAT)

    @classmethod
    def unpack(cls, payload: bytes):
        return cls(*struct.unpack(cls.FORMAT, payload[:cls.size()]))


@dataclass(frozen=True)
class LlStatus(_Struct):
    """LL_STATUS (0x02), 16 bytes: battery in mV, checksum-error counter, motor state, flight mode."""

    FORMAT: ClassVar[str] = "<hhhhbbbbhh"
    battery_voltage_1: int = 0
    battery_voltage_2: int = 0
    status: int = 0
    cpu_load: int = 0
    compass_enabled: int = 0
    chksum_error: int = 0
    flying: int = 0
    motors_on: int = 0
    flightMode: int = 0
    up_time: int = 0


@dataclass(frozen=True)
class ImuCalcData(_Struct):
    """IMU_CALCDATA (0x03), 92 bytes: the LL's attitude (1/1000 deg), rates (1/64.8 deg/s), accelerations (1/10000 g)."""

    FORMAT: ClassVar[str] = "<6i6h2ii3ii3i4i"
    angle_nick: int = 0
    angle_roll: int = 0
    angle_yaw: int = 0
    angvel_nick: int = 0
    angvel_roll: int = 0
    angvel_yaw: int = 0
    acc_x_calib: int = 0
    acc_y_calib: int = 0
    acc_z_calib: int = 0
    acc_x: int = 0
    acc_y: int = 0
    acc_z: int = 0
    acc_angle_nick: int = 0
    acc_angle_roll: int = 0
    acc_absolute_value: int = 0
    Hx: int = 0
    Hy: int = 0
    Hz: int = 0
    mag_heading: int = 0
    speed_x: int = 0
    speed_y: int = 0
    speed_z: int = 0
    height: int = 0
    dheight: int = 0
    dheight_reference: int = 0
    height_reference: int = 0


@dataclass(frozen=True)
class RcData(_Struct):
    """RC_DATA (0x15), 33 bytes packed: receiver channels raw and scaled 0..4095, reception lock."""

    FORMAT: ClassVar[str] = "<16HB"
    channels: tuple[int, ...] = (0,) * 16  # channels_in[8] then channels_out[8]
    lock: int = 0

    def pack(self) -> bytes:
        return struct.pack(self.FORMAT, *self.channels, self.lock)

    @classmethod
    def unpack(cls, payload: bytes) -> "RcData":
        values = struct.unpack(cls.FORMAT, payload[:cls.size()])
        return cls(tuple(values[:16]), values[16])

    @property
    def channels_in(self) -> tuple[int, ...]:
        return self.channels[:8]

    @property
    def channels_out(self) -> tuple[int, ...]:
        return self.channels[8:]

    @property
    def serial_switch_on(self) -> bool:
        return self.channels_out[RC_SERIAL_SWITCH_CHANNEL] > RC_SWITCH_THRESHOLD


@dataclass(frozen=True)
class CtrlInput:
    """CTRL_INPUT, the 12 bytes after ``>*>di``: sticks -2047..2047, thrust 0..4095, axis bits, checksum."""

    pitch: int
    roll: int
    yaw: int
    thrust: int
    ctrl: int
    chksum: int | None = None  # None: computed on encoding

    FORMAT: ClassVar[str] = "<6h"

    @staticmethod
    def checksum_of(pitch: int, roll: int, yaw: int, thrust: int, ctrl: int) -> int:
        """pitch + roll + yaw + thrust + ctrl + (short)0xAAAA in 16-bit arithmetic, as int16."""
        return _int16(pitch + roll + yaw + thrust + ctrl + CHECKSUM_SEED)

    @property
    def expected_chksum(self) -> int:
        return self.checksum_of(self.pitch, self.roll, self.yaw, self.thrust, self.ctrl)

    @property
    def checksum_ok(self) -> bool:
        return self.chksum is not None and _int16(self.chksum) == self.expected_chksum

    def range_error(self) -> str | None:
        """Why the LL would refuse these values, or None when they are in range."""
        for name in ("pitch", "roll", "yaw"):
            if not -2047 <= getattr(self, name) <= 2047:
                return f"{name} {getattr(self, name)} outside -2047..2047"
        if not 0 <= self.thrust <= 4095:
            return f"thrust {self.thrust} outside 0..4095"
        if self.ctrl & ~CTRL_VALID_BITS:
            return f"ctrl 0x{self.ctrl & 0xFFFF:04x} has unknown bits"
        return None

    def pack(self) -> bytes:
        chk = self.expected_chksum if self.chksum is None else self.chksum
        return struct.pack(self.FORMAT, self.pitch, self.roll, self.yaw, self.thrust, self.ctrl, _int16(chk))

    @classmethod
    def unpack(cls, payload: bytes) -> "CtrlInput":
        return cls(*struct.unpack(cls.FORMAT, payload[:12]))


STRUCTS: dict[int, type] = {PD_LLSTATUS: LlStatus, PD_IMUCALCDATA: ImuCalcData, PD_RCDATA: RcData}
REQUEST_DESCRIPTORS: tuple[tuple[int, int], ...] = (
    (REQ_LL_STATUS, PD_LLSTATUS), (REQ_IMU_CALCDATA, PD_IMUCALCDATA), (REQ_RC_DATA, PD_RCDATA))
"""Request bits the emulator answers, in bit order, with the descriptor of each reply."""


def payload_sizes(descriptor: int) -> tuple[int, ...]:
    """Accepted payload lengths: the packed size, and for RC_DATA also its C size with tail padding."""
    size = STRUCTS[descriptor].size()
    return (size, size + 1) if descriptor == PD_RCDATA else (size,)


# -- encoding -----------------------------------------------------------------------------------------
def encode_poll(mask: int) -> bytes:
    """``>*>p`` + the request bitmask, LSB first: the vehicle answers one frame per set bit."""
    return b">*>p" + struct.pack("<H", mask & 0xFFFF)


def encode_ctrl_input(cmd: CtrlInput) -> bytes:
    """``>*>di`` + CTRL_INPUT."""
    return b">*>di" + cmd.pack()


def encode_estop() -> bytes:
    return b">*>me"


def encode_frame(descriptor: int, payload: bytes) -> bytes:
    """A vehicle -> host frame: start, length, descriptor, payload, CRC16 over the payload, stop."""
    return START + struct.pack("<HB", len(payload), descriptor) + payload + struct.pack("<H", crc16(payload)) + STOP


def encode_ack(descriptor: int) -> bytes:
    """``>a`` descriptor ``a<``: a command was received correctly."""
    return ACK_START + bytes([descriptor]) + ACK_STOP


# -- host side: parsing the vehicle's byte stream --------------------------------------------------------
@dataclass(frozen=True)
class Frame:
    descriptor: int
    payload: bytes


@dataclass(frozen=True)
class Ack:
    descriptor: int


@dataclass(frozen=True)
class RxError:
    """A rejected frame or a run of bytes that is not a frame."""

    kind: str  # "crc", "stop", "length", "garbage"
    detail: str = ""


ReplyEvent = Union[Frame, Ack, RxError]


class ReplyParser:
    """Splits the vehicle's bytes into frames and acks; anything else is reported, skipped and resynchronised."""

    HEADER = 6  # start, length, descriptor

    def __init__(self) -> None:
        self._buf = bytearray()
        self._garbage = 0

    def feed(self, data: bytes) -> list[ReplyEvent]:
        """The frames, acks and errors in the bytes received so far; an incomplete frame waits for more."""
        self._buf += data
        out: list[ReplyEvent] = []
        buf = self._buf
        i = 0
        while True:
            j = buf.find(b">", i)
            if j < 0:
                self._garbage += len(buf) - i
                i = len(buf)
                break
            self._garbage += j - i
            i = j
            if len(buf) - i < 2:
                break
            following = self._ack_at(buf, i, out) if buf[i + 1] == ord("a") else self._frame_at(buf, i, out)
            if following is None:
                break
            i = following
        del buf[:i]
        self._flush_garbage(out)
        return out

    def _ack_at(self, buf: bytearray, i: int, out: list[ReplyEvent]) -> int | None:
        """An ack ``>a<d>a<`` at i: where the next event starts, None when more bytes are needed."""
        if len(buf) - i < 5:
            return None
        if buf[i + 3:i + 5] == ACK_STOP:
            self._flush_garbage(out)
            out.append(Ack(buf[i + 2]))
            return i + 5
        self._garbage += 1
        return i + 1

    def _frame_at(self, buf: bytearray, i: int, out: list[ReplyEvent]) -> int | None:
        """A ``>*>`` frame at i: where the next event starts, None when more bytes are needed."""
        if len(buf) - i < 3:
            return None
        if buf[i:i + 3] != START:
            self._garbage += 1
            return i + 1
        if len(buf) - i < self.HEADER:
            return None
        length, descriptor = struct.unpack_from("<HB", buf, i + 3)
        if length > MAX_PAYLOAD:
            self._flush_garbage(out)
            out.append(RxError("length", f"length {length} > {MAX_PAYLOAD}"))
            return i + 1
        end = i + self.HEADER + length + 5
        if len(buf) < end:
            return None
        payload = bytes(buf[i + self.HEADER:i + self.HEADER + length])
        (crc,) = struct.unpack_from("<H", buf, i + self.HEADER + length)
        self._flush_garbage(out)
        if crc != crc16(payload):
            out.append(RxError("crc", f"descriptor 0x{descriptor:02x}"))
            return i + 1
        if buf[end - 3:end] != STOP:
            out.append(RxError("stop", f"descriptor 0x{descriptor:02x}"))
            return i + 1
        if descriptor in STRUCTS and length not in payload_sizes(descriptor):
            out.append(RxError("length", f"descriptor 0x{descriptor:02x} with {length} bytes"))
            return end
        out.append(Frame(descriptor, payload))
        return end

    def _flush_garbage(self, out: list[ReplyEvent]) -> None:
        if self._garbage:
            out.append(RxError("garbage", f"{self._garbage} bytes skipped"))
            self._garbage = 0


# -- device side: parsing the host's command strings -------------------------------------------------------
@dataclass(frozen=True)
class Poll:
    mask: int


@dataclass(frozen=True)
class Control:
    cmd: CtrlInput


@dataclass(frozen=True)
class EmergencyStop:
    pass


@dataclass(frozen=True)
class Unsupported:
    command: str


CommandEvent = Union[Poll, Control, EmergencyStop, Unsupported, RxError]
WAYPOINT_SIZE = 28  # the WAYPOINT struct after ">*>ws"


class CommandParser:
    """Splits the host's bytes into ``>*>`` commands, as the LL's serial receive routine does."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[CommandEvent]:
        self._buf += data
        buf = self._buf
        out: list[CommandEvent] = []
        i = 0
        skipped = 0
        while True:
            j = buf.find(START, i)
            if j < 0:
                keep = max(i, len(buf) - 2)  # a start string may be split across reads
                skipped += keep - i
                i = keep
                break
            skipped += j - i
            i = j
            if len(buf) - i < 4:
                break
            c1 = chr(buf[i + 3])
            need = {"p": 6, "d": 17, "m": 5, "w": 5}.get(c1)
            if need is None:
                skipped += 1
                i += 1
                continue
            if len(buf) - i < need:
                break
            c2 = chr(buf[i + 4]) if need >= 5 else ""
            if skipped:
                out.append(RxError("garbage", f"{skipped} bytes skipped"))
                skipped = 0
            if c1 == "p":
                out.append(Poll(struct.unpack_from("<H", buf, i + 4)[0]))
                i += 6
            elif c1 == "d" and c2 == "i":
                out.append(Control(CtrlInput.unpack(bytes(buf[i + 5:i + 17]))))
                i += 17
            elif c1 == "m" and c2 == "e":
                out.append(EmergencyStop())
                i += 5
            elif c1 == "w" and c2 in "sglhe":
                extra = WAYPOINT_SIZE if c2 == "s" else 0
                if len(buf) - i < 5 + extra:
                    break
                out.append(Unsupported(f"w{c2}"))
                i += 5 + extra
            else:
                out.append(RxError("garbage", f"unknown command {c1!r}{c2!r}"))
                i += 3
        if skipped:
            out.append(RxError("garbage", f"{skipped} bytes skipped"))
        del buf[:i]
        return out
