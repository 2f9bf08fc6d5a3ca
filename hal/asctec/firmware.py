"""The Pelican's firmware as the emulator runs it: the LL processor's core and serial interface, the ETH HL firmware.

`LowLevelCore` is the LL processor: stick inputs from the serial link or the R/C transmitter, the
motor start/stop gesture, attitude and thrust references to the simulated vehicle. `LlDevice` is its
``>*>`` serial interface (polls answered in bit order, CTRL_INPUT checked and acked); `HlDevice` the
HL firmware (frames with CRC and ACK, CONTROL_LL through the 10 Hz watchdog, subscribed streams). The
emulator (hal.asctec.emulator) feeds them the host's bytes and sends their replies.

Modelling choices marked [assumption] are not in the protocol notes (see the emulator's docstring).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hal.asctec import codec_hl as hl
from hal.asctec import codec_ll as ll
from hal.asctec import scaling
from hal.asctec.params import EmulatorParams
from hal.asctec.scaling import ThrustCurve
from hal.backend import HalError
from hal.emulated import BoardSensors, mean_sample
from hal.types import AttitudeCommand, BaroSample, ImuSample

if TYPE_CHECKING:
    from hal.asctec.emulator import Emulator
    from hal.sim.backend import SimBackend

GESTURE_YAW_MIN = 2000  # |yaw stick| at or beyond this is "full yaw" (normal commands stop at 1700)
GESTURE_THRUST_MAX = 100  # thrust stick at the bottom
STICK_CENTRE = 2048
LL_CPU_LOAD = 1000  # controller cycles per second reported in LL_STATUS (the real LL runs at 1 kHz)

@dataclass
class Sensors(BoardSensors):
    """What the emulated board measured since its previous report, and its newest filtered IMU value."""

    last_mean: ImuSample | None = None

    def take_imu(self, t_s: float) -> ImuSample | None:
        """The mean of the samples since the previous report (the board's filtered value), or the last
        one; None before the first sample."""
        if self.imu:
            self.last_mean = mean_sample(self.imu, t_s)
            self.imu = []
        return self.last_mean

    def newest_baro(self) -> BaroSample | None:
        """The barometer's newest reading (the LL samples its pressure sensor slower than it reports)."""
        return self.take_baro() or self.last_baro


class LowLevelCore:
    """The LL processor: stick inputs (serial or R/C), motor gesture, attitude/thrust to the physics."""

    PILOT_GAIN_S_M = 0.5  # the emulated pilot's thrust change (of hover) per m/s of descent-rate error

    def __init__(self, sim: SimBackend, params: EmulatorParams, curve: ThrustCurve) -> None:
        self.sim = sim
        self.params = params
        self.curve = curve
        self.serial_switch_on = params.serial_switch_on
        self.serial_cmd: ll.CtrlInput | None = None
        self.serial_cmd_t = -math.inf
        self.serial_active = False
        self.chksum_errors = 0
        self.range_errors = 0
        self.motors_on = False
        self.motor_time_s = 0.0
        self._gesture_since: float | None = None
        self._gesture_latched = False
        self._last_t = 0.0
        self.events: list[tuple[float, str]] = []

    def receive(self, cmd: ll.CtrlInput, t_s: float) -> None:
        """A CTRL_INPUT that passed the checks (or the HLP's write over SPI).

        The 1 kHz loop sees every command for at least a cycle, so a non-gesture command between two
        gestures releases the sticks even when both arrive within one emulator step.
        """
        if not _is_gesture(cmd.yaw, cmd.thrust):
            self._gesture_since = None
            self._gesture_latched = False
        self.serial_cmd = cmd
        self.serial_cmd_t = t_s

    def emergency_stop(self, t_s: float) -> None:
        if self.motors_on:
            self._set_motors(False, t_s, "emergency stop")

    def rc_sticks(self) -> tuple[int, int, int, int]:
        """(pitch, roll, yaw, thrust) of the emulated transmitter, held by a safety pilot who watches the vehicle.

        Attitude sticks neutral; the thrust stick is at the bottom on the ground and, in the air,
        follows the pilot's eye for a slow descent (proportional to the vertical speed error).
        """
        if self.sim.on_ground or self.sim.crashed:
            return 0, 0, 0, 0
        v_down = self.sim.body.state[5]
        ratio = 1.0 + self.PILOT_GAIN_S_M * (v_down - self.params.rc_pilot_descent_m_s)
        ratio = min(1.2, max(0.7, ratio))
        return 0, 0, 0, self.curve.counts_for(ratio * self.sim.vehicle.hover_thrust_n)

    def sticks(self, t_s: float) -> tuple[int, int, int, int]:
        """The inputs in force: serial axes whose ctrl bit is set (switch on, command fresh), else R/C."""
        rc = self.rc_sticks()
        cmd = self.serial_cmd
        fresh = cmd is not None and t_s - self.serial_cmd_t <= self.params.ll_command_timeout_s
        self.serial_active = bool(self.serial_switch_on and fresh and cmd.ctrl & ll.CTRL_ATTITUDE_THRUST)
        if not self.serial_active:
            return rc
        serial = (cmd.pitch, cmd.roll, cmd.yaw, cmd.thrust)
        bits = (ll.CTRL_PITCH, ll.CTRL_ROLL, ll.CTRL_YAW, ll.CTRL_THRUST)
        return tuple(s if cmd.ctrl & b else r for s, r, b in zip(serial, rc, bits))

    def update(self, t_s: float) -> None:
        """One firmware step at t: gesture detection, then the attitude/thrust references to the physics."""
        if self.motors_on:
            self.motor_time_s += max(0.0, t_s - self._last_t)
        self._last_t = t_s
        if self.motors_on and self.sim.crashed:
            self.motors_on = False
        pitch, roll, yaw, thrust = self.sticks(t_s)
        if _is_gesture(yaw, thrust):
            if self._gesture_since is None:
                self._gesture_since = t_s
            if not self._gesture_latched and t_s - self._gesture_since >= self.params.gesture_hold_s - 1e-9:
                self._gesture_latched = True  # the sticks must be released before the next toggle
                self._set_motors(not self.motors_on, t_s, "stick gesture")
        else:
            self._gesture_since = None
            self._gesture_latched = False
        if self.motors_on:
            r, p, w, f = scaling.ll_command_si(pitch, roll, yaw, thrust, self.curve)
            self.sim.write(AttitudeCommand(r, p, w, f))
        else:
            self.sim.write(AttitudeCommand.idle())

    def _set_motors(self, on: bool, t_s: float, why: str) -> None:
        if on:
            try:
                self.sim.arm()
            except HalError as exc:
                self.events.append((t_s, f"motors refused: {exc}"))
                return
        else:
            self.sim.disarm()
        self.motors_on = on
        self.events.append((t_s, f"motors {'on' if on else 'off'} ({why})"))

    def flight_mode(self) -> int:
        mode = ll.FLIGHTMODE_ACC
        if self.serial_switch_on:
            mode |= ll.FLIGHTMODE_SERIAL_ENABLED
        if self.serial_active:
            mode |= ll.FLIGHTMODE_SERIAL_ACTIVE
        return mode

    def rc_channels(self) -> tuple[int, ...]:
        """Channels 0..7 scaled 0..4095: pitch, roll, thrust, yaw, serial switch, mode, unused."""
        pitch, roll, yaw, thrust = self.rc_sticks()
        switch = 4095 if self.serial_switch_on else 0
        return (STICK_CENTRE + pitch, STICK_CENTRE + roll, thrust, STICK_CENTRE + yaw, switch, 0, 0, 0)


class LlDevice:
    """The LL's serial interface: ``>*>p`` polls answered in bit order, ``>*>di`` checked, applied and acked."""

    def __init__(self, core: LowLevelCore) -> None:
        self.core = core
        self.parser = ll.CommandParser()
        self.rx_errors = 0
        self.unsupported = 0
        self._acks: list[bytes] = []
        self._polls: list[int] = []

    def on_bytes(self, data: bytes, t_s: float) -> None:
        for ev in self.parser.feed(data):
            if isinstance(ev, ll.Poll):
                self._polls.append(ev.mask)
            elif isinstance(ev, ll.Control):
                cmd = ev.cmd
                if not cmd.checksum_ok:
                    self.core.chksum_errors += 1
                elif cmd.range_error() is not None:
                    self.core.range_errors += 1
                else:
                    self.core.receive(cmd, t_s)
                    self._acks.append(ll.encode_ack(ll.PD_CTRLINPUT))
            elif isinstance(ev, ll.EmergencyStop):
                self.core.emergency_stop(t_s)
            elif isinstance(ev, ll.Unsupported):
                self.unsupported += 1
            else:
                self.rx_errors += 1

    def before_physics(self, t_s: float) -> None:
        self.core.update(t_s)

    def replies(self, t_s: float, sensors: Sensors, emulator: "Emulator") -> list[bytes]:
        out, self._acks = self._acks, []
        for mask in self._polls:
            for bit, descriptor in ll.REQUEST_DESCRIPTORS:
                if mask & bit:
                    value = self._struct(descriptor, t_s, sensors, emulator)
                    if value is not None:
                        out.append(ll.encode_frame(descriptor, value.pack()))
        self._polls = []
        return out

    def _struct(self, descriptor: int, t_s: float, sensors: Sensors, emulator: "Emulator"):
        """The struct answering one request bit (None for IMU_CALCDATA before the first IMU sample)."""
        core = self.core
        if descriptor == ll.PD_LLSTATUS:
            mv = scaling.to_count(sensors.battery_v * 1000.0, *scaling.INT16)
            errors = ((core.chksum_errors + 128) % 256) - 128  # a char counter wraps
            return ll.LlStatus(battery_voltage_1=mv, battery_voltage_2=0, status=0, cpu_load=LL_CPU_LOAD,
                               compass_enabled=1, chksum_error=errors, flying=int(core.motors_on),
                               motors_on=int(core.motors_on), flightMode=core.flight_mode(),
                               up_time=min(32767, int(core.motor_time_s)))
        if descriptor == ll.PD_IMUCALCDATA:
            imu = sensors.take_imu(t_s)
            return None if imu is None else emulator.imu_calcdata(imu, sensors.attitude, sensors.newest_baro())
        channels = core.rc_channels()
        return ll.RcData(channels + channels, 1)  # the emulated receiver's raw values are the scaled ones


class HlDevice:
    """The ETH HL firmware: frames with CRC and ack, CONTROL_LL through the 10 Hz watchdog, subscribed streams."""

    WATCHDOG_MIN, WATCHDOG_MAX = -2, 3
    AUTOBAUD_IDLE_S = 10.0  # the HLP re-enters autobaud after this long without traffic

    def __init__(self, core: LowLevelCore, params: EmulatorParams) -> None:
        self.core = core
        self.params = params
        self.parser = hl.HostFrameParser()
        self.rx_packets = 0
        self.rx_packets_good = 0
        self.range_errors = 0
        self.watchdog = self.WATCHDOG_MIN
        self._window_end = hl.CMD_MAX_PERIOD_S
        self._new_cmd = False
        self.cmd: hl.HliCmdLl | None = None
        self.config = hl.HliConfig()
        self.subscription = hl.HliSubscription()
        self._next = {"imu": 0.0, "rcdata": 0.0, "status": 0.0}
        self._motor_request: tuple[bool, float] | None = None
        self._acks: list[bytes] = []
        self.autobaud = True  # waiting for the host's 'a' to measure the baud rate
        self._last_rx_t = 0.0

    @property
    def serial_in_control(self) -> bool:
        return self.watchdog > 0 and self.config.mode_position_control == hl.MODE_POSCTRL_OFF

    def on_bytes(self, data: bytes, t_s: float) -> None:
        if t_s - self._last_rx_t > self.AUTOBAUD_IDLE_S:
            self.autobaud = True
        self._last_rx_t = t_s
        if self.autobaud:
            start = data.find(b"a")
            if start < 0:
                return
            data = data[start + 1:]  # the 'a' is consumed by the baud-rate measurement
            self.autobaud = False
        for ev in self.parser.feed(data):
            self.rx_packets += 1
            if isinstance(ev, ll.RxError):
                continue
            self.rx_packets_good += 1
            packet = ev.decode()
            if ev.flag & hl.COMM_ACK:
                self._acks.append(hl.encode_device_frame(hl.PACKET_ACK, hl.HliAck(ev.flag).pack()))
            if isinstance(packet, hl.HliCmdLl):
                if packet.range_error() is None:
                    self.cmd, self._new_cmd = packet, True
                else:
                    self.range_errors += 1
            elif isinstance(packet, hl.HliMotors):
                want = bool(packet.motors)
                if want != self.core.motors_on and self._motor_request is None:
                    self._motor_request = (want, t_s)
            elif isinstance(packet, hl.HliConfig):
                self.config = packet
            elif isinstance(packet, hl.HliSubscription):
                self.subscription = packet
                self._next["imu"] = self._next["rcdata"] = t_s

    def before_physics(self, t_s: float) -> None:
        while t_s >= self._window_end - 1e-9:
            step = 1 if self._new_cmd else -1
            self.watchdog = min(self.WATCHDOG_MAX, max(self.WATCHDOG_MIN, self.watchdog + step))
            self._new_cmd = False
            self._window_end += hl.CMD_MAX_PERIOD_S
        core = self.core
        if self._motor_request is not None:
            want, since = self._motor_request
            if core.motors_on == want or t_s - since > self.params.hl_motor_sequence_s:
                self._motor_request = None  # sticks released: thrust at the bottom, yaw centred
                core.receive(ll.CtrlInput(0, 0, 0, 0, ll.CTRL_YAW | ll.CTRL_THRUST), t_s)
            else:
                core.receive(ll.CtrlInput(0, 0, ll.STICK_GESTURE_YAW, 0, ll.CTRL_YAW | ll.CTRL_THRUST), t_s)
        elif self.serial_in_control and self.cmd is not None:
            pitch, roll, yaw, thrust = scaling.hl_to_ll_command(self.cmd.x, self.cmd.y, self.cmd.yaw, self.cmd.z)
            axes = self.config.position_control_axis_enable & ll.CTRL_ATTITUDE_THRUST
            core.receive(ll.CtrlInput(pitch, roll, yaw, thrust, axes), t_s)
        else:
            core.receive(ll.CtrlInput(0, 0, 0, 0, 0), t_s)  # writeCommand(0, 0, 0, 0, 0, 0): R/C in control
        core.update(t_s)

    def motors_state(self) -> int:
        if self._motor_request is not None:
            return hl.MOTORS_STARTING if self._motor_request[0] else hl.MOTORS_STOPPING
        return hl.MOTORS_ON if self.core.motors_on else hl.MOTORS_OFF

    def replies(self, t_s: float, sensors: Sensors, emulator: "Emulator") -> list[bytes]:
        out, self._acks = self._acks, []
        stamp = int(round(t_s * 1e6))
        periods = {"imu": self.subscription.imu / 1000.0, "rcdata": self.subscription.rcdata / 1000.0,
                   "status": self.params.hl_status_period_s}
        for name, period in periods.items():
            if period <= 0 or t_s < self._next[name] - 1e-9:
                continue
            self._next[name] = max(self._next[name] + period, t_s + 0.5 * period)
            if name == "imu":
                imu = sensors.take_imu(t_s)
                if imu is None:
                    continue  # no sample yet: the stream starts with the first one
                packet = emulator.hli_imu(stamp, imu, sensors.attitude, sensors.newest_baro())
            elif name == "rcdata":
                packet = hl.HliRcData(stamp, self.core.rc_channels())
            else:
                packet = self._status(stamp, sensors)
            out.append(hl.encode_device_frame(packet.ID, packet.pack()))
        return out

    def _status(self, stamp: int, sensors: Sensors) -> hl.HliStatus:
        core = self.core
        mode = hl.FLIGHTMODE_ACC
        if core.serial_switch_on:
            mode |= hl.SERIALINTERFACE_ENABLED_BIT
        if core.serial_active and self.serial_in_control:
            mode |= hl.SERIALINTERFACE_ACTIVE_BIT
        return hl.HliStatus(timestamp=stamp, battery_voltage=scaling.to_count(sensors.battery_v * 1000.0, *scaling.INT16),
                            state_estimation=self.config.mode_state_estimation,
                            position_control=self.config.mode_position_control, flight_mode=mode,
                            flight_time=min(65535, int(core.motor_time_s)), cpu_load=LL_CPU_LOAD, debug1=0,
                            debug2=self.watchdog, motors=self.motors_state(), rx_packets=self.rx_packets,
                            rx_packets_good=self.rx_packets_good, have_SSDK_parameters=0, timesync_offset=0)


def _is_gesture(yaw: int, thrust: int) -> bool:
    """Thrust stick at the bottom and yaw at full deflection: the motor start/stop gesture."""
    return thrust <= GESTURE_THRUST_MAX and abs(yaw) >= GESTURE_YAW_MIN
