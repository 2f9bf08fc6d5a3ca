"""Device-side emulator of the Pelican's LL processor (and of the ETH HL firmware) on a pseudo-terminal.

The emulator owns a `hal.sim.backend.SimBackend` as the physical vehicle and world, holds the master
end of a pty (os.openpty) and serves the slave end, which the host opens with pyserial like any
serial device. It checks what the boards check: the CTRL_INPUT checksum (counted in
LL_STATUS.chksum_error) and ranges, the HL frame CRC (counted in HLI_STATUS.rx_packets), the R/C
serial-interface switch, the motor stick gesture with its hold time, the HLP's 10 Hz command
watchdog, and the LL's command timeout. It can corrupt bytes, drop replies, go silent (dead link)
and be killed (pty closed).

Time: `step_to(t)` is one firmware step: read the host's bytes, handle them at the current time,
integrate the physics to t, then queue the replies (polled frames, acks, HL streams) into the pty.
The lockstep clock of the backend calls it with the host's byte count so that every byte the host
wrote is read first (pty delivery is asynchronous); `serve()` calls it on the wall clock instead.

Modelling choices marked [assumption] are not in the protocol notes: the LL command timeout, the
gesture hold time, the emulated R/C transmitter (a safety pilot who holds the attitude sticks
neutral and lands the vehicle slowly whenever the serial link is not in control).
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import select
import signal
import sys
import threading
import time
import tty
from dataclasses import dataclass, field, replace

import numpy as np

from hal.asctec import codec_hl as hl
from hal.asctec import codec_ll as ll
from hal.asctec import scaling
from hal.asctec.scaling import ThrustCurve
from hal.backend import HalError
from hal.frames import R_IH
from hal.linkfaults import LinkFaultInjection
from hal.sim.backend import SimBackend, SimParams
from hal.world import World
from hal.types import AttitudeCommand, AttitudeEstimate, CameraFrame, ImuSample
from hal.vehicle import VehicleParams

GESTURE_YAW_MIN = 2000  # |yaw stick| at or beyond this is "full yaw" (normal commands stop at 1700)
GESTURE_THRUST_MAX = 100  # thrust stick at the bottom
STICK_CENTRE = 2048
LL_CPU_LOAD = 1000  # controller cycles per second reported in LL_STATUS (the real LL runs at 1 kHz)
TX_FIFO_BYTES = 4096  # the board's transmit buffer: frames that do not fit while the host is not reading are lost
MAG_INCLINATION_RAD = math.radians(60.0)  # the emulated earth field dips 60 deg below the I frame's x axis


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
        if self.thrust_curve is not None:
            self.thrust_curve.validate()


@dataclass
class Sensors:
    """What the emulated board measured since its previous report (fed from the sim's sensor models)."""

    imu: list[ImuSample] = field(default_factory=list)
    last_mean: ImuSample | None = None
    attitude: AttitudeEstimate | None = None
    battery_v: float = 0.0

    def take_imu(self, t_s: float) -> ImuSample | None:
        """The mean of the samples since the previous report (the board's filtered value), or the last
        one; None before the first sample."""
        if self.imu:
            n = len(self.imu)
            accel = tuple(sum(s.accel_H[i] for s in self.imu) / n for i in range(3))
            gyro = tuple(sum(s.gyro_H[i] for s in self.imu) / n for i in range(3))
            self.last_mean = ImuSample(t_s, accel, gyro)
            self.imu = []
        return self.last_mean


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
            return None if imu is None else emulator.imu_calcdata(imu, sensors.attitude)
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
                packet = emulator.hli_imu(stamp, imu, sensors.attitude)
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


class Emulator(LinkFaultInjection):
    """The vehicle at the other end of a pty: firmware (LL or HL), physics, and injectable link faults."""

    def __init__(self, transport: str, params: EmulatorParams, vehicle: VehicleParams | None,
                 world: World | None, seed: int, thrust_curve: ThrustCurve) -> None:
        params.validate()
        if transport not in ("ll", "hl"):
            raise ValueError(f"transport: must be 'll' or 'hl', got {transport!r}")
        self.transport = transport
        self.params = params
        sim_params = replace(params.sim, faults=tuple(f for f in params.sim.faults if f.kind != "link_drop"))
        self._link_drops = [f for f in params.sim.faults if f.kind == "link_drop"]
        self.sim = SimBackend(sim_params, vehicle, world, seed)
        self.core = LowLevelCore(self.sim, params, params.thrust_curve or thrust_curve)
        self.device = LlDevice(self.core) if transport == "ll" else HlDevice(self.core, params)
        self.sensors = Sensors()
        self.camera_frames: list[CameraFrame] = []  # the camera side channel (not part of the serial link)
        self._rng = np.random.default_rng([seed, 0xA5C7])
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port_path = os.ttyname(self._slave)
        self.rx_bytes = 0
        self.tx_bytes = 0
        self.frames_sent = 0
        self.frames_dropped = 0
        self.frames_corrupted = 0
        self.frames_overflowed = 0
        self.killed = False
        self._corrupt_left = 0
        self._drop_left = 0
        self._corrupt_uplink_left = 0
        self._pending_out = bytearray()
        self._lock = threading.RLock()

    # -- time ------------------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.sim.time_s

    @property
    def physics_rate_hz(self) -> float:
        return self.sim.params.physics_rate_hz

    def link_dead(self, t_s: float) -> bool:
        return any(f.active(t_s) for f in self._link_drops)

    def step_to(self, t_s: float, host_tx_bytes: int | None = None, barrier_timeout_s: float = 2.0) -> None:
        """One firmware step: service the host's bytes, integrate to t_s, queue the replies into the pty.

        With `host_tx_bytes` (lockstep) every byte the host has written so far is read before
        anything else; without it (wall clock) whatever has arrived is serviced.
        """
        with self._lock:
            t0 = self.time_s
            data = self._receive(host_tx_bytes, barrier_timeout_s)
            dead = self.link_dead(t0)
            if data and not dead:
                if self._corrupt_uplink_left > 0:
                    self._corrupt_uplink_left -= 1
                    data = self._flip_bit(data)
                self.device.on_bytes(data, t0)
            self.device.before_physics(t0)
            self.sim.advance_to(t_s)
            self._collect()
            t1 = self.time_s
            frames = self.device.replies(t1, self.sensors, self)
            if not self.link_dead(t1):
                self._transmit(frames)

    def _collect(self) -> None:
        batch = self.sim.read()
        self.sensors.imu.extend(batch.imu)
        if batch.attitude is not None:
            self.sensors.attitude = batch.attitude
        if batch.battery_v is not None:
            self.sensors.battery_v = batch.battery_v
        self.camera_frames.extend(batch.frames)

    # -- the pty -----------------------------------------------------------------------------------------
    def _receive(self, expected_total: int | None, timeout_s: float) -> bytes:
        if self.killed:
            return b""
        chunks = []
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                data = b""
            except OSError as exc:
                if exc.errno == errno.EIO:  # nobody has the slave open (yet, or any more)
                    data = b""
                else:
                    raise
            if data:
                self.rx_bytes += len(data)
                chunks.append(data)
                continue
            if expected_total is None or self.rx_bytes >= expected_total:
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise HalError(f"emulator: {expected_total - self.rx_bytes} host bytes never arrived")
            select.select([self._master], [], [], remaining)
        return b"".join(chunks)

    def _transmit(self, frames: list[bytes]) -> None:
        if self.killed:
            return
        for frame in frames:
            if self._drop_left > 0 or (self.params.drop_probability and self._rng.random() < self.params.drop_probability):
                self._drop_left = max(0, self._drop_left - 1)
                self.frames_dropped += 1
                continue
            if self._corrupt_left > 0 or (self.params.corrupt_probability
                                          and self._rng.random() < self.params.corrupt_probability):
                self._corrupt_left = max(0, self._corrupt_left - 1)
                frame = self._flip_bit(frame)
                self.frames_corrupted += 1
            if len(self._pending_out) + len(frame) > TX_FIFO_BYTES:
                self.frames_overflowed += 1
                continue
            self._pending_out += frame
            self.frames_sent += 1
        while self._pending_out:
            try:
                n = os.write(self._master, self._pending_out)
            except BlockingIOError:
                break  # the host is not reading: keep the bytes for the next step, as a UART FIFO would
            self.tx_bytes += n
            del self._pending_out[:n]

    # -- faults ---------------------------------------------------------------------------------------------
    def set_serial_switch(self, on: bool) -> None:
        """Flip the R/C transmitter's serial-interface switch."""
        self.core.serial_switch_on = on

    def kill(self) -> None:
        """The serial side dies: the pty closes (the host reads EIO); the vehicle flies on its fallback."""
        with self._lock:
            if not self.killed:
                self.killed = True
                os.close(self._master)
                os.close(self._slave)

    def close(self) -> None:
        self.kill()

    # -- telemetry structs --------------------------------------------------------------------------------
    def imu_calcdata(self, imu: ImuSample, att: AttitudeEstimate | None) -> ll.ImuCalcData:
        """IMU_CALCDATA from the board's sensors (the sim has no barometer: heights are the true ones)."""
        roll, pitch, yaw = (att.roll_rad, att.pitch_rad, att.yaw_rad) if att is not None else (0.0, 0.0, 0.0)
        nick_c, roll_c, yaw_c = scaling.ll_angles_counts(roll, pitch, yaw)
        rates = scaling.ll_rates_counts(*imu.gyro_H)
        acc = scaling.ll_acc_counts(*imu.accel_H)
        fx, fy, fz = imu.accel_H
        g = self.sim.vehicle.g_m_s2
        level = _level_acceleration(imu.accel_H, roll, pitch, g)
        acc_level = scaling.ll_acc_counts(*level)
        acc_nick, acc_roll, _ = scaling.ll_angles_counts(math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz)), 0.0)
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        truth = self.sim.truth_state()
        e = truth.euler_rad
        m_H = R_IH(float(e[0]), float(e[1]), float(e[2])).T @ np.array(
            (math.cos(MAG_INCLINATION_RAD), 0.0, math.sin(MAG_INCLINATION_RAD)))
        mag = scaling.ll_vector_counts(tuple(m_H), 1000.0, *scaling.INT32)  # direction only
        height_mm = scaling.to_count(truth.height_m * 1000.0, *scaling.INT32)
        climb_mm_s = scaling.to_count(-float(truth.v_I[2]) * 1000.0, *scaling.INT32)
        return ll.ImuCalcData(
            angle_nick=nick_c, angle_roll=roll_c, angle_yaw=yaw_c,
            angvel_nick=rates[0], angvel_roll=rates[1], angvel_yaw=rates[2],
            acc_x_calib=acc[0], acc_y_calib=acc[1], acc_z_calib=acc[2],
            acc_x=acc_level[0], acc_y=acc_level[1], acc_z=acc_level[2],
            acc_angle_nick=acc_nick, acc_angle_roll=acc_roll,
            acc_absolute_value=scaling.to_count(norm / scaling.G_M_S2 * 10000.0, *scaling.INT32),
            Hx=mag[0], Hy=mag[1], Hz=mag[2], mag_heading=yaw_c,
            speed_x=0, speed_y=0, speed_z=0,  # "pseudo speeds, units unknown": not modelled
            height=height_mm, dheight=climb_mm_s, dheight_reference=climb_mm_s, height_reference=height_mm)

    def hli_imu(self, stamp_us: int, imu: ImuSample, att: AttitudeEstimate | None) -> hl.HliImu:
        roll, pitch, yaw = (att.roll_rad, att.pitch_rad, att.yaw_rad) if att is not None else (0.0, 0.0, 0.0)
        c = scaling.hl_imu_counts(imu.accel_H, imu.gyro_H, roll, pitch, yaw)
        truth = self.sim.truth_state()
        return hl.HliImu(timestamp=stamp_us, acc_x=c[0], acc_y=c[1], acc_z=c[2], ang_vel_roll=c[3],
                         ang_vel_pitch=c[4], ang_vel_yaw=c[5], ang_roll=c[6], ang_pitch=c[7], ang_yaw=c[8],
                         height=scaling.to_count(truth.height_m * 1000.0, *scaling.INT32),
                         differential_height=scaling.to_count(-float(truth.v_I[2]) * 1000.0, *scaling.INT16))

    # -- wall clock ---------------------------------------------------------------------------------------
    def serve(self, stop: threading.Event, period_s: float = 0.002) -> None:
        """Run the firmware on the wall clock until `stop` is set or the emulator is killed."""
        t0 = time.monotonic() - self.time_s
        while not stop.is_set() and not self.killed:
            self.step_to(time.monotonic() - t0)
            next_t = self.time_s + period_s
            delay = t0 + next_t - time.monotonic()
            if delay > 0:
                stop.wait(delay)


