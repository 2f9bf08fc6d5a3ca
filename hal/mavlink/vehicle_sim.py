"""A minimal MAVLink vehicle: an emulated PX4 or ArduPilot Copter on UDP 127.0.0.1, flying hal.sim's physics.

It speaks only what offboard attitude control needs, with each autopilot's rules from
shared/reference/protocols.md section 3: HEARTBEAT (1 Hz), COMMAND_LONG / COMMAND_ACK for
DO_SET_MODE, COMPONENT_ARM_DISARM and SET_MESSAGE_INTERVAL, SET_ATTITUDE_TARGET, PARAM_REQUEST_READ /
PARAM_SET / PARAM_VALUE (ArduPilot's GUID_OPTIONS), VISION_POSITION_ESTIMATE (recorded), and
streams ATTITUDE, HIGHRES_IMU (PX4) or SCALED_IMU (ArduPilot) and SYS_STATUS from the simulator's
sensor models. The vehicle under it is a `hal.sim.backend.SimBackend`.

PX4: OFFBOARD is refused until setpoints have streamed for more than `px4_offboard_signal_s` at > 2 Hz;
arming is accepted in OFFBOARD only; without a setpoint for `px4_offboard_loss_s` it leaves OFFBOARD
for AUTO.LAND. ArduPilot: setpoints act only in GUIDED / GUIDED_NOGPS, THROTTLE_IGNORE or mixed body
rates make it hold, a non-unit quaternion is ignored, `thrust` is a climb rate unless GUID_OPTIONS
bit 3 is set; after `ardupilot_attitude_timeout_s` without a setpoint it levels and holds its height,
after `ardupilot_gcs_timeout_s` without the companion's HEARTBEAT it lands. Both disarm in flight
only when forced (21196) and disarm by themselves after landing.

Time: `step_to(t)` is one autopilot step: read the host's datagrams, handle them at the current
time, set the attitude/thrust references, integrate the physics to t, then send the telemetry
due. The backend's lockstep clock passes its byte count so every byte it wrote is read first;
`serve()` runs the same steps on the wall clock (``python -m hal.mavlink.vehicle_sim``).

Modelling choices marked [assumption] are not in the protocol notes: mode refusal codes, the
hold and land behaviours (a vertical-speed loop on the true climb rate, as a barometer-aided
autopilot would have), the default stream rates, the yaw gains, the auto-disarm delay.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hal.backend import HalError
from hal.linkfaults import LinkFaultInjection
from hal.mavlink import autopilot as ap
from hal.frames import wrap_angle
from hal.mavlink.convert import (euler_from_quaternion, m_s2_to_milli_g, normalised_to_thrust, quaternion_norm,
                                 rad_s_to_mrad_s)
from hal.sim.backend import SimBackend, SimParams
from hal.world import World
from hal.types import AttitudeCommand, AttitudeEstimate, CameraFrame, ImuSample
from hal.vehicle import VehicleParams
from hal.wire.mavlink_transport import UdpTransport

LOOPBACK = "127.0.0.1"
MAV_TYPE_QUADROTOR = 2
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
MAV_PARAM_TYPE_INT32 = 6
SETPOINT_STREAM_GAP_S = 0.5  # "> 2 Hz": a longer gap breaks PX4's proof-of-life stream
UNKNOWN_MESSAGE_ID = 0xABCDE  # a message id no dialect defines (for the unknown-message fault)


@dataclass(frozen=True)
class VehicleSimParams:
    """The emulated vehicle: its world (SimParams), autopilot timings and gains, link faults."""

    sim: SimParams = field(default_factory=SimParams)
    hover_thrust_ratio: float | None = None  # the true normalised thrust at hover (MPC_THR_HOVER / MOT_THST_HOVER);
    # None: m g / max_thrust_n (full thrust is the vehicle's maximum)
    system_id: int = 1
    component_id: int = 1
    heartbeat_rate_hz: float = 1.0
    attitude_rate_hz: float = 20.0  # [assumption] streams before SET_MESSAGE_INTERVAL asks otherwise
    imu_rate_hz: float = 50.0
    status_rate_hz: float = 2.0
    px4_offboard_signal_s: float = 1.0  # "only after receiving the signal for more than a second"
    px4_offboard_loss_s: float = 1.0  # COM_OF_LOSS_T [assumption: its default]
    ardupilot_attitude_timeout_s: float = 1.0  # GUIDED_ATTITUDE_TIMEOUT_MS 1000
    ardupilot_gcs_timeout_s: float = 5.0  # FS_GCS_TIMEOUT [assumption: its default]
    guid_options: int = ap.GUID_OPTION_THRUST_AS_THRUST  # ArduPilot GUID_OPTIONS as set on the vehicle
    wpnav_speed_up_m_s: float = 2.5  # WPNAV_SPEED_UP [assumption: default 250 cm/s]
    wpnav_speed_dn_m_s: float = 1.5  # WPNAV_SPEED_DN [assumption: default 150 cm/s]
    land_speed_m_s: float = 0.5  # failsafe landing descent [assumption]
    climb_gain_s_m: float = 1.0  # [assumption] vertical-speed loop: thrust change (of hover) per m/s of error
    yaw_gain_per_s: float = 2.8  # [assumption] yaw attitude loop P gain (rad/s per rad of error)
    auto_disarm_s: float = 2.0  # [assumption] on the ground this long after a landing: motors off
    corrupt_probability: float = 0.0  # per sent frame: flip one bit
    drop_probability: float = 0.0  # per sent frame: never sent

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        self.sim.validate()
        for name in ("heartbeat_rate_hz", "attitude_rate_hz", "imu_rate_hz", "status_rate_hz",
                     "px4_offboard_signal_s", "px4_offboard_loss_s", "ardupilot_attitude_timeout_s",
                     "ardupilot_gcs_timeout_s", "wpnav_speed_up_m_s", "wpnav_speed_dn_m_s", "land_speed_m_s",
                     "climb_gain_s_m", "yaw_gain_per_s", "auto_disarm_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if self.hover_thrust_ratio is not None and not 0.0 < self.hover_thrust_ratio < 1.0:
            raise ValueError(f"hover_thrust_ratio: must be in (0, 1), got {self.hover_thrust_ratio}")
        for name in ("corrupt_probability", "drop_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must be in [0, 1], got {getattr(self, name)}")
        for name in ("system_id", "component_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name}: must be 1..255, got {getattr(self, name)}")


@dataclass
class ReceivedSetpoint:
    """The newest SET_ATTITUDE_TARGET the autopilot accepted, decoded to SI."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    yaw_rate_rad_s: float | None  # None: ignored by the mask
    thrust: float  # 0..1, or the climb-rate stick for ArduPilot without thrust-as-thrust
    type_mask: int


