"""The autopilot as the emulated MAVLink vehicle runs it: commands, modes, arming, setpoints, control, failsafes.

Each autopilot's rules from shared/reference/protocols.md section 3 (see hal.mavlink.vehicle_sim for
the summary): COMMAND_LONG (DO_SET_MODE, COMPONENT_ARM_DISARM, SET_MESSAGE_INTERVAL) answered with
COMMAND_ACK, SET_ATTITUDE_TARGET under PX4's or ArduPilot's acceptance rules, PARAM_REQUEST_READ /
PARAM_SET on the vehicle's parameters (GUID_OPTIONS, ATC_ANGLE_BOOST, MOT_THST_HOVER; PX4's
MPC_THR_HOVER), VISION_POSITION_ESTIMATE recorded; then, each step, the attitude and thrust
references to the simulated vehicle (ArduPilot's angle boost included), the setpoint-loss and GCS
failsafes, the land detector and the auto-disarm. A plain disarm is refused until the land detector
says landed (PX4: TEMPORARILY_REJECTED, ArduPilot: FAILED), a forced one (21196) never. The sources
are cited in hal.mavlink.autopilot. Modelling choices marked [assumption] are not in the protocol notes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hal.frames import wrap_angle
from hal.mavlink import autopilot as ap
from hal.mavlink.convert import euler_from_quaternion, normalised_to_thrust, quaternion_norm
from hal.mavlink.params import VehicleSimParams
from hal.types import AttitudeCommand, AttitudeEstimate

SETPOINT_STREAM_GAP_S = 0.5  # "> 2 Hz": a longer gap breaks PX4's proof-of-life stream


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


@dataclass
class LandDetector:
    """[assumption] The autopilot's land detector: landed once on the ground for `delay_s`."""

    delay_s: float
    ground_since_s: float | None

    def update(self, t_s: float, on_ground: bool) -> None:
        if not on_ground:
            self.ground_since_s = None
        elif self.ground_since_s is None:
            self.ground_since_s = t_s

    def landed(self, t_s: float) -> bool:
        return self.ground_since_s is not None and t_s - self.ground_since_s >= self.delay_s - 1e-9


class InnerLoops:
    """Mixin of EmulatedAutopilot: the loops it closes on the simulated vehicle, yaw (to the setpoint's
    yaw) and vertical speed (its altitude-hold and landing behaviour). The host provides `sim`,
    `sensors`, `params` and `vehicle`."""

    def _yaw_rate(self, sp: ReceivedSetpoint) -> float:
        yaw = self.sensors.attitude.yaw_rad if self.sensors.attitude is not None else sp.yaw_rad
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


