"""What the ground-station link reports, as tables: the mission state as a PX4 flight mode, the read-only mission
parameters, the SYS_STATUS sensor bits.

Modes: HEARTBEAT carries autopilot MAV_AUTOPILOT_PX4 and PX4's custom mode (main mode << 16 | sub mode << 24) with
the matching base-mode flags, which QGroundControl and MAVProxy (pymavlink's `mode_string_v10`) decode by name:

| state                          | PX4 mode (main.sub)  | shown as   |
|--------------------------------|----------------------|------------|
| preflight                      | AUTO.MISSION         | MISSION    |
| takeoff, acquire               | AUTO.TAKEOFF         | TAKEOFF    |
| flight_hover, flight_realign   | AUTO.LOITER          | LOITER     |
| flight_waypoint                | AUTO.MISSION         | MISSION    |
| safethrust                     | STABILIZED           | STABILIZED |
| land, blindland, landed, abort | AUTO.LAND            | LAND       |
| emergency                      | MANUAL               | MANUAL     |
The exact state is in every state change's STATUSTEXT ("source -> dest (trigger: reason)") and in the one
("state NAME") sent when a ground station is first heard.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from executive.vocabulary import State

MAV_AUTOPILOT_PX4 = 12
PX4_MANUAL, PX4_AUTO, PX4_STABILIZED = 1, 4, 7
PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_LAND = 2, 3, 4, 6
_AUTO_FLAGS = (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
               | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
_MANUAL_FLAGS = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED

PX4_MODES: dict[str, tuple[int, int]] = {  # state -> (main mode, sub mode)
    State.PREFLIGHT: (PX4_AUTO, PX4_AUTO_MISSION), State.TAKEOFF: (PX4_AUTO, PX4_AUTO_TAKEOFF),
    State.ACQUIRE: (PX4_AUTO, PX4_AUTO_TAKEOFF), State.HOVER: (PX4_AUTO, PX4_AUTO_LOITER),
    State.REALIGN: (PX4_AUTO, PX4_AUTO_LOITER), State.WAYPOINT: (PX4_AUTO, PX4_AUTO_MISSION),
    State.SAFETHRUST: (PX4_STABILIZED, 0), State.LAND: (PX4_AUTO, PX4_AUTO_LAND),
    State.BLINDLAND: (PX4_AUTO, PX4_AUTO_LAND), State.LANDED: (PX4_AUTO, PX4_AUTO_LAND),
    State.ABORT: (PX4_AUTO, PX4_AUTO_LAND), State.EMERGENCY: (PX4_MANUAL, 0),
}


def heartbeat_mode(state: str, armed: bool) -> tuple[int, int]:
    """(base_mode, custom_mode) of HEARTBEAT for a state (an unknown one reports LOITER)."""
    main, sub = PX4_MODES.get(state, (PX4_AUTO, PX4_AUTO_LOITER))
    flags = _AUTO_FLAGS if main == PX4_AUTO else _MANUAL_FLAGS
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | flags | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return base, (main << 16) | (sub << 24)


def mission_parameters(mission) -> dict[str, float]:
    """The read-only parameters a ground station may list (PARAM_REQUEST_LIST / READ): ids of at most 16
    characters, SI values as REAL32, in this order."""
    plan, fence, vehicle = mission.mission, mission.geofence, mission.vehicle
    return {
        "MIS_TAKEOFF_ALT": plan.takeoff_height_m, "MIS_WP_COUNT": float(len(plan.waypoints)),
        "MIS_CRUISE_SPD": plan.cruise_speed_m_s, "MIS_LAND": float(plan.land), "MIS_MAX_TIME": mission.max_time_s,
        "GF_X_MIN": fence.x_m[0], "GF_X_MAX": fence.x_m[1], "GF_Y_MIN": fence.y_m[0], "GF_Y_MAX": fence.y_m[1],
        "GF_MAX_HGT": fence.max_height_m, "VEH_MASS": vehicle.mass_kg, "VEH_LOOP_DELAY": vehicle.loop_delay_s,
        "HOV_CONV_RMS": mission.hover.converged_rms_m, "RLN_DIST": mission.realign.distance_m,
        "LND_DESC_RATE": mission.land.descent_rate_m_s,
        "BAT_LOW_V": mission.failsafe.health.battery_low_v, "BAT_CRIT_V": mission.failsafe.health.battery_critical_v,
    }


S = mavlink
SENSORS_PRESENT = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | S.MAV_SYS_STATUS_SENSOR_VISION_POSITION | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | S.MAV_SYS_STATUS_SENSOR_BATTERY)
_CONTROL = S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
_UNHEALTHY = {  # health flag -> the sensor bits it clears
    "estimator_lost": S.MAV_SYS_STATUS_SENSOR_VISION_POSITION, "pose_stale": S.MAV_SYS_STATUS_SENSOR_VISION_POSITION,
    "estimator_exception": S.MAV_SYS_STATUS_SENSOR_VISION_POSITION,
    "battery_low": S.MAV_SYS_STATUS_SENSOR_BATTERY, "battery_critical": S.MAV_SYS_STATUS_SENSOR_BATTERY,
    "attitude_excessive": S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION, "geofence_breach": _CONTROL,
}
CLOSED_LOOP = (State.ACQUIRE, State.HOVER, State.WAYPOINT, State.REALIGN, State.LAND)


def sensor_bits(state: str, flags: tuple[str, ...], armed: bool, imu_samples: int) -> tuple[int, int, int]:
    """(present, enabled, healthy) of SYS_STATUS: position control enabled while flying closed loop, motor
    outputs while armed; a raised health flag clears the bits of what it judges, no IMU sample clears the IMU's."""
    enabled = SENSORS_PRESENT & ~(_CONTROL | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
    enabled |= _CONTROL if state in CLOSED_LOOP else 0
    enabled |= S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS if armed else 0
    healthy = SENSORS_PRESENT
    for flag in flags:
        healthy &= ~_UNHEALTHY.get(flag, 0)
    if imu_samples == 0:
        healthy &= ~(S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL)
    return SENSORS_PRESENT, enabled, healthy
