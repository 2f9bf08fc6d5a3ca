"""The AscTec backend's and its emulator's parameters, as named in a mission's `backend.params`.

Kept apart from the backend and the emulator so that a mission can be read and checked, and the
backend configured for a real port, without loading the emulator or the simulator under it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hal.asctec import codec_hl as hl
from hal.asctec import codec_ll as ll
from hal.asctec.scaling import LL_FIRMWARES, ThrustCurve
from hal.simparams import SimParams

LL_REPLY_BYTES = {ll.PD_LLSTATUS: 16 + 11, ll.PD_IMUCALCDATA: 92 + 11, ll.PD_RCDATA: 33 + 11}
LL_CTRL_BYTES, LL_POLL_BYTES, LL_ACK_BYTES = 17, 6, 5
HL_FRAME_BYTES = 6  # 0xFF 0x09, size, id, CRC16
HL_RC_BYTES, HL_STATUS_BYTES, HL_CMD_BYTES = 24 + HL_FRAME_BYTES, 46 + HL_FRAME_BYTES, 8 + 8
HL_IMU_SIZES = tuple(sorted(hl.HLI_IMU_LAYOUTS))  # 32 (HL firmware 2012-2013), 38 (current, with motors[6])
SUPPORTED_BAUD = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
MAX_LINE_LOAD = 0.8  # of the line's byte rate (8N1: baud / 10)


@dataclass(frozen=True)
class EmulatorParams:
    """The emulated vehicle: its world (SimParams), the R/C transmitter, firmware timings, link faults."""

    sim: SimParams = field(default_factory=SimParams)
    serial_switch_on: bool = True  # R/C channel 5: serial interface enabled
    rc_pilot_descent_m_s: float = 0.3  # [assumption] the safety pilot lands at this rate when serial is not in control
    gesture_hold_s: float = 0.5  # [assumption] how long the start/stop gesture must be held
    ll_command_timeout_s: float = 0.5  # [assumption] LL falls back to the R/C sticks without CTRL_INPUT
    hl_status_period_s: float = 0.5  # HLI_STATUS every 500 SDK loops
    hl_motor_sequence_s: float = 1.5  # the HLP plays the stick gesture for at most this long
    ll_firmware: str = "from2012"  # the LL's telemetry sign convention (hal.asctec.scaling.LL_FIRMWARES)
    hl_imu_bytes: int = 38  # the HL firmware's HLI_IMU: 38 (current, with motors[6]) or 32 (2012-2013)
    thrust_curve: ThrustCurve | None = None  # the vehicle's true curve; None: the backend's
    corrupt_probability: float = 0.0  # per reply frame: flip one bit
    drop_probability: float = 0.0  # per reply frame: never sent

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        self.sim.validate()
        if not 0.0 < self.rc_pilot_descent_m_s < self.sim.physics.crash_speed_m_s:
            raise ValueError(f"rc_pilot_descent_m_s: must be in (0, crash speed), got {self.rc_pilot_descent_m_s}")
        for name in ("gesture_hold_s", "ll_command_timeout_s", "hl_status_period_s", "hl_motor_sequence_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("corrupt_probability", "drop_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must be in [0, 1], got {getattr(self, name)}")
        _check_firmware(self.ll_firmware, self.hl_imu_bytes, allow_any_imu=False)
        if self.thrust_curve is not None:
            self.thrust_curve.validate()


def _check_firmware(ll_firmware: str, hl_imu_bytes: int | None, allow_any_imu: bool) -> None:
    if ll_firmware not in LL_FIRMWARES:
        raise ValueError(f"ll_firmware: must be one of {', '.join(LL_FIRMWARES)}, got {ll_firmware!r}")
    if hl_imu_bytes not in HL_IMU_SIZES and not (allow_any_imu and hl_imu_bytes is None):
        raise ValueError(f"hl_imu_bytes: must be one of {', '.join(map(str, HL_IMU_SIZES))}"
                         f"{' or empty (by length)' if allow_any_imu else ''}, got {hl_imu_bytes!r}")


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
    # LL: the telemetry sign convention of the LL firmware generation, "from2012" (current: body FRD) or
    # "pre2012" (CCNY's mapping); checked at rest before arming where the vehicle stands tilted enough
    ll_firmware: str = "from2012"
    hl_imu_bytes: int | None = None  # HL: the HLI_IMU layout, 38 or 32 bytes; None: either, by its length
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
        _check_firmware(self.ll_firmware, self.hl_imu_bytes, allow_any_imu=True)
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
        imu_bytes = (self.hl_imu_bytes or max(HL_IMU_SIZES)) + HL_FRAME_BYTES
        down = self.poll_rate_hz * imu_bytes + self.rc_rate_hz * HL_RC_BYTES + 2.0 * HL_STATUS_BYTES
        return self.command_rate_hz * HL_CMD_BYTES, down
