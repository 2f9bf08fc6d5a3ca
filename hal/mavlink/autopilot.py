"""Per-autopilot rules for offboard attitude control: mode numbers, SET_ATTITUDE_TARGET type_mask, arming order.

Sources (shared/reference/protocols.md sections 3.1-3.3):

* PX4 OFFBOARD: setpoints must stream at > 2 Hz, and for more than a second before the switch;
  mode by MAV_CMD_DO_SET_MODE (176) with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and custom main mode 6;
  HEARTBEAT.custom_mode carries the main mode in bits 16-23 (OFFBOARD = 6 << 16 = 393216);
  arm with MAV_CMD_COMPONENT_ARM_DISARM (400). Attitude + thrust setpoints are supported, so the
  type_mask ignores the roll and pitch rates and keeps the yaw rate as a feed-forward (0b00000011).
* ArduPilot Copter GUIDED_NOGPS (mode 20): SET_ATTITUDE_TARGET only in guided modes; the body rates
  are all-or-nothing (a mixed mask makes the vehicle hold), so the yaw rate is integrated into the
  quaternion and all three rates are ignored (0b00000111); `thrust` is a climb rate unless
  GUID_OPTIONS bit 3 (8, SetAttitudeTarget_ThrustAsThrust) is set, which the backend checks before arming.

Both: the quaternion's yaw is the autopilot's own yaw estimate plus the integrated yaw-rate
command, and armed = HEARTBEAT.base_mode & MAV_MODE_FLAG_SAFETY_ARMED (128).

Thrust and tilt. The executive's input transformation already divides the thrust by
cos(roll) cos(pitch). ArduPilot does it a second time while ATC_ANGLE_BOOST is 1 (its default,
``AP_GROUPINFO("ANGLE_BOOST", 12, AC_AttitudeControl, _angle_boost_enabled, 1)`` in
libraries/AC_AttitudeControl/AC_AttitudeControl.cpp@5ecd6a1c): GUIDED_NOGPS' ``angle_control_run``
calls ``attitude_control->set_throttle_out(guided_angle_state.thrust, true, ...)``
(ArduCopter/mode_guided.cpp@60456ecb), whose ``apply_angle_boost`` goes through
``get_throttle_boosted``: ``throttle_in * inverted_factor / cos(_thrust_angle)``
(AC_AttitudeControl_Multi.cpp@67c57528). So towards a boosting ArduPilot the backend sends the thrust
times cos(roll*) cos(pitch*), which the boost divides out again (`Setpoint.autopilot_boosts`). PX4 has
no equivalent in offboard attitude control: a quadrotor's SET_ATTITUDE_TARGET thrust goes straight
to ``thrust_body[2] = -thrust`` (src/modules/mavlink/mavlink_receiver.cpp@00113a32), so nothing to
check there.

Hover thrust: the normalised thrust at hover is a vehicle parameter, PX4's MPC_THR_HOVER ("Vertical
thrust required to hover", norm 0.1..0.8, src/modules/mc_pos_control/multicopter_position_control_params.c
@03183cca) and ArduPilot's MOT_THST_HOVER ("Motor thrust needed to hover expressed as a number from 0
to 1", libraries/AP_Motors/AP_MotorsMulticopter.cpp@c1a9f750).

Disarm: both refuse a plain disarm (param2 0) while their land detector says the vehicle flies: PX4's
``Commander::disarm`` answers "Disarming denied: not landed" (TEMPORARILY_REJECTED; Commander.cpp
@08c2d96e), Copter accepts only when ``copter.ap.land_complete`` (else MAV_RESULT_FAILED;
ArduCopter/GCS_Mavlink.cpp@a3cee4f0). param2 = 21196 (``magic_force_disarm_value``) skips the
check: the emergency motor cut only.

Barometer: PX4 puts ``pressure_alt = air_data.baro_alt_meter`` in HIGHRES_IMU and marks it with
``fields_updated |= (1 << 9) | (1 << 11) | (1 << 12)`` when the air data is new
(src/modules/mavlink/streams/HIGHRES_IMU.hpp@25ed6b67); ArduPilot streams SCALED_PRESSURE
(``press_abs = barometer.get_pressure(instance) * 0.01f`` hPa, temperature in cdegC;
libraries/GCS_MAVLink/GCS_Common.cpp@8b405e26 ``send_scaled_pressure_instance``).
"""

from __future__ import annotations

from dataclasses import dataclass

import math

from hal.mavlink.convert import quaternion_from_euler, thrust_to_normalised

# pymavlink.mavutil.mavlink (common): ATTITUDE_TARGET_TYPEMASK_*
BODY_ROLL_RATE_IGNORE = 1
BODY_PITCH_RATE_IGNORE = 2
BODY_YAW_RATE_IGNORE = 4
THROTTLE_IGNORE = 64
ATTITUDE_IGNORE = 128
BODY_RATES_IGNORE = BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE | BODY_YAW_RATE_IGNORE

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
FORCE_ARM_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: "disarming in flight" (common.xml): emergency only
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

MSG_ATTITUDE, MSG_SYS_STATUS, MSG_SCALED_IMU, MSG_HIGHRES_IMU, MSG_SCALED_PRESSURE = 30, 1, 26, 105, 29
HIGHRES_IMU_BARO_FIELDS = (1 << 9) | (1 << 11) | (1 << 12)  # abs_pressure, pressure_alt, temperature

PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
PX4_OFFBOARD, PX4_AUTO, PX4_AUTO_LAND = 6, 4, 6
COPTER_MODES = {0: "STABILIZE", 4: "GUIDED", 9: "LAND", 20: "GUIDED_NOGPS"}
COPTER_GUIDED, COPTER_LAND, COPTER_GUIDED_NOGPS = 4, 9, 20
GUID_OPTIONS = "GUID_OPTIONS"
GUID_OPTION_THRUST_AS_THRUST = 1 << 3
ATC_ANGLE_BOOST = "ATC_ANGLE_BOOST"
MPC_THR_HOVER, MOT_THST_HOVER = "MPC_THR_HOVER", "MOT_THST_HOVER"
MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 2, 6, 9


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 main/sub mode."""
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Setpoint:
    """The SET_ATTITUDE_TARGET fields of one attitude command, in wire units."""

    type_mask: int
    q: tuple[float, float, float, float]
    body_yaw_rate: float
    thrust: float  # what goes on the wire: without our tilt compensation when the autopilot boosts


@dataclass(frozen=True)
class AutopilotRules:
    """What differs between PX4 and ArduPilot for roll*, pitch*, yaw-rate*, thrust* control."""

    name: str
    mav_autopilot: int
    control_mode: int  # HEARTBEAT.custom_mode while the companion is in control
    type_mask: int
    imu_message: int  # the IMU message to request: HIGHRES_IMU (SI floats) or SCALED_IMU (mG, mrad/s)
    stream_before_mode: bool  # PX4: the setpoint stream must run before the switch
    thrust_option: tuple[str, int] | None  # a parameter bit that makes `thrust` a thrust
    hover_param: str  # the normalised hover thrust parameter
    angle_boost_param: str | None  # a parameter that makes the autopilot divide the thrust by cos(tilt)
    baro_message: int  # the message that carries the pressure altitude

    def mode_command(self) -> tuple[float, float, float]:
        """DO_SET_MODE params 1..3 that select the control mode."""
        if self.name == "px4":
            return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_OFFBOARD), 0.0
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(COPTER_GUIDED_NOGPS), 0.0

    def in_control(self, custom_mode: int | None) -> bool:
        if custom_mode is None:
            return False
        if self.name == "px4":  # main mode only: "custom_main_mode = (custom_mode & 0xFF0000) >> 16"
            return (custom_mode & 0xFF0000) >> 16 == PX4_OFFBOARD
        return custom_mode == self.control_mode

    def mode_name(self, custom_mode: int | None) -> str:
        if custom_mode is None:
            return "unknown"
        if self.name == "px4":
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            name = PX4_MAIN_MODES.get(main, f"main {main}")
            if main == PX4_AUTO:
                name += "." + PX4_AUTO_SUB_MODES.get(sub, str(sub))
            return name
        return COPTER_MODES.get(custom_mode, f"mode {custom_mode}")

    def setpoint(self, roll_rad: float, pitch_rad: float, yaw_sp_rad: float, yaw_rate_rad_s: float,
                 thrust_n: float, hover_thrust_n: float, hover_ratio: float, autopilot_boosts: bool) -> Setpoint:
        """Attitude (roll*, pitch*, the integrated yaw), the yaw-rate feed-forward where allowed, thrust 0..1
        (times cos(roll*) cos(pitch*) when the autopilot divides by it again)."""
        q = quaternion_from_euler(roll_rad, pitch_rad, yaw_sp_rad)
        rate = yaw_rate_rad_s if not self.type_mask & BODY_YAW_RATE_IGNORE else 0.0
        tilt_factor = math.cos(roll_rad) * math.cos(pitch_rad) if autopilot_boosts else 1.0
        return Setpoint(self.type_mask, q, rate,
                        thrust_to_normalised(thrust_n * tilt_factor, hover_thrust_n, hover_ratio))


PX4 = AutopilotRules(name="px4", mav_autopilot=MAV_AUTOPILOT_PX4, control_mode=px4_custom_mode(PX4_OFFBOARD),
                     type_mask=BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE, imu_message=MSG_HIGHRES_IMU,
                     stream_before_mode=True, thrust_option=None, hover_param=MPC_THR_HOVER, angle_boost_param=None,
                     baro_message=MSG_HIGHRES_IMU)
ARDUPILOT = AutopilotRules(name="ardupilot", mav_autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
                           control_mode=COPTER_GUIDED_NOGPS, type_mask=BODY_RATES_IGNORE,
                           imu_message=MSG_SCALED_IMU, stream_before_mode=False,
                           thrust_option=(GUID_OPTIONS, GUID_OPTION_THRUST_AS_THRUST), hover_param=MOT_THST_HOVER,
                           angle_boost_param=ATC_ANGLE_BOOST, baro_message=MSG_SCALED_PRESSURE)
RULES = {"px4": PX4, "ardupilot": ARDUPILOT}


def rules_for(autopilot: str) -> AutopilotRules:
    try:
        return RULES[autopilot]
    except KeyError:
        raise ValueError(f"autopilot: must be one of {', '.join(RULES)}, got {autopilot!r}") from None
