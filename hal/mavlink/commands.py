"""The exchanges of the MAVLink backend that wait for the autopilot's answer: COMMAND_LONG with retries,
the disarm (plain through the landed check, forced only for the emergency cut), and the vehicle
parameters it reads or sets (GUID_OPTIONS, ATC_ANGLE_BOOST, MPC_THR_HOVER / MOT_THST_HOVER).

Commands wait `ack_timeout_s` for their COMMAND_ACK and are resent up to `command_retries` times with
the confirmation field counting up; IN_PROGRESS extends the wait, TEMPORARILY_REJECTED waits one
timeout before the next try. A mode or arming change must then show in the HEARTBEAT. The sources of
the autopilot rules are cited in hal.mavlink.autopilot.
"""

from __future__ import annotations

import logging
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hal.backend import HalError
from hal.mavlink import autopilot as ap
from hal.types import AttitudeCommand

log = logging.getLogger("hal.mavlink")

RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED"}
DISARM_RETRY_S = 0.25  # between plain disarms while the land detector still says flying


class AutopilotCommands:
    """Mixin of the MAVLink backend: COMMAND_LONG exchanges and the two disarms.

    The host class (a LinkBackend) provides `params`, `rules`, `stats`, `telemetry`, `mav`, `_lock`,
    `_clock`, `_closed`, `_command`, `_check_open`, `_wait_until`, `link_health` and the arming
    sequence's `_begin_sequence` / `_end_sequence`.
    """

    def _send_command_long(self, command: int, params: tuple[float, ...], confirmation: int) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.params.target_system, self.params.target_component, command,
                                   confirmation, *p)

    def command(self, command: int, params: tuple[float, ...] = ()) -> int | None:
        """COMMAND_LONG with retries: the final MAV_RESULT, or None when no COMMAND_ACK came."""
        result = None
        attempt = 0
        while attempt <= self.params.command_retries:
            with self._lock:
                self._check_open()
                self.telemetry.acks.pop(command, None)
                self._send_command_long(command, params, attempt)
            deadline = self._clock.now() + self.params.ack_timeout_s
            while True:
                got = self._wait_until(lambda: command in self.telemetry.acks, deadline - self._clock.now())
                if not got:
                    break
                with self._lock:
                    result, _ = self.telemetry.acks.pop(command)
                if result != mavlink.MAV_RESULT_IN_PROGRESS:
                    break
                deadline = self._clock.now() + self.params.ack_timeout_s
            if result is not None and result not in (mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                                     mavlink.MAV_RESULT_IN_PROGRESS):
                return result
            attempt += 1
            if attempt <= self.params.command_retries:
                self.stats.command_resends += 1
                if result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                    self._wait_until(lambda: False, self.params.ack_timeout_s)
        return result

    def _change(self, command: int, params: tuple[float, ...], done: Callable[[], bool], what: str) -> None:
        """A command that must be ACCEPTED and then show in the HEARTBEAT; HalError otherwise."""
        result = self.command(command, params)
        if result is None:
            raise HalError(f"{what}: no COMMAND_ACK from the autopilot after {self.params.command_retries + 1} tries")
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise HalError(f"{what}: the autopilot answered {RESULT_NAMES.get(result, result)}")
        if not self._wait_until(done, self.params.state_timeout_s):
            raise HalError(f"{what}: accepted, but the HEARTBEAT did not show it within "
                           f"{self.params.state_timeout_s:.1f} s")

    def disarm(self) -> None:
        """Through the autopilot's landed check, the thrust at idle meanwhile: refused (and logged) while the
        autopilot believes the vehicle flies."""
        with self._lock:
            if self._closed:
                return
            self._command = AttitudeCommand.idle()
            if self.telemetry.armed is False:
                return
            if not self.link_health(self._clock.now()).connected:
                log.warning("t=%.2f MAVLink disarm with the link down: sent blind (the landed check applies)",
                            self._clock.now())
                self._send_command_long(ap.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0), 0)
                return
            self._begin_sequence()
        try:
            if self._disarm_through_landed_check():
                log.info("t=%.2f MAVLink %s disarmed", self._clock.now(), self.rules.name)
        finally:
            with self._lock:
                self._end_sequence()

    def _emergency_cut(self) -> None:
        """The forced disarm (21196): the autopilot cuts the motors without its landed check."""
        with self._lock:
            if self._closed or self.telemetry.armed is False:
                return
            self._begin_sequence()
        try:
            self._forced_disarm()
        except HalError as exc:
            log.error("t=%.2f MAVLink %s", self._clock.now(), exc)
        finally:
            with self._lock:
                self._end_sequence()

    def _disarm_through_landed_check(self) -> bool:
        """COMPONENT_ARM_DISARM(0) with param2 0: the autopilot disarms once its land detector says landed
        (which may lag the touchdown), so a refusal is retried for `disarm_timeout_s`. True once disarmed."""
        deadline = self._clock.now() + self.params.disarm_timeout_s
        while True:
            result = self.command(ap.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0))
            if result == mavlink.MAV_RESULT_ACCEPTED:
                if self._wait_until(lambda: self.telemetry.armed is False, self.params.state_timeout_s):
                    return True
            if self._clock.now() >= deadline:
                log.error("t=%.2f MAVLink %s refused to disarm for %.1f s (%s): its landed check says the vehicle "
                          "flies; only the emergency cut forces it", self._clock.now(), self.rules.name,
                          self.params.disarm_timeout_s, "no answer" if result is None else
                          RESULT_NAMES.get(result, result))
                return False
            self._wait_until(lambda: False, DISARM_RETRY_S)

    def _forced_disarm(self) -> None:
        """COMPONENT_ARM_DISARM(0, 21196): past the landed check, in flight too; sent blind without a link."""
        forced = (0.0, float(ap.FORCE_ARM_DISARM))
        with self._lock:
            if not self.link_health(self._clock.now()).connected:
                log.error("t=%.2f MAVLink forced disarm (21196) sent blind: the link is down", self._clock.now())
                self._send_command_long(ap.MAV_CMD_COMPONENT_ARM_DISARM, forced, 0)
                return
        self._change(ap.MAV_CMD_COMPONENT_ARM_DISARM, forced, lambda: self.telemetry.armed is False,
                     "forced disarm (21196)")
        log.error("t=%.2f MAVLink %s motors cut by a forced disarm (21196)", self._clock.now(), self.rules.name)