def _is_gesture(yaw: int, thrust: int) -> bool:
    """Thrust stick at the bottom and yaw at full deflection: the motor start/stop gesture."""
    return thrust <= GESTURE_THRUST_MAX and abs(yaw) >= GESTURE_YAW_MIN


def _level_acceleration(f_H: tuple[float, float, float], roll: float, pitch: float, g: float
                        ) -> tuple[float, float, float]:
    """The kinematic acceleration in the yaw-free level frame (specific force rotated, gravity removed)."""
    R = R_IH(roll, pitch, 0.0)
    a = R @ np.asarray(f_H, float)
    return float(a[0]), float(a[1]), float(a[2] + g)


def main(argv: list[str] | None = None) -> int:
    """`python -m hal.asctec.emulator`: serve an emulated Pelican on a pty in real time until killed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transport", choices=("ll", "hl"), default="ll")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--serial-switch-off", action="store_true")
    args = parser.parse_args(argv)
    emulator = Emulator(args.transport, EmulatorParams(serial_switch_on=not args.serial_switch_off),
                        VehicleParams(), World(), args.seed, ThrustCurve())
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"PORT {emulator.port_path}", flush=True)
    try:
        emulator.serve(stop)
    except KeyboardInterrupt:
        pass
    finally:
        emulator.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
