"""What the autopilot tells the MAVLink backend: its messages decoded into SI state and counted.

HEARTBEAT gives the armed flag and the mode, ATTITUDE the attitude estimate, HIGHRES_IMU (PX4) or
SCALED_IMU (ArduPilot) the IMU samples, HIGHRES_IMU.pressure_alt (PX4, when its baro bits are set)
or SCALED_PRESSURE (ArduPilot) the pressure altitude, SYS_STATUS / BATTERY_STATUS the battery,
COMMAND_ACK and PARAM_VALUE the answers the backend waits for, STATUSTEXT a log line. Vehicle
timestamps become host times (one-way time sync); samples are strictly increasing and never older
than the previous read. An ATTITUDE or HIGHRES_IMU carrying a NaN or infinite value is dropped here
and counted in `bad_values` (part of rx_errors): nothing downstream ever sees it (the integer fields
of SCALED_IMU, SCALED_PRESSURE's hPa aside, SYS_STATUS and BATTERY_STATUS cannot be non-finite).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable, Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hal.linkbackend import LinkStats
from hal.mavlink import autopilot as ap
from hal.mavlink.autopilot import AutopilotRules
from hal.mavlink.convert import (UINT16_UNKNOWN, VehicleTime, battery_status_volts, milli_g_to_m_s2,
                                 mrad_s_to_rad_s, pressure_altitude_m)
from hal.mavlink.params import MavlinkParams
from hal.types import AttitudeEstimate, BaroSample, ImuSample

log = logging.getLogger("hal.mavlink")

HIGHRES_IMU_ACCEL_GYRO = 0b111111  # fields_updated bits of xacc..zgyro
SEVERITY_LEVELS = {0: logging.CRITICAL, 1: logging.CRITICAL, 2: logging.CRITICAL, 3: logging.ERROR,
                   4: logging.WARNING, 5: logging.INFO, 6: logging.INFO, 7: logging.DEBUG}


@dataclass
class MavlinkLinkStats(LinkStats):
    """Counters of the link since it was opened."""

    messages: int = 0  # valid messages from the autopilot
    unknown: int = 0  # well-formed frames of a message id the dialect does not define
    other_sources: int = 0  # valid messages from other systems/components (ignored)
    lost: int = 0  # gaps in the autopilot's sequence numbers
    command_resends: int = 0
    imu_rejected: int = 0  # IMU messages without accelerometer/gyro fields
    bad_values: int = 0  # ATTITUDE / HIGHRES_IMU messages with a NaN or infinite value (dropped)
    setpoints_sent: int = 0

    @property
    def rx_errors(self) -> int:
        return super().rx_errors + self.unknown + self.bad_values

    def count_bad(self, reason: str) -> None:
        if "CRC" in reason:
            self.crc_errors += 1
        elif "prefix" in reason:
            self.framing_errors += 1
        else:
            self.malformed += 1


class Telemetry:
    """The autopilot's state as its messages report it, and the samples not read yet."""

    def __init__(self, params: MavlinkParams, rules: AutopilotRules, stats: MavlinkLinkStats) -> None:
        self.params = params
        self.rules = rules
        self.stats = stats
        self.armed: bool | None = None
        self.custom_mode: int | None = None
        self.battery_v: float | None = None
        self.params_seen: dict[str, float] = {}
        self.acks: dict[int, tuple[int, float]] = {}  # command -> (MAV_RESULT, when)
        self.last_rx_s: float | None = None
        self.last_heartbeat_s: float | None = None
        self.imu: list[ImuSample] = []
        self.baro: list[BaroSample] = []
        self.attitude: AttitudeEstimate | None = None
        self.yaw_reported: float | None = None
        self.last_read_t = -math.inf
        self.on_imu: Callable[[ImuSample], None] | None = None  # every IMU sample as it arrives (hover estimate)
        self._imu_time, self._att_time, self._baro_time = VehicleTime(), VehicleTime(), VehicleTime()
        self._last_imu_t = self._last_baro_t = -math.inf
        self._pressure_ref_pa: float | None = None  # SCALED_PRESSURE: the first reading is the altitude's zero
        self._last_seq: int | None = None

    def take(self, t_s: float) -> tuple[tuple[ImuSample, ...], AttitudeEstimate | None]:
        """The samples since the previous read (at t); later ones are stamped after t."""
        imu, self.imu = tuple(self.imu), []
        attitude, self.attitude = self.attitude, None
        self.last_read_t = t_s
        return imu, attitude

    def take_baro(self) -> tuple[BaroSample, ...]:
        """The pressure altitudes since the previous read."""
        baro, self.baro = tuple(self.baro), []
        return baro

    def handle(self, msg: mavlink.MAVLink_message, t_s: float) -> None:
        """One received message (or BAD_DATA / UNKNOWN_n from the robust parser) at host time t."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.stats.count_bad(str(getattr(msg, "reason", "")))
            return
        if kind.startswith("UNKNOWN"):
            self.stats.unknown += 1
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.params.target_system, self.params.target_component):
            self.stats.other_sources += 1
            return
        self.stats.messages += 1
        self._count_sequence(msg.get_seq())
        self.last_rx_s = t_s
        if kind == "HEARTBEAT":
            self._heartbeat(msg, t_s)
        elif kind == "ATTITUDE":
            if not self._finite(msg.roll, msg.pitch, msg.yaw):
                return
            t = self._att_time.host_time(msg.time_boot_ms * 1e-3, t_s)
            self.attitude = AttitudeEstimate(max(t, self.last_read_t + 1e-6), msg.roll, msg.pitch, msg.yaw)
            self.yaw_reported = msg.yaw
        elif kind == "HIGHRES_IMU":
            if msg.fields_updated & HIGHRES_IMU_ACCEL_GYRO != HIGHRES_IMU_ACCEL_GYRO:
                self.stats.imu_rejected += 1
                return
            accel, gyro = (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro)
            if self._finite(*accel, *gyro):
                self._imu_sample(msg.time_usec * 1e-6, t_s, accel, gyro)
            if (msg.fields_updated & ap.HIGHRES_IMU_BARO_FIELDS == ap.HIGHRES_IMU_BARO_FIELDS
                    and self._finite(msg.pressure_alt)):
                self._baro_sample(msg.time_usec * 1e-6, t_s, float(msg.pressure_alt))
        elif kind == "SCALED_PRESSURE":
            if self._finite(msg.press_abs) and msg.press_abs > 0.0:
                pressure_pa = float(msg.press_abs) * 100.0  # hPa on the wire
                self._pressure_ref_pa = self._pressure_ref_pa or pressure_pa
                self._baro_sample(msg.time_boot_ms * 1e-3, t_s, pressure_altitude_m(pressure_pa, self._pressure_ref_pa))
        elif kind == "SCALED_IMU":
            self._imu_sample(msg.time_boot_ms * 1e-3, t_s,
                             tuple(milli_g_to_m_s2(v) for v in (msg.xacc, msg.yacc, msg.zacc)),
                             tuple(mrad_s_to_rad_s(v) for v in (msg.xgyro, msg.ygyro, msg.zgyro)))
        elif kind == "SYS_STATUS":
            if msg.voltage_battery != UINT16_UNKNOWN:
                self.battery_v = msg.voltage_battery / 1000.0
        elif kind == "BATTERY_STATUS":
            volts = battery_status_volts(msg.voltages, getattr(msg, "voltages_ext", ()))
            if volts is not None:
                self.battery_v = volts
        elif kind == "COMMAND_ACK":
            if getattr(msg, "target_system", 0) in (0, self.params.system_id):
                self.stats.acks += 1
                self.acks[msg.command] = (msg.result, t_s)
        elif kind == "PARAM_VALUE":
            name = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
            self.params_seen[name.rstrip("\x00")] = float(msg.param_value)
        elif kind == "STATUSTEXT":
            text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else str(msg.text)
            log.log(SEVERITY_LEVELS.get(msg.severity, logging.INFO), "t=%.2f autopilot says: %s", t_s,
                    text.rstrip("\x00"))

    def _finite(self, *values: float) -> bool:
        """True when every value is finite; else the message counts in `bad_values`."""
        if all(math.isfinite(v) for v in values):
            return True
        self.stats.bad_values += 1
        return False

    def _heartbeat(self, msg: mavlink.MAVLink_heartbeat_message, t_s: float) -> None:
        armed = bool(msg.base_mode & ap.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.custom_mode is not None and msg.custom_mode != self.custom_mode:
            log.info("t=%.2f MAVLink %s mode %s -> %s", t_s, self.rules.name, self.rules.mode_name(self.custom_mode),
                     self.rules.mode_name(msg.custom_mode))
        if self.armed is not None and armed != self.armed:
            log.info("t=%.2f MAVLink %s reports %s", t_s, self.rules.name, "armed" if armed else "disarmed")
        self.armed, self.custom_mode = armed, msg.custom_mode
        self.last_heartbeat_s = t_s

    def _imu_sample(self, stamp_s: float, t_rx_s: float, accel: Sequence[float], gyro: Sequence[float]) -> None:
        """Stamped on the host clock; strictly increasing and after the previous read()."""
        t = self._imu_time.host_time(stamp_s, t_rx_s)
        t = max(t, self._last_imu_t + 1e-6, self.last_read_t + 1e-6)
        self._last_imu_t = t
        sample = ImuSample(t, tuple(float(v) for v in accel), tuple(float(v) for v in gyro))
        self.imu.append(sample)
        if self.on_imu is not None:
            self.on_imu(sample)

    def _baro_sample(self, stamp_s: float, t_rx_s: float, altitude_m: float) -> None:
        """A pressure altitude (m up) on the host clock, strictly increasing and after the previous read()."""
        t = max(self._baro_time.host_time(stamp_s, t_rx_s), self._last_baro_t + 1e-6, self.last_read_t + 1e-6)
        self._last_baro_t = t
        self.baro.append(BaroSample(t, altitude_m))

    def _count_sequence(self, seq: int) -> None:
        if self._last_seq is not None:
            self.stats.lost += (seq - self._last_seq - 1) % 256
        self._last_seq = seq