class AutopilotParameters:
    """Mixin of the MAVLink backend: the vehicle parameters it reads at connect and checks before arming.

    The host class provides what `AutopilotCommands` needs, plus `vehicle`, `hover` (the hover thrust
    estimate, hal.mavlink.hover) and `autopilot_boosts`.
    """

    def _read_param(self, name: str) -> float | None:
        """PARAM_REQUEST_READ with retries: the value, or None when no PARAM_VALUE came."""
        for _ in range(self.params.command_retries + 1):
            with self._lock:
                self.telemetry.params_seen.pop(name, None)
                self.mav.param_request_read_send(self.params.target_system, self.params.target_component,
                                                 name.encode(), -1)
            if self._wait_until(lambda: name in self.telemetry.params_seen, self.params.ack_timeout_s):
                return self.telemetry.params_seen[name]
            self.stats.command_resends += 1
        return None

    def _set_param(self, name: str, value: float, param_type: int) -> float | None:
        """PARAM_SET with retries: the value the vehicle's PARAM_VALUE then reports, or None without one."""
        for _ in range(self.params.command_retries + 1):
            with self._lock:
                self.telemetry.params_seen.pop(name, None)
                self.mav.param_set_send(self.params.target_system, self.params.target_component, name.encode(),
                                        float(value), param_type)
            if self._wait_until(lambda: name in self.telemetry.params_seen, self.params.ack_timeout_s):
                return self.telemetry.params_seen[name]
            self.stats.command_resends += 1
        return None

    def _ensure_thrust_option(self) -> None:
        """ArduPilot: SET_ATTITUDE_TARGET.thrust is a climb rate unless GUID_OPTIONS bit 3 is set."""
        name, bit = self.rules.thrust_option
        value = self._read_param(name)
        if value is None:
            raise HalError(f"cannot arm: no PARAM_VALUE for {name}")
        if int(value) & bit:
            return
        if not self.params.set_thrust_option:
            raise HalError(f"cannot arm: {name}={int(value)} makes SET_ATTITUDE_TARGET.thrust a climb rate; "
                           f"set bit {bit} (thrust as thrust) or enable set_thrust_option")
        taken = self._set_param(name, float(int(value) | bit), ap.MAV_PARAM_TYPE_INT32)
        if taken is None or not int(taken) & bit:
            raise HalError(f"cannot arm: {name} did not take bit {bit}")
        log.info("t=%.2f MAVLink set %s=%d (thrust as thrust)", self._clock.now(), name, int(taken))

    def _ensure_angle_boost(self) -> None:
        """ArduPilot: know whether ATC_ANGLE_BOOST divides the thrust by cos(tilt) again (then send it
        without our compensation), or set it to 0 and verify ('disable'); refuse to arm otherwise."""
        name = self.rules.angle_boost_param
        if name is None:  # PX4: no boost in offboard attitude control (hal.mavlink.autopilot)
            self.autopilot_boosts = False
            return
        value = self._read_param(name)
        if value is None:
            raise HalError(f"cannot arm: no PARAM_VALUE for {name}: whether the autopilot divides the thrust by "
                           f"cos(tilt) a second time is unknown")
        if self.params.angle_boost == "disable" and int(value) != 0:
            value = self._set_param(name, 0.0, ap.MAV_PARAM_TYPE_INT8)
            if value is None or int(value) != 0:
                raise HalError(f"cannot arm: {name} did not take 0 (angle_boost: disable)")
            log.info("t=%.2f MAVLink set %s=0: the thrust is tilt-compensated by the executive only",
                     self._clock.now(), name)
        self.autopilot_boosts = bool(int(value))
        log.info("t=%.2f MAVLink %s=%d: thrust sent %s", self._clock.now(), name, int(value),
                 "without our tilt compensation (the autopilot boosts)" if self.autopilot_boosts
                 else "as commanded")

    def _hover_prior(self) -> tuple[float, str]:
        """The normalised hover thrust to start from and where it came from: the mission's value, else the
        vehicle's parameter, else m g / max_thrust_n."""
        name, v = self.rules.hover_param, self.vehicle
        fallback = v.hover_thrust_n / v.max_thrust_n
        value = self._read_param(name)
        if value is not None and not 0.0 < value < 1.0:
            log.warning("MAVLink %s=%g is not a normalised thrust: ignored", name, value)
            value = None
        if self.params.hover_thrust_ratio is not None:
            if value is not None and abs(value - self.params.hover_thrust_ratio) > 0.1 * value:
                log.warning("MAVLink hover_thrust_ratio %.3f differs from the vehicle's %s=%.3f",
                            self.params.hover_thrust_ratio, name, value)
            return self.params.hover_thrust_ratio, "the mission's hover_thrust_ratio"
        if value is None:
            log.warning("MAVLink no %s from the autopilot: hover thrust m g / max_thrust_n = %.3f", name, fallback)
            return fallback, "m g / max_thrust_n"
        return value, f"the vehicle's {name}"
