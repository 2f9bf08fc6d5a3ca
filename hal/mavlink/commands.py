"""The command and parameter exchanges of the MAVLink backend: COMMAND_LONG with retries, PARAM_READ / PARAM_SET.

Commands wait `ack_timeout_s` for their COMMAND_ACK and are resent up to `command_retries` times with
the confirmation field counting up; IN_PROGRESS extends the wait, TEMPORARILY_REJECTED waits one
timeout before the next try. A mode or arming change must then show in the HEARTBEAT.
"""

from __future__ import annotations

import logging
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hal.backend import HalError

log = logging.getLogger("hal.mavlink")

RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED"}


class AutopilotCommands:
    """Mixin of the MAVLink backend: the exchanges that wait for the autopilot's answer.

    The host class (a LinkBackend) provides `params`, `rules`, `stats`, `telemetry`, `mav`, `_lock`,
    `_clock`, `_check_open` and `_wait_until`.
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
        for _ in range(self.params.command_retries + 1):
            with self._lock:
                self.telemetry.params_seen.pop(name, None)
                self.mav.param_set_send(self.params.target_system, self.params.target_component, name.encode(),
                                        float(int(value) | bit), mavlink.MAV_PARAM_TYPE_INT32)
            if self._wait_until(lambda: name in self.telemetry.params_seen, self.params.ack_timeout_s) \
                    and int(self.telemetry.params_seen[name]) & bit:
                log.info("t=%.2f MAVLink set %s=%d (thrust as thrust)", self._clock.now(), name,
                         int(self.telemetry.params_seen[name]))
                return
            self.stats.command_resends += 1
        raise HalError(f"cannot arm: {name} did not take bit {bit}")

    def _read_param(self, name: str) -> float | None:
        for _ in range(self.params.command_retries + 1):
            with self._lock:
                self.telemetry.params_seen.pop(name, None)
                self.mav.param_request_read_send(self.params.target_system, self.params.target_component,
                                                 name.encode(), -1)
            if self._wait_until(lambda: name in self.telemetry.params_seen, self.params.ack_timeout_s):
                return self.telemetry.params_seen[name]
            self.stats.command_resends += 1
        return None
