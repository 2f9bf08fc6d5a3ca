"""SI <-> AscTec counts, and the axis conventions of the LL and HL links: the only place units change.

Inside the project everything is SI in the body frame H (x forward, y right, z down).

* LL telemetry (``IMU_CALCDATA``) depends on the LL firmware generation (`LL_FIRMWARES`). ETH's HL
  firmware, which reads the same LL data over SPI, shows both: before commit 986cabe ("new coordinate
  system conversion of LL firmware 2012") its ``sendImuData`` turns the LL's values into ENU as
  ``acc_x = -LL.acc_x``, ``ang_roll = -LL.angle_roll``, ``ang_pitch = +LL.angle_pitch`` (rates alike),
  which is CCNY's ``asctec_proc.cpp`` mapping too (ENU = (-roll, +nick, -yaw), acc negated); from that
  commit on it reads "LL firmware 2012 is NED now": ``acc_x = +LL.acc_x``, ``ang_roll = +LL.angle_roll``,
  ``ang_pitch = -LL.angle_pitch`` (``asctec_hl_firmware/sdk.c@c132196``, ``sendImuData``). So the
  pre-2012 LL reports roll = -roll_H, nick = -pitch_H and acc_x = -f_x, the 2012 LL reports body FRD
  (roll_H, pitch_H, f_x); yaw, acc_y and acc_z are +H in both, the accelerometer reads specific force
  (-1 g on z at rest). [inference] IMU_CALCDATA on the serial link follows the same convention as the
  SPI data (both are the LL's attitude data).
* LL commands (``CTRL_INPUT``) did not change with the generation: ETH's HL firmware writes host ENU
  commands to the LL as ``writeCommand(x, -y, -yaw, z)`` before and after 986cabe, so stick pitch =
  -pitch_H, roll = -roll_H, yaw = +yaw-rate_H.
* HL (``HLI_IMU``, ``HLI_CMD_LL``): ENU body axes (x front, y left, z up), i.e. H with y and z
  negated; the accelerometer reads specific force (+1 g on z at rest).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from hal.frames import wrap_angle

G_M_S2 = 9.81  # the scale g the AscTec firmware uses for its 1/10000 g and mg units

# Stick commands (CTRL_INPUT and HLI_CMD_LL), section 1.7 and 2.4 of the protocol notes.
ANGLE_DEG_PER_COUNT = 0.025  # k_stick 25: +-2047 counts = 51.2 deg
YAW_RATE_DEG_S_PER_COUNT = 0.12  # k_stick_yaw 120
STICK_MAX = 2047
YAW_COMMAND_MAX = 1700  # "such that it's not possible to switch the motors with a bad command"
THRUST_MAX_COUNTS = 4095
HL_THRUST_MAX_COUNTS = 4096  # the ETH host clamps z to 0..4096; the LL saturates at 4095

# LL telemetry units (IMU_CALCDATA).
LL_ANGLE_COUNTS_PER_DEG = 1000.0
LL_ANGVEL_COUNTS_PER_DEG_S = 64.8
LL_ACC_COUNTS_PER_G = 10000.0

# HL telemetry units (HLI_IMU).
HL_ACC_M_S2_PER_COUNT = 9.81e-3  # mg
HL_ANGVEL_DEG_S_PER_COUNT = 0.015
HL_ANGLE_DEG_PER_COUNT = 0.01

INT16 = (-32768, 32767)
INT32 = (-2**31, 2**31 - 1)


@dataclass(frozen=True)
class LlAxes:
    """Signs of the LL's roll, pitch (angles and rates) and x acceleration against H; the rest is +H."""

    roll: int
    pitch: int
    acc_x: int


LL_FIRMWARES: dict[str, LlAxes] = {
    # CCNY asctec_proc.cpp@14be558f; ETH sdk.c before 986cabe: ang_roll = -LL.angle_roll, ang_pitch = LL.angle_pitch
    "pre2012": LlAxes(roll=-1, pitch=-1, acc_x=-1),
    # ETH sdk.c@c132196 sendImuData, "LL firmware 2012 is NED now": acc_x = LL.acc_x, ang_roll = LL.angle_roll
    "from2012": LlAxes(roll=1, pitch=1, acc_x=1),
}


