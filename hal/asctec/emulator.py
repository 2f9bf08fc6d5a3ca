"""Device-side emulator of the Pelican's LL processor (and of the ETH HL firmware) on a pseudo-terminal.

The emulator owns a `hal.sim.backend.SimBackend` as the physical vehicle and world, runs the boards'
firmware on it (hal.asctec.firmware), holds the master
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

Firmware variants (EmulatorParams): `ll_firmware` is the LL's telemetry sign convention (pre-2012 or
2012, hal.asctec.scaling.LL_FIRMWARES), `hl_imu_bytes` the HL firmware's HLI_IMU layout (32 bytes,
2012-2013, or 38 with the motor speeds, current). The height fields carry the board's barometer
(hal.emulated: the simulator's once it has one), never the true height.

Modelling choices marked [assumption] are not in the protocol notes: the LL command timeout, the
gesture hold time, the emulated R/C transmitter (a safety pilot who holds the attitude sticks
neutral and lands the vehicle slowly whenever the serial link is not in control), the motor speeds.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import select
import sys
import time
import tty
import numpy as np

from hal.asctec import codec_hl as hl
from hal.asctec import codec_ll as ll
from hal.asctec import scaling
from hal.asctec.firmware import HlDevice, LlDevice, LowLevelCore, Sensors
from hal.asctec.params import EmulatorParams
from hal.asctec.scaling import ThrustCurve
from hal.backend import HalError
from hal.emulated import EmulatedDevice, serve_until_terminated
from hal.frames import R_IH
from hal.sim.backend import SimBackend
from hal.types import AttitudeEstimate, BaroSample, ImuSample
from hal.vehicle import VehicleParams
from hal.world import World

TX_FIFO_BYTES = 4096  # the board's transmit buffer: frames that do not fit while the host is not reading are lost
MAG_INCLINATION_RAD = math.radians(60.0)  # the emulated earth field dips 60 deg below the I frame's x axis


class Emulator(EmulatedDevice):
    """The vehicle at the other end of a pty: firmware (LL or HL), physics, and injectable link faults."""

    def __init__(self, transport: str, params: EmulatorParams, vehicle: VehicleParams | None,
                 world: World | None, seed: int, thrust_curve: ThrustCurve) -> None:
        params.validate()
        if transport not in ("ll", "hl"):
            raise ValueError(f"transport: must be 'll' or 'hl', got {transport!r}")
        self.transport = transport
        self.params = params
        self.sim = SimBackend(self._init_device(params.sim, Sensors()), vehicle, world, seed)
        self.core = LowLevelCore(self.sim, params, params.thrust_curve or thrust_curve)
        self.device = LlDevice(self.core) if transport == "ll" else HlDevice(self.core, params)
        self._rng = np.random.default_rng([seed, 0xA5C7])
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port_path = os.ttyname(self._slave)
        self.rx_bytes = 0
        self.tx_bytes = 0
        self.frames_overflowed = 0
        self._pending_out = bytearray()

    # -- the firmware step, for EmulatedDevice ----------------------------------------------------------
    def _on_host_bytes(self, data: bytes, t_s: float) -> None:
        self.device.on_bytes(data, t_s)

    def _before_physics(self, t_s: float) -> None:
        self.device.before_physics(t_s)

    def _reply(self, t_s: float) -> None:
        """Queue the replies (polled frames, acks, HL streams) into the pty."""
        frames = self.device.replies(t_s, self.sensors, self)
        if not self.link_dead(t_s):
            self._transmit(frames)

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
            frame = self._through_faults(frame)
            if frame is None:
                continue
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

    def _close_wire(self) -> None:
        """The serial side dies: the pty closes (the host reads EIO)."""
        os.close(self._master)
        os.close(self._slave)

    # -- faults ---------------------------------------------------------------------------------------------
    def set_serial_switch(self, on: bool) -> None:
        """Flip the R/C transmitter's serial-interface switch."""
        self.core.serial_switch_on = on

    # -- telemetry structs --------------------------------------------------------------------------------
    def imu_calcdata(self, imu: ImuSample, att: AttitudeEstimate | None, baro: BaroSample | None) -> ll.ImuCalcData:
        """IMU_CALCDATA from the board's sensors in the emulated LL generation's axes; heights from its barometer."""
        axes = scaling.LL_FIRMWARES[self.params.ll_firmware]
        roll, pitch, yaw = (att.roll_rad, att.pitch_rad, att.yaw_rad) if att is not None else (0.0, 0.0, 0.0)
        nick_c, roll_c, yaw_c = scaling.ll_angles_counts(roll, pitch, yaw, axes)
        rates = scaling.ll_rates_counts(*imu.gyro_H, axes)
        acc = scaling.ll_acc_counts(*imu.accel_H, axes)
        fx, fy, fz = imu.accel_H
        g = self.sim.vehicle.g_m_s2
        acc_level = scaling.ll_acc_counts(*_level_acceleration(imu.accel_H, roll, pitch, g), axes)
        acc_nick, acc_roll, _ = scaling.ll_angles_counts(math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz)),
                                                         0.0, axes)
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        truth = self.sim.truth_state()
        e = truth.euler_rad
        m_H = R_IH(float(e[0]), float(e[1]), float(e[2])).T @ np.array(
            (math.cos(MAG_INCLINATION_RAD), 0.0, math.sin(MAG_INCLINATION_RAD)))
        mag = scaling.ll_vector_counts(tuple(m_H), 1000.0, *scaling.INT32, axes)  # direction only
        height_mm = _baro_mm(baro)
        climb_mm_s = scaling.to_count(-float(truth.v_I[2]) * 1000.0, *scaling.INT32)  # [assumption] the fused climb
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

    def hli_imu(self, stamp_us: int, imu: ImuSample, att: AttitudeEstimate | None, baro: BaroSample | None
                ) -> hl.HliImu:
        """HLI_IMU in the emulated HL firmware's layout (32 bytes, or 38 with the motor speeds)."""
        roll, pitch, yaw = (att.roll_rad, att.pitch_rad, att.yaw_rad) if att is not None else (0.0, 0.0, 0.0)
        c = scaling.hl_imu_counts(imu.accel_H, imu.gyro_H, roll, pitch, yaw)
        truth = self.sim.truth_state()
        packet = hl.HliImu(timestamp=stamp_us, acc_x=c[0], acc_y=c[1], acc_z=c[2], ang_vel_roll=c[3],
                           ang_vel_pitch=c[4], ang_vel_yaw=c[5], ang_roll=c[6], ang_pitch=c[7], ang_yaw=c[8],
                           height=_baro_mm(baro),
                           differential_height=scaling.to_count(-float(truth.v_I[2]) * 1000.0, *scaling.INT16))
        if self.params.hl_imu_bytes == hl.HliImu.size():
            return packet
        return hl.HliImuMotors(**vars(packet), motors=self.motor_speeds(truth.thrust_n))

    def motor_speeds(self, thrust_n: float) -> tuple[int, ...]:
        """[assumption] RO_ALL_Data.motor_rpm (0..200): rotor speed grows with the square root of thrust,
        200 at the vehicle's maximum; a quadrotor fills the first four of six."""
        speed = scaling.to_count(200.0 * math.sqrt(max(0.0, thrust_n) / self.sim.vehicle.max_thrust_n), 0, 200)
        return (speed,) * 4 + (0, 0)


def _baro_mm(baro: BaroSample | None) -> int:
    """A pressure altitude as the firmware's int32 mm field (0 before the barometer's first reading)."""
    return 0 if baro is None else scaling.to_count(baro.altitude_m * 1000.0, *scaling.INT32)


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
    return serve_until_terminated(emulator, emulator.port_path, period_s=0.002)


if __name__ == "__main__":
    sys.exit(main())