class _Writer:
    """The file object pymavlink writes packed frames to: every frame goes through the fault filter."""

    def __init__(self, peer: "VehiclePeer") -> None:
        self._peer = peer

    def write(self, frame: bytes) -> None:
        self._peer.transmit(frame)


class VehiclePeer(LinkFaultInjection):
    """The vehicle end of the link: autopilot rules, physics, telemetry, injectable link faults."""

    def __init__(self, autopilot: str, params: VehicleSimParams | None = None, vehicle: VehicleParams | None = None,
                 world: World | None = None, seed: int = 0, port: int = 0) -> None:
        self.params = params = params or VehicleSimParams()
        params.validate()
        self.rules = ap.rules_for(autopilot)
        sim_params = replace(params.sim, faults=tuple(f for f in params.sim.faults if f.kind != "link_drop"))
        self._link_drops = [f for f in params.sim.faults if f.kind == "link_drop"]
        self.sim = SimBackend(sim_params, vehicle, world, seed)
        self.vehicle = self.sim.vehicle
        self.hover_ratio = params.hover_thrust_ratio or self.vehicle.hover_thrust_n / self.vehicle.max_thrust_n
        self.transport = UdpTransport(f"udpin:{LOOPBACK}:{port}", LOOPBACK, port, listen=True)
        self.port = self.transport.local_address[1]
        self.mav = mavlink.MAVLink(_Writer(self), params.system_id, params.component_id)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self._rng = np.random.default_rng([seed, 0x3A71])
        self._lock = threading.RLock()
        self.armed = False
        self.custom_mode = ap.px4_custom_mode(1) if self.rules.name == "px4" else 0  # MANUAL / STABILIZE
        self.setpoint: ReceivedSetpoint | None = None
        self.stream_since_s: float | None = None  # PX4 proof of life: the current unbroken setpoint stream
        self.hold = False  # ArduPilot: a setpoint asked it to hold (throttle ignored, mixed rates)
        self.companion_heartbeat_s: float | None = None
        self.landed_since_s: float | None = None
        self.params_store = {ap.GUID_OPTIONS: float(params.guid_options)} if self.rules.name == "ardupilot" else {}
        self.intervals_s = {ap.MSG_ATTITUDE: 1.0 / params.attitude_rate_hz,
                            self.rules.imu_message: 1.0 / params.imu_rate_hz,
                            ap.MSG_SYS_STATUS: 1.0 / params.status_rate_hz}
        self._next_send = {msg_id: 0.0 for msg_id in self.intervals_s}
        self._next_heartbeat = 0.0
        self.events: list[tuple[float, str]] = []
        self.vision_poses: list[tuple[float, tuple[float, ...]]] = []
        self.camera_frames: list[CameraFrame] = []  # the camera side channel (not part of the MAVLink link)
        self.rx_errors = 0
        self.rejected_setpoints = 0
        self.commands: list[tuple[float, int, int]] = []  # (t, command, result)
        self.frames_sent = self.frames_dropped = self.frames_corrupted = 0
        self.killed = False
        self._corrupt_left = self._drop_left = self._unknown_left = self._corrupt_uplink_left = 0
        self._imu: list[ImuSample] = []
        self._last_imu: ImuSample | None = None
        self._attitude: AttitudeEstimate | None = None
        self._battery_v = 0.0
        self._silent = False  # inside a link drop: replies are not sent

    # -- time -------------------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.sim.time_s

    @property
    def tx_bytes(self) -> int:
        return self.transport.tx_bytes

    def link_dead(self, t_s: float) -> bool:
        return any(f.active(t_s) for f in self._link_drops)

    def step_to(self, t_s: float, host_tx_bytes: int | None = None, barrier_timeout_s: float = 2.0) -> None:
        """One autopilot step (see the module docstring)."""
        with self._lock:
            t0 = self.time_s
            data = self._receive(host_tx_bytes, barrier_timeout_s)
            if data and not self.link_dead(t0):
                if self._corrupt_uplink_left > 0:
                    self._corrupt_uplink_left -= 1
                    data = self._flip_bit(data)
                for msg in self.parser.parse_buffer(data) or []:
                    self._handle(msg, t0)
            self._control(t0)
            self.sim.advance_to(t_s)
            self._collect()
            t1 = self.time_s
            self._silent = self.link_dead(t1)
            self._telemetry(t1)

    def _receive(self, expected_total: int | None, timeout_s: float) -> bytes:
        if self.killed:
            return b""
        if expected_total is None:
            return self.transport.read_available()
        data = self.transport.read_until_total(expected_total, timeout_s)
        if not self.transport.alive:
            raise HalError(f"vehicle peer: {self.transport.error}")
        return data

    def _collect(self) -> None:
        batch = self.sim.read()
        self._imu.extend(batch.imu)
        if batch.attitude is not None:
            self._attitude = batch.attitude
        if batch.battery_v is not None:
            self._battery_v = batch.battery_v
        self.camera_frames.extend(batch.frames)

    # -- what the autopilot receives ------------------------------------------------------------------------
    def _handle(self, msg: mavlink.MAVLink_message, t_s: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
            self.rx_errors += 1
            return
        if kind == "HEARTBEAT":
            self.companion_heartbeat_s = t_s
        elif kind == "SET_ATTITUDE_TARGET":
            if self._for_me(msg.target_system, msg.target_component):
                self._setpoint(msg, t_s)
        elif kind == "COMMAND_LONG":
            if self._for_me(msg.target_system, msg.target_component):
                result = self._command(msg, t_s)
                self.commands.append((t_s, msg.command, result))
                self.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "PARAM_REQUEST_READ":
            if self._for_me(msg.target_system, msg.target_component):
                self._param_value(_param_name(msg.param_id))
        elif kind == "PARAM_SET":
            name = _param_name(msg.param_id)
            if self._for_me(msg.target_system, msg.target_component) and name in self.params_store:
                self.params_store[name] = float(msg.param_value)
                self.events.append((t_s, f"param {name} = {msg.param_value:g}"))
                self._param_value(name)
        elif kind == "VISION_POSITION_ESTIMATE":
            self.vision_poses.append((t_s, (msg.x, msg.y, msg.z, msg.roll, msg.pitch, msg.yaw)))

    def _for_me(self, system: int, component: int) -> bool:
        return system in (0, self.params.system_id) and component in (0, self.params.component_id)

    def _param_value(self, name: str) -> None:
        if name in self.params_store:
            names = sorted(self.params_store)
            self.mav.param_value_send(name.encode(), self.params_store[name], MAV_PARAM_TYPE_INT32, len(names),
                                      names.index(name))

    def _setpoint(self, msg: mavlink.MAVLink_message, t_s: float) -> None:
        """Decode one SET_ATTITUDE_TARGET under the autopilot's acceptance rules."""
        px4 = self.rules.name == "px4"
        if self.stream_since_s is None or self.setpoint is None or t_s - self.setpoint.t_s > SETPOINT_STREAM_GAP_S:
            self.stream_since_s = t_s
        mask = msg.type_mask
        if not px4 and not self._guided():
            self.rejected_setpoints += 1  # "ignored unless copter.flightmode->in_guided_mode()"
            return
        if mask & ap.ATTITUDE_IGNORE or (not px4 and not math.isclose(quaternion_norm(msg.q), 1.0, abs_tol=1e-3)):
            self.rejected_setpoints += 1  # rate-only setpoints are not emulated; ArduPilot: "is_unit_length"
            return
        rates = mask & ap.BODY_RATES_IGNORE
        if not px4 and (mask & ap.THROTTLE_IGNORE or rates not in (0, ap.BODY_RATES_IGNORE)):
            self.hold = True  # THROTTLE_IGNORE: hold; "The body rates are ill-defined": hold
            self.events.append((t_s, "setpoint makes the vehicle hold"))
            self.setpoint = ReceivedSetpoint(t_s, 0.0, 0.0, 0.0, None, 0.0, mask)
            return
        if px4 and mask & ap.THROTTLE_IGNORE:
            self.rejected_setpoints += 1
            return
        roll, pitch, yaw = euler_from_quaternion(msg.q)
        rate = None if mask & ap.BODY_YAW_RATE_IGNORE else float(msg.body_yaw_rate)
        self.hold = False
        self.setpoint = ReceivedSetpoint(t_s, roll, pitch, yaw, rate, float(msg.thrust), mask)

    def _command(self, msg: mavlink.MAVLink_message, t_s: float) -> int:
        command = msg.command
        if command == ap.MAV_CMD_DO_SET_MODE:
            return self._set_mode(msg, t_s)
        if command == ap.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(msg.param1 >= 0.5, round(msg.param2) == ap.FORCE_ARM_DISARM, t_s)
        if command == ap.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1), msg.param2
            if msg_id not in self.intervals_s:
                return mavlink.MAV_RESULT_DENIED
            if interval_us < 0:
                self.intervals_s[msg_id] = math.inf
            elif interval_us > 0:
                self.intervals_s[msg_id] = interval_us * 1e-6
            self._next_send[msg_id] = t_s
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _set_mode(self, msg: mavlink.MAVLink_message, t_s: float) -> int:
        if not int(msg.param1) & ap.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        if self.rules.name == "px4":
            main, sub = int(msg.param2), int(msg.param3)
            if main not in ap.PX4_MAIN_MODES:
                return mavlink.MAV_RESULT_DENIED
            if main == ap.PX4_OFFBOARD and not self._offboard_signal(t_s):
                self._status(t_s, mavlink.MAV_SEVERITY_WARNING, "Offboard not available: no setpoint stream")
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # [assumption] the refusal code
            mode = ap.px4_custom_mode(main, sub)
        else:
            mode = int(msg.param2)
            if mode not in ap.COPTER_MODES:
                return mavlink.MAV_RESULT_DENIED
        if mode != self.custom_mode:
            self.events.append((t_s, f"mode {self.rules.mode_name(mode)}"))
        self.custom_mode = mode
        return mavlink.MAV_RESULT_ACCEPTED

    def _arm_disarm(self, arm: bool, force: bool, t_s: float) -> int:
        if arm:
            if self.armed:
                return mavlink.MAV_RESULT_ACCEPTED
            allowed = self.rules.in_control(self.custom_mode) if self.rules.name == "px4" else \
                self.custom_mode in (0, ap.COPTER_GUIDED, ap.COPTER_GUIDED_NOGPS)
            if not allowed or self.sim.crashed:
                return mavlink.MAV_RESULT_DENIED  # [assumption] PX4 without R/C arms in OFFBOARD only
            self.sim.arm()
            self.armed = True
            self.landed_since_s = None
            self.events.append((t_s, "armed"))
            return mavlink.MAV_RESULT_ACCEPTED
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not self.sim.on_ground and not force:
            return mavlink.MAV_RESULT_DENIED  # "0: arm-disarm unless prevented by safety checks (i.e. when landed)"
        self._disarm(t_s, "forced in flight" if not self.sim.on_ground else "commanded")
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self, t_s: float, why: str) -> None:
        self.sim.disarm()
        self.armed = False
        self.events.append((t_s, f"disarmed ({why})"))

    def _offboard_signal(self, t_s: float) -> bool:
        sp = self.setpoint
        return (sp is not None and self.stream_since_s is not None and t_s - sp.t_s <= SETPOINT_STREAM_GAP_S
                and t_s - self.stream_since_s > self.params.px4_offboard_signal_s)

    def _guided(self) -> bool:
        return self.custom_mode in (ap.COPTER_GUIDED, ap.COPTER_GUIDED_NOGPS)

    # -- the autopilot's control step -------------------------------------------------------------------------
    def _control(self, t_s: float) -> None:
        if self.armed and self.sim.crashed:
            self._disarm(t_s, "crashed")
        if not self.armed:
            self.sim.write(AttitudeCommand.idle())
            return
        self._failsafes(t_s)
        if self._landing():
            self.sim.write(self._climb_command(-self.params.land_speed_m_s))
            self._auto_disarm(t_s)
            return
        sp = self.setpoint
        if self.rules.name == "px4":
            if not self.rules.in_control(self.custom_mode) or sp is None:
                self.sim.write(self._climb_command(0.0))  # [assumption] other modes hold level
                return
            self.sim.write(self._attitude_command(sp, normalised_to_thrust(
                sp.thrust, self.vehicle.hover_thrust_n, self.hover_ratio)))
            return
        timed_out = sp is None or t_s - sp.t_s > self.params.ardupilot_attitude_timeout_s
        if not self._guided() or self.hold or timed_out:
            self.sim.write(self._climb_command(0.0))  # level, zero climb rate
            return
        if int(self.params_store[ap.GUID_OPTIONS]) & ap.GUID_OPTION_THRUST_AS_THRUST:
            thrust = normalised_to_thrust(min(1.0, sp.thrust), self.vehicle.hover_thrust_n,
                                          self.hover_ratio)
            self.sim.write(self._attitude_command(sp, thrust))
            return
        stick = min(1.0, max(0.0, sp.thrust))  # default: thrust is a climb-rate stick around 0.5
        climb = ((stick - 0.5) * 2.0 * self.params.wpnav_speed_up_m_s if stick >= 0.5
                 else -(0.5 - stick) * 2.0 * self.params.wpnav_speed_dn_m_s)
        level = self._climb_command(climb)
        self.sim.write(self._attitude_command(sp, level.thrust_n))

    def _failsafes(self, t_s: float) -> None:
        if self._landing():
            return
        if self.rules.name == "px4":
            sp = self.setpoint
            lost = sp is None or t_s - sp.t_s > self.params.px4_offboard_loss_s
            if self.rules.in_control(self.custom_mode) and lost:
                self.custom_mode = ap.px4_custom_mode(ap.PX4_AUTO, ap.PX4_AUTO_LAND)
                self._status(t_s, mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard setpoints lost, landing")
            return
        hb = self.companion_heartbeat_s
        if hb is None or t_s - hb > self.params.ardupilot_gcs_timeout_s:
            self.custom_mode = ap.COPTER_LAND
            self._status(t_s, mavlink.MAV_SEVERITY_CRITICAL, "GCS failsafe: no heartbeat, landing")

    def _landing(self) -> bool:
        if self.rules.name == "px4":
            return self.custom_mode == ap.px4_custom_mode(ap.PX4_AUTO, ap.PX4_AUTO_LAND)
        return self.custom_mode == ap.COPTER_LAND

    def _auto_disarm(self, t_s: float) -> None:
        if not self.sim.on_ground:
            self.landed_since_s = None
            return
        if self.landed_since_s is None:
            self.landed_since_s = t_s
        if t_s - self.landed_since_s >= self.params.auto_disarm_s:
            self._disarm(t_s, "landed")

    def _yaw_rate(self, sp: ReceivedSetpoint) -> float:
        yaw = self._attitude.yaw_rad if self._attitude is not None else sp.yaw_rad
        rate = (sp.yaw_rate_rad_s or 0.0) + self.params.yaw_gain_per_s * wrap_angle(sp.yaw_rad - yaw)
        limit = self.vehicle.max_yaw_rate_rad_s
        return min(limit, max(-limit, rate))

    def _attitude_command(self, sp: ReceivedSetpoint, thrust_n: float) -> AttitudeCommand:
        return AttitudeCommand(sp.roll_rad, sp.pitch_rad, self._yaw_rate(sp), thrust_n)

    def _climb_command(self, climb_m_s: float) -> AttitudeCommand:
        """Level attitude, thrust from a vertical-speed loop (the autopilot's altitude-hold behaviour)."""
        if self.sim.on_ground and climb_m_s <= 0.0:
            return AttitudeCommand(0.0, 0.0, 0.0, 0.5 * self.vehicle.hover_thrust_n)
        v_down = float(self.sim.body.state[5])
        ratio = 1.0 + self.params.climb_gain_s_m * (v_down + climb_m_s)
        return AttitudeCommand(0.0, 0.0, 0.0, min(1.5, max(0.5, ratio)) * self.vehicle.hover_thrust_n)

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
            self.mav.sys_status_send(0, 0, 0, 0, int(round(self._battery_v * 1000.0)), -1, -1, 0, 0, 0, 0, 0, 0)
        elif msg_id == ap.MSG_ATTITUDE:
            att, latest = self._attitude, self._imu[-1] if self._imu else self._last_imu
            if att is not None and latest is not None:  # body rates from the newest gyro sample
                self.mav.attitude_send(int(round(att.t_s * 1000.0)), att.roll_rad, att.pitch_rad, att.yaw_rad,
                                       *latest.gyro_H)
        else:
            for imu in self._take_imu(self.intervals_s[msg_id]):
                if msg_id == ap.MSG_HIGHRES_IMU:
                    self.mav.highres_imu_send(int(round(imu.t_s * 1e6)), *imu.accel_H, *imu.gyro_H, 0.0, 0.0, 0.0,
                                              0.0, 0.0, 0.0, 0.0, 0b111111)
                else:
                    acc = [m_s2_to_milli_g(v) for v in imu.accel_H]
                    gyro = [rad_s_to_mrad_s(v) for v in imu.gyro_H]
                    self.mav.scaled_imu_send(int(round(imu.t_s * 1000.0)), *acc, *gyro, 0, 0, 0)

    def _take_imu(self, interval_s: float) -> list[ImuSample]:
        """The samples since the previous IMU message: each one when the requested rate reaches the sensor's,
        else their mean (the autopilot's filtered value)."""
        samples, self._imu = self._imu, []
        if not samples:
            return []
        self._last_imu = samples[-1]
        if interval_s <= 1.0 / self.sim.params.imu.rate_hz + 1e-9:
            return samples
        n = len(samples)
        accel = tuple(sum(s.accel_H[i] for s in samples) / n for i in range(3))
        gyro = tuple(sum(s.gyro_H[i] for s in samples) / n for i in range(3))
        return [ImuSample(samples[-1].t_s, accel, gyro)]

    def _status(self, t_s: float, severity: int, text: str) -> None:
        self.events.append((t_s, text))
        self.mav.statustext_send(severity, text.encode()[:50])

    def transmit(self, frame: bytes) -> None:
        """Send one frame to the host, through the injected link faults."""
        if self.killed or self._silent:
            return
        if self._drop_left > 0 or (self.params.drop_probability and self._rng.random() < self.params.drop_probability):
            self._drop_left = max(0, self._drop_left - 1)
            self.frames_dropped += 1
            return
        if self._corrupt_left > 0 or (self.params.corrupt_probability
                                      and self._rng.random() < self.params.corrupt_probability):
            self._corrupt_left = max(0, self._corrupt_left - 1)
            frame = self._flip_bit(frame)
            self.frames_corrupted += 1
        if self.transport.write(frame):
            self.frames_sent += 1

    # -- faults ---------------------------------------------------------------------------------------------
    def unknown_next(self, frames: int) -> None:
        """Send `frames` well-formed frames of a message id no dialect knows, at the next step."""
        self._unknown_left += frames

    def kill(self) -> None:
        """The link end dies (socket closed); the vehicle flies on under its own failsafe."""
        with self._lock:
            if not self.killed:
                self.killed = True
                self.transport.close()

    def close(self) -> None:
        self.kill()

    # -- wall clock -------------------------------------------------------------------------------------------
    def serve(self, stop: threading.Event, period_s: float = 0.004) -> None:
        """Run the autopilot on the wall clock until `stop` is set."""
        t0 = time.monotonic() - self.time_s
        while not stop.is_set():
            self.step_to(time.monotonic() - t0)
            delay = t0 + self.time_s + period_s - time.monotonic()
            if delay > 0:
                stop.wait(delay)


def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")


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
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"PORT {peer.port}", flush=True)
    try:
        peer.serve(stop)
    except KeyboardInterrupt:
        pass
    finally:
        peer.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