def clamp(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value


def to_count(value: float, lo: int, hi: int) -> int:
    """Round to the nearest count and saturate to [lo, hi], as a fixed-width register would."""
    return int(clamp(round(value), lo, hi))


_DEFAULT_MAX_THRUST_N = 36.0
_DEFAULT_COUNTS = (0.0, 512.0, 1024.0, 1536.0, 2048.0, 2560.0, 3072.0, 3584.0, 4095.0)
_DEFAULT_NEWTONS = tuple(round(_DEFAULT_MAX_THRUST_N * (c / THRUST_MAX_COUNTS) ** 2, 4) for c in _DEFAULT_COUNTS)


@dataclass(frozen=True)
class ThrustCurve:
    """Collective thrust (N) against the 0..4095 thrust command, piecewise linear through the points.

    The default is [assumption] a motor whose thrust grows with the square of the command, 36 N at
    full command; replace it with the vehicle's measured curve (thrust stand or hover calibration).
    """

    counts: tuple[float, ...] = _DEFAULT_COUNTS
    newtons: tuple[float, ...] = _DEFAULT_NEWTONS

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        if len(self.counts) != len(self.newtons) or len(self.counts) < 2:
            raise ValueError("counts: counts and newtons need the same length, at least 2 points")
        if self.counts[0] != 0.0 or self.newtons[0] != 0.0:
            raise ValueError("counts: the curve must start at (0 counts, 0 N)")
        if not all(b > a for a, b in zip(self.counts, self.counts[1:])) or self.counts[-1] > THRUST_MAX_COUNTS:
            raise ValueError(f"counts: must increase strictly and stay within 0..{THRUST_MAX_COUNTS}")
        if not all(b > a for a, b in zip(self.newtons, self.newtons[1:])):
            raise ValueError("newtons: must increase strictly (the curve is inverted for commands)")

    @property
    def max_thrust_n(self) -> float:
        return self.newtons[-1]

    def newtons_at(self, counts: float) -> float:
        """Thrust produced by a thrust command (saturating at the ends of the curve)."""
        return _interp(counts, self.counts, self.newtons)

    def counts_for(self, thrust_n: float) -> int:
        """The thrust command that produces `thrust_n` (rounded, within the curve's range)."""
        return to_count(_interp(thrust_n, self.newtons, self.counts), 0, int(self.counts[-1]))


def _interp(x: float, xs: tuple[float, ...], ys: tuple[float, ...]) -> float:
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect.bisect_right(xs, x)
    x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
    return y0 + (y1 - y0) * (x - x0) / (x1 - x0)


# -- stick commands ---------------------------------------------------------------------------------
def angle_to_stick(angle_rad: float) -> int:
    """An attitude angle (rad) as a stick count, 0.025 deg per count, saturated at +-2047."""
    return to_count(math.degrees(angle_rad) / ANGLE_DEG_PER_COUNT, -STICK_MAX, STICK_MAX)


def stick_to_angle(counts: int) -> float:
    return math.radians(counts * ANGLE_DEG_PER_COUNT)


def yaw_rate_to_stick(rate_rad_s: float) -> int:
    """A yaw rate (rad/s) as a stick count, 0.12 deg/s per count, clamped to +-1700 (never a motor gesture)."""
    return to_count(math.degrees(rate_rad_s) / YAW_RATE_DEG_S_PER_COUNT, -YAW_COMMAND_MAX, YAW_COMMAND_MAX)


def stick_to_yaw_rate(counts: int) -> float:
    return math.radians(counts * YAW_RATE_DEG_S_PER_COUNT)


def ll_command_counts(roll_rad: float, pitch_rad: float, yaw_rate_rad_s: float, thrust_n: float,
                      curve: ThrustCurve) -> tuple[int, int, int, int]:
    """CTRL_INPUT (pitch, roll, yaw, thrust) counts for an attitude command in H."""
    return (angle_to_stick(-pitch_rad), angle_to_stick(-roll_rad), yaw_rate_to_stick(yaw_rate_rad_s),
            curve.counts_for(thrust_n))


def ll_command_si(pitch: int, roll: int, yaw: int, thrust: int, curve: ThrustCurve
                  ) -> tuple[float, float, float, float]:
    """(roll_rad, pitch_rad, yaw_rate_rad_s, thrust_n) in H from LL stick counts."""
    return (-stick_to_angle(roll), -stick_to_angle(pitch), stick_to_yaw_rate(yaw), curve.newtons_at(thrust))


def hl_command_counts(roll_rad: float, pitch_rad: float, yaw_rate_rad_s: float, thrust_n: float,
                      curve: ThrustCurve) -> tuple[int, int, int, int]:
    """HLI_CMD_LL (x, y, yaw, z) in ENU: x pitch (nose down positive), y roll, yaw rate about z up."""
    return (angle_to_stick(-pitch_rad), angle_to_stick(roll_rad), yaw_rate_to_stick(-yaw_rate_rad_s),
            curve.counts_for(thrust_n))


def hl_to_ll_command(x: int, y: int, yaw: int, z: int) -> tuple[int, int, int, int]:
    """The ETH HL firmware's ``writeCommand(x, -y, -yaw, z)``: ENU host command to LL (pitch, roll, yaw, thrust)."""
    return x, -y, -yaw, min(z, THRUST_MAX_COUNTS)


# -- LL telemetry (IMU_CALCDATA) --------------------------------------------------------------------
def ll_angles_counts(roll_rad: float, pitch_rad: float, yaw_rad: float, axes: LlAxes) -> tuple[int, int, int]:
    """(angle_nick, angle_roll, angle_yaw) in 1/1000 deg; nick/roll within +-90 deg, yaw 0..360 deg."""
    nick = to_count(axes.pitch * math.degrees(pitch_rad) * LL_ANGLE_COUNTS_PER_DEG, -90000, 90000)
    roll = to_count(axes.roll * math.degrees(roll_rad) * LL_ANGLE_COUNTS_PER_DEG, -90000, 90000)
    yaw = to_count(math.degrees(yaw_rad % (2.0 * math.pi)) * LL_ANGLE_COUNTS_PER_DEG, 0, 360000) % 360000
    return nick, roll, yaw


def ll_angles_si(nick: int, roll: int, yaw: int, axes: LlAxes) -> tuple[float, float, float]:
    """(roll_rad, pitch_rad, yaw_rad) in H, yaw wrapped to [-pi, pi)."""
    k = math.radians(1.0 / LL_ANGLE_COUNTS_PER_DEG)
    return axes.roll * roll * k, axes.pitch * nick * k, wrap_angle(yaw * k)


def ll_rates_counts(p: float, q: float, r: float, axes: LlAxes) -> tuple[int, int, int]:
    """(angvel_nick, angvel_roll, angvel_yaw) in 1/64.8 deg/s, as 16-bit readings."""
    k = math.degrees(1.0) * LL_ANGVEL_COUNTS_PER_DEG_S
    return to_count(axes.pitch * q * k, *INT16), to_count(axes.roll * p * k, *INT16), to_count(r * k, *INT16)


def ll_rates_si(angvel_nick: int, angvel_roll: int, angvel_yaw: int, axes: LlAxes) -> tuple[float, float, float]:
    """Body rates (p, q, r) in rad/s."""
    k = math.radians(1.0 / LL_ANGVEL_COUNTS_PER_DEG_S)
    return axes.roll * angvel_roll * k, axes.pitch * angvel_nick * k, angvel_yaw * k


def ll_vector_counts(v_H: tuple[float, float, float], counts_per_unit: float, lo: int, hi: int, axes: LlAxes
                     ) -> tuple[int, int, int]:
    """A vector in H in the LL's sensor axes (x signed by the generation, +y, +z), scaled and saturated."""
    k = counts_per_unit
    return (to_count(axes.acc_x * v_H[0] * k, lo, hi), to_count(v_H[1] * k, lo, hi),
            to_count(v_H[2] * k, lo, hi))


def ll_acc_counts(fx: float, fy: float, fz: float, axes: LlAxes) -> tuple[int, int, int]:
    """(acc_x_calib, acc_y_calib, acc_z_calib) in 1/10000 g, saturated to int16."""
    return ll_vector_counts((fx, fy, fz), LL_ACC_COUNTS_PER_G / G_M_S2, *INT16, axes)


def ll_acc_si(acc_x: int, acc_y: int, acc_z: int, axes: LlAxes) -> tuple[float, float, float]:
    """Specific force in H, m/s^2."""
    k = G_M_S2 / LL_ACC_COUNTS_PER_G
    return axes.acc_x * acc_x * k, acc_y * k, acc_z * k


def mm_to_m(counts: int) -> float:
    """A height field in mm (IMU_CALCDATA.height_reference, HLI_IMU.height) in metres."""
    return counts / 1000.0


# -- HL telemetry (HLI_IMU) -------------------------------------------------------------------------
def hl_imu_counts(accel_H: tuple[float, float, float], gyro_H: tuple[float, float, float],
                  roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[int, ...]:
    """(acc_x, acc_y, acc_z, ang_vel_roll, ang_vel_pitch, ang_vel_yaw, ang_roll, ang_pitch, ang_yaw) in ENU."""
    fx, fy, fz = accel_H
    p, q, r = gyro_H
    ka = 1.0 / HL_ACC_M_S2_PER_COUNT
    kw = math.degrees(1.0) / HL_ANGVEL_DEG_S_PER_COUNT
    kang = math.degrees(1.0) / HL_ANGLE_DEG_PER_COUNT
    yaw_enu = (-yaw_rad) % (2.0 * math.pi)
    return (to_count(fx * ka, *INT16), to_count(-fy * ka, *INT16), to_count(-fz * ka, *INT16),
            to_count(p * kw, *INT16), to_count(-q * kw, *INT16), to_count(-r * kw, *INT16),
            to_count(roll_rad * kang, *INT16), to_count(-pitch_rad * kang, *INT16),
            to_count(yaw_enu * kang, 0, 36000) % 36000)


def hl_imu_si(acc: tuple[int, int, int], angvel: tuple[int, int, int], roll: int, pitch: int, yaw: int
              ) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
    """(specific force in H, body rates in H, (roll, pitch, yaw) in H) from HLI_IMU counts."""
    ka = HL_ACC_M_S2_PER_COUNT
    kw = math.radians(HL_ANGVEL_DEG_S_PER_COUNT)
    kang = math.radians(HL_ANGLE_DEG_PER_COUNT)
    return ((acc[0] * ka, -acc[1] * ka, -acc[2] * ka),
            (angvel[0] * kw, -angvel[1] * kw, -angvel[2] * kw),
            (roll * kang, -pitch * kang, wrap_angle(-yaw * kang)))