class EmulatedAutopilot(InnerLoops):
    """Base of the emulated vehicle: the autopilot's state and rules. The vehicle class provides `sim`
    (the SimBackend flown), `sensors` (the board's, for the reported yaw) and `mav` (where acks,
    parameter values and status texts go)."""

    def _init_autopilot(self, autopilot: str, params: VehicleSimParams) -> None:
        self.params = params
        self.rules = ap.rules_for(autopilot)
        self.vehicle = self.sim.vehicle
        self.hover_ratio = params.hover_thrust_ratio or self.vehicle.hover_thrust_n / self.vehicle.max_thrust_n
        self.armed = False
        self.custom_mode = ap.px4_custom_mode(1) if self.rules.name == "px4" else 0  # MANUAL / STABILIZE
        self.setpoint: ReceivedSetpoint | None = None
        self.stream_since_s: float | None = None  # PX4 proof of life: the current unbroken setpoint stream
        self.hold = False  # ArduPilot: a setpoint asked it to hold (throttle ignored, mixed rates)
        self.companion_heartbeat_s: float | None = None
        self.landed_since_s: float | None = None
        self.land_detector = LandDetector(params.land_detect_s, 0.0 if self.sim.on_ground else None)
        self.params_store, self.param_types = vehicle_parameters(self.rules, params, self.hover_ratio)
        self.intervals_s = {ap.MSG_ATTITUDE: 1.0 / params.attitude_rate_hz,
                            self.rules.imu_message: 1.0 / params.imu_rate_hz,
                            ap.MSG_SYS_STATUS: 1.0 / params.status_rate_hz}
        self.intervals_s.setdefault(self.rules.baro_message, 1.0 / params.pressure_rate_hz)
        self._next_send = {msg_id: 0.0 for msg_id in self.intervals_s}
        self.events: list[tuple[float, str]] = []
        self.vision_poses: list[tuple[float, tuple[float, ...]]] = []
        self.rx_errors = 0
        self.rejected_setpoints = 0
        self.commands: list[tuple[float, int, int]] = []  # (t, command, result)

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
                value = float(msg.param_value)
                self.params_store[name] = value if self.param_types[name] == ap.MAV_PARAM_TYPE_REAL32 else round(value)
                self.events.append((t_s, f"param {name} = {self.params_store[name]:g}"))
                self._param_value(name)
        elif kind == "VISION_POSITION_ESTIMATE":
            self.vision_poses.append((t_s, (msg.x, msg.y, msg.z, msg.roll, msg.pitch, msg.yaw)))

    def _for_me(self, system: int, component: int) -> bool:
        return system in (0, self.params.system_id) and component in (0, self.params.component_id)

    def _param_value(self, name: str) -> None:
        if name in self.params_store:
            names = sorted(self.params_store)
            self.mav.param_value_send(name.encode(), self.params_store[name], self.param_types[name], len(names),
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
        if not force and not self.land_detector.landed(t_s):
            self._status(t_s, mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return (mavlink.MAV_RESULT_TEMPORARILY_REJECTED if self.rules.name == "px4"
                    else mavlink.MAV_RESULT_FAILED)
        self._disarm(t_s, "forced" if force else "commanded, landed")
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
        self.land_detector.update(t_s, self.sim.on_ground)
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
            thrust = min(1.0, max(-1.0, sp.thrust))
            if int(self.params_store[ap.ATC_ANGLE_BOOST]):
                thrust = boosted_thrust(thrust, sp, self.sensors.attitude)
            thrust = normalised_to_thrust(min(1.0, thrust), self.vehicle.hover_thrust_n, self.hover_ratio)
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

    def _status(self, t_s: float, severity: int, text: str) -> None:
        self.events.append((t_s, text))
        self.mav.statustext_send(severity, text.encode()[:50])


def vehicle_parameters(rules: ap.AutopilotRules, params: VehicleSimParams, hover_ratio: float
                       ) -> tuple[dict[str, float], dict[str, int]]:
    """The parameters the emulated autopilot answers for, with their MAV_PARAM_TYPE."""
    hover = params.hover_param or hover_ratio
    if rules.name == "ardupilot":
        return ({ap.GUID_OPTIONS: float(params.guid_options), ap.ATC_ANGLE_BOOST: float(params.angle_boost),
                 ap.MOT_THST_HOVER: hover},
                {ap.GUID_OPTIONS: ap.MAV_PARAM_TYPE_INT32, ap.ATC_ANGLE_BOOST: ap.MAV_PARAM_TYPE_INT8,
                 ap.MOT_THST_HOVER: ap.MAV_PARAM_TYPE_REAL32})
    return {ap.MPC_THR_HOVER: hover}, {ap.MPC_THR_HOVER: ap.MAV_PARAM_TYPE_REAL32}


def boosted_thrust(thrust: float, sp: ReceivedSetpoint, attitude: AttitudeEstimate | None) -> float:
    """ArduPilot's ``get_throttle_boosted`` (AC_AttitudeControl_Multi.cpp): divided by the cosine of the
    target's thrust angle (at least 0.1), faded out by ``10 cos(tilt)`` past ~84 deg of actual tilt."""
    cos_tilt = math.cos(attitude.roll_rad) * math.cos(attitude.pitch_rad) if attitude is not None else 1.0
    inverted_factor = min(1.0, max(0.0, 10.0 * cos_tilt))
    cos_tilt_target = math.cos(sp.roll_rad) * math.cos(sp.pitch_rad)  # cos(_thrust_angle) of the target
    return thrust * inverted_factor / min(1.0, max(0.1, cos_tilt_target))


def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")
