"""A minimal MAVLink vehicle: an emulated PX4 or ArduPilot Copter on UDP 127.0.0.1, flying hal.sim's physics.

It speaks only what offboard attitude control needs, with each autopilot's rules from
shared/reference/protocols.md section 3: HEARTBEAT (1 Hz), COMMAND_LONG / COMMAND_ACK for
DO_SET_MODE, COMPONENT_ARM_DISARM and SET_MESSAGE_INTERVAL, SET_ATTITUDE_TARGET, PARAM_REQUEST_READ /
PARAM_SET / PARAM_VALUE (GUID_OPTIONS, ATC_ANGLE_BOOST, MOT_THST_HOVER; PX4's MPC_THR_HOVER),
VISION_POSITION_ESTIMATE (recorded), and streams ATTITUDE, HIGHRES_IMU (PX4, with the pressure
altitude and its fields_updated bits when the barometer has a new reading) or SCALED_IMU and
SCALED_PRESSURE (ArduPilot), and SYS_STATUS from the simulator's sensor models and the board's
barometer (hal.emulated). The vehicle under it is a `hal.sim.backend.SimBackend`.

PX4: OFFBOARD is refused until setpoints have streamed for more than `px4_offboard_signal_s` at > 2 Hz;
arming is accepted in OFFBOARD only; without a setpoint for `px4_offboard_loss_s` it leaves OFFBOARD
for AUTO.LAND. ArduPilot: setpoints act only in GUIDED / GUIDED_NOGPS, THROTTLE_IGNORE or mixed body
rates make it hold, a non-unit quaternion is ignored, `thrust` is a climb rate unless GUID_OPTIONS
bit 3 is set and is divided by cos(tilt) while ATC_ANGLE_BOOST is 1; after
`ardupilot_attitude_timeout_s` without a setpoint it levels and holds its height, after
`ardupilot_gcs_timeout_s` without the companion's HEARTBEAT it lands. Both disarm only once their
land detector says landed unless forced (21196), and disarm by themselves after landing.

Time: `step_to(t)` is one autopilot step: read the host's datagrams, handle them at the current
time, set the attitude/thrust references, integrate the physics to t, then send the telemetry
due. The backend's lockstep clock passes its byte count so every byte it wrote is read first;
`serve()` runs the same steps on the wall clock (``python -m hal.mavlink.vehicle_sim``). The
autopilot's rules are in hal.mavlink.firmware, the stepping and the faults in hal.emulated.

Modelling choices marked [assumption] are not in the protocol notes: mode refusal codes, the
hold and land behaviours (a vertical-speed loop on the true climb rate, as a barometer-aided
autopilot would have), the default stream rates, the yaw gains, the auto-disarm delay.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hal.backend import HalError
from hal.emulated import BoardSensors, EmulatedDevice, mean_sample, serve_until_terminated
from hal.mavlink import autopilot as ap
from hal.mavlink.convert import m_s2_to_milli_g, pressure_at_altitude_pa, rad_s_to_mrad_s
from hal.mavlink.firmware import EmulatedAutopilot
from hal.mavlink.params import VehicleSimParams
from hal.sim.backend import SimBackend
from hal.types import ImuSample
from hal.vehicle import VehicleParams
from hal.wire.mavlink_transport import LOOPBACK, UdpTransport
from hal.world import World

MAV_TYPE_QUADROTOR = 2
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
UNKNOWN_MESSAGE_ID = 0xABCDE  # a message id no dialect defines (for the unknown-message fault)
BOARD_CENTI_C = 2500  # [assumption] the barometer's temperature, 25 degC


class _Writer:
    """The file object pymavlink writes packed frames to: every frame goes through the fault filter."""

    def __init__(self, peer: "VehiclePeer") -> None:
        self._peer = peer

    def write(self, frame: bytes) -> None:
        self._peer.transmit(frame)


class VehiclePeer(EmulatedAutopilot, EmulatedDevice):
    """The vehicle end of the link: autopilot rules, physics, telemetry, injectable link faults."""

    def __init__(self, autopilot: str, params: VehicleSimParams | None = None, vehicle: VehicleParams | None = None,
                 world: World | None = None, seed: int = 0, port: int = 0) -> None:
        params = params or VehicleSimParams()
        params.validate()
        self.sim = SimBackend(self._init_device(params.sim, BoardSensors()), vehicle, world, seed)
        self._init_autopilot(autopilot, params)
        self.transport = UdpTransport(f"udpin:{LOOPBACK}:{port}", LOOPBACK, port, listen=True)
        self.port = self.transport.local_address[1]
        self.mav = mavlink.MAVLink(_Writer(self), params.system_id, params.component_id)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self._rng = np.random.default_rng([seed, 0x3A71])
        self._next_heartbeat = 0.0
        self._unknown_left = 0
        self._last_imu: ImuSample | None = None
        self._silent = False  # inside a link drop: replies are not sent

    @property
    def tx_bytes(self) -> int:
        return self.transport.tx_bytes

    # -- the autopilot step, for EmulatedDevice -----------------------------------------------------------
    def _on_host_bytes(self, data: bytes, t_s: float) -> None:
        for msg in self.parser.parse_buffer(data) or []:
            self._handle(msg, t_s)

    def _before_physics(self, t_s: float) -> None:
        self._control(t_s)

    def _reply(self, t_s: float) -> None:
        self._silent = self.link_dead(t_s)
        self._telemetry(t_s)

    def _receive(self, expected_total: int | None, timeout_s: float) -> bytes:
        if self.killed:
            return b""
        if expected_total is None:
            return self.transport.read_available()
        data = self.transport.read_until_total(expected_total, timeout_s)
        if not self.transport.alive:
            raise HalError(f"vehicle peer: {self.transport.error}")
        return data

    # -- what the autopilot sends --------------------------------------------------------------------------------
    def _telemetry(self, t_s: float) -> None:
        if t_s >= self._next_heartbeat - 1e-9:
            self._next_heartbeat = max(self._next_heartbeat + 1.0 / self.params.heartbeat_rate_hz, t_s)
            base = ap.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (ap.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            self.mav.heartbeat_send(MAV_TYPE_QUADROTOR, self.rules.mav_autopilot, base, self.custom_mode,
                                    MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY)
        for msg_id, period in self.intervals_s.items():
            if period == math.inf or t_s < self._next_send[msg_id] - 1e-9:
                continue
            self._next_send[msg_id] = max(self._next_send[msg_id] + period, t_s + 0.5 * period)
            self._send_stream(msg_id)
        for _ in range(self._unknown_left):
            self.transmit(_unknown_frame(self.params.system_id, self.params.component_id))
        self._unknown_left = 0

    def _send_stream(self, msg_id: int) -> None:
        if msg_id == ap.MSG_SYS_STATUS:
            self.mav.sys_status_send(0, 0, 0, 0, int(round(self.sensors.battery_v * 1000.0)), -1, -1, 0, 0, 0, 0, 0, 0)
        elif msg_id == ap.MSG_ATTITUDE:
            imu = self.sensors.imu
            att, latest = self.sensors.attitude, imu[-1] if imu else self._last_imu
            if att is not None and latest is not None:  # body rates from the newest gyro sample
                self.mav.attitude_send(int(round(att.t_s * 1000.0)), att.roll_rad, att.pitch_rad, att.yaw_rad,
                                       *latest.gyro_H)
        elif msg_id == ap.MSG_SCALED_PRESSURE:
            baro = self.sensors.take_baro() or self.sensors.last_baro
            if baro is not None:  # hPa and cdegC, as GCS_Common.cpp send_scaled_pressure_instance
                self.mav.scaled_pressure_send(int(round(baro.t_s * 1000.0)) & 0xFFFFFFFF,
                                              pressure_at_altitude_pa(baro.altitude_m) / 100.0, 0.0, BOARD_CENTI_C)
        else:
            for imu in self._take_imu(self.intervals_s[msg_id]):
                if msg_id == ap.MSG_HIGHRES_IMU:
                    self._send_highres_imu(imu)
                else:
                    acc = [m_s2_to_milli_g(v) for v in imu.accel_H]
                    gyro = [rad_s_to_mrad_s(v) for v in imu.gyro_H]
                    self.mav.scaled_imu_send(int(round(imu.t_s * 1000.0)), *acc, *gyro, 0, 0, 0)

    def _send_highres_imu(self, imu: ImuSample) -> None:
        """PX4's HIGHRES_IMU: accelerometer and gyro, and the air data with its bits when there is a new reading."""
        baro = self.sensors.take_baro()
        fields, altitude, pressure = 0b111111, 0.0, 0.0
        if baro is not None:
            fields |= ap.HIGHRES_IMU_BARO_FIELDS
            altitude, pressure = baro.altitude_m, pressure_at_altitude_pa(baro.altitude_m) / 100.0
        self.mav.highres_imu_send(int(round(imu.t_s * 1e6)), *imu.accel_H, *imu.gyro_H, 0.0, 0.0, 0.0,
                                  pressure, 0.0, altitude, BOARD_CENTI_C / 100.0, fields)

    def _take_imu(self, interval_s: float) -> list[ImuSample]:
        """The samples since the previous IMU message: each one when the requested rate reaches the sensor's,
        else their mean (the autopilot's filtered value)."""
        samples, self.sensors.imu = self.sensors.imu, []
        if not samples:
            return []
        self._last_imu = samples[-1]
        if interval_s <= 1.0 / self.sim.params.imu.rate_hz + 1e-9:
            return samples
        return [mean_sample(samples, samples[-1].t_s)]

    def transmit(self, frame: bytes) -> None:
        """Send one frame to the host, through the injected link faults."""
        if self.killed or self._silent:
            return
        frame = self._through_faults(frame)
        if frame is not None and self.transport.write(frame):
            self.frames_sent += 1

    # -- faults ---------------------------------------------------------------------------------------------
    def unknown_next(self, frames: int) -> None:
        """Send `frames` well-formed frames of a message id no dialect knows, at the next step."""
        self._unknown_left += frames

    def _close_wire(self) -> None:
        """The link end dies (socket closed)."""
        self.transport.close()


def _unknown_frame(system: int, component: int) -> bytes:
    """A well-formed MAVLink 2 frame (8-byte payload) of a message id no dialect defines."""
    msg_id = UNKNOWN_MESSAGE_ID
    header = bytes((0xFD, 8, 0, 0, 0, system, component, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16))
    return header + bytes(8) + b"\x00\x00"


def main(argv: list[str] | None = None) -> int:
    """`python -m hal.mavlink.vehicle_sim`: serve an emulated vehicle on 127.0.0.1 in real time until killed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--autopilot", choices=tuple(ap.RULES), default="px4")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--port", type=int, default=0, help="UDP port on 127.0.0.1 (0: any free one)")
    args = parser.parse_args(argv)
    peer = VehiclePeer(args.autopilot, VehicleSimParams(), VehicleParams(), World(), args.seed, args.port)
    return serve_until_terminated(peer, peer.port, period_s=0.004)


if __name__ == "__main__":
    sys.exit(main())
