"""Unit and frame conversions at the MAVLink edge: SI inside, MAVLink's units and quaternions on the wire.

Frames: the HAL's inertial frame I is z-down (x, y, z = north-like, east-like, down) and the body
frame H is FRD (x forward, y right, z down), so MAVLink's MAV_FRAME_LOCAL_NED and MAV_FRAME_BODY_FRD
map onto them without any axis change: LOCAL_POSITION_NED / VISION_POSITION_ESTIMATE x, y, z are
r_I directly, ATTITUDE roll, pitch, yaw are the HAL's ZYX Tait-Bryan angles (R_IH = Rz Ry Rx), and
the SET_ATTITUDE_TARGET quaternion (w, x, y, z) "from MAV_FRAME_LOCAL_NED to MAV_FRAME_BODY_FRD"
is the Hamilton quaternion of R_IH. Only the origin and the yaw reference differ between the
autopilot's frame and the SLAM map (the autopilot's yaw is its own estimate).
"""

from __future__ import annotations

import math
from typing import Sequence

STANDARD_GRAVITY_M_S2 = 9.80665  # the "G" of MAVLink's milli-G fields (ArduPilot's GRAVITY_MSS)
UINT16_UNKNOWN = 65535  # "UINT16_MAX: not sent" (SYS_STATUS.voltage_battery, BATTERY_STATUS.voltages)
ISA_T0_K, ISA_LAPSE_K_M = 288.15, 0.0065  # the standard atmosphere's sea-level temperature and lapse rate
ISA_EXPONENT = 0.190263  # R L / (g M) of the standard atmosphere's pressure-altitude law


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll), the body-to-NED rotation."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def euler_from_quaternion(q: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a unit quaternion (w, x, y, z); the inverse of `quaternion_from_euler`."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_norm(q: Sequence[float]) -> float:
    return math.sqrt(sum(float(v) * float(v) for v in q))


def thrust_to_normalised(thrust_n: float, hover_thrust_n: float, hover_ratio: float) -> float:
    """Collective thrust in N to SET_ATTITUDE_TARGET.thrust in 0..1, linear through the hover calibration."""
    return min(1.0, max(0.0, hover_ratio * thrust_n / hover_thrust_n))


def normalised_to_thrust(thrust: float, hover_thrust_n: float, hover_ratio: float) -> float:
    """The inverse of `thrust_to_normalised` (the emulated autopilot's motor mixer)."""
    return max(0.0, thrust) * hover_thrust_n / hover_ratio


def milli_g_to_m_s2(value: float) -> float:
    return value * STANDARD_GRAVITY_M_S2 / 1000.0


def m_s2_to_milli_g(value: float) -> int:
    return _int16(round(value * 1000.0 / STANDARD_GRAVITY_M_S2))


def mrad_s_to_rad_s(value: float) -> float:
    return value / 1000.0


def rad_s_to_mrad_s(value: float) -> int:
    return _int16(round(value * 1000.0))


def _int16(value: int) -> int:
    return max(-32768, min(32767, int(value)))


def pressure_altitude_m(pressure_pa: float, reference_pa: float) -> float:
    """Metres up from the reference pressure's level, by the standard atmosphere (the barometric formula)."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_pa / reference_pa) ** ISA_EXPONENT)


def pressure_at_altitude_pa(altitude_m: float, sea_level_pa: float = 101325.0) -> float:
    """The inverse of `pressure_altitude_m` (the emulated barometer's pressure)."""
    return sea_level_pa * (1.0 - ISA_LAPSE_K_M * altitude_m / ISA_T0_K) ** (1.0 / ISA_EXPONENT)


def battery_status_volts(voltages: Sequence[int], voltages_ext: Sequence[int] = ()) -> float | None:
    """BATTERY_STATUS cell voltages (mV, UINT16_MAX = no such cell) to the pack voltage, None when unknown."""
    cells = [v for v in list(voltages) + list(voltages_ext) if v not in (UINT16_UNKNOWN, 0)]
    return sum(cells) / 1000.0 if cells else None


class VehicleTime:
    """Vehicle timestamps mapped to host time with the smallest latency seen (one-way time sync).

    A stamp that jumps back by more than `reboot_s` means the vehicle restarted: sync again.
    """

    def __init__(self, reboot_s: float = 1.0) -> None:
        self.offset_s = math.inf
        self.last_stamp_s: float | None = None
        self.reboot_s = reboot_s

    def host_time(self, stamp_s: float, t_rx_s: float) -> float:
        if self.last_stamp_s is not None and stamp_s < self.last_stamp_s - self.reboot_s:
            self.offset_s = math.inf
        self.last_stamp_s = stamp_s
        self.offset_s = min(self.offset_s, t_rx_s - stamp_s)
        return min(t_rx_s, stamp_s + self.offset_s)
