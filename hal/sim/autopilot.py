"""The simulated vehicle's onboard autopilot: what flies it when the offboard commands stop.

A real board (PX4 offboard loss, the AscTec LL timeout) replaces a stale command with level attitude
holding its height, lands by itself after a longer silence and disarms once down (AutopilotParams).
"""

from __future__ import annotations

from hal.simparams import AutopilotParams
from hal.types import AttitudeCommand


class SimAutopilot:
    """The command in force each physics step and the autopilot's own disarm; events go to the truth log."""

    def __init__(self, params: AutopilotParams, events: list) -> None:
        self.params = params
        self.events = events
        self.offboard_lost = False
        self._ground_since: float | None = None
        self._landing_since: float | None = None

    def command(self, t: float, cmd: AttitudeCommand, cmd_time_s: float, on_ground: bool, v_down_m_s: float,
                hover_thrust_n: float) -> tuple[AttitudeCommand, bool]:
        """(command, disarm now): the offboard command while it is fresh, else level attitude on a
        barometric climb-rate loop (hold, then descend), and a disarm after `auto_disarm_s` on the ground."""
        ap = self.params
        silent_s = t - cmd_time_s
        if silent_s <= ap.command_timeout_s:
            self.offboard_lost = False
            return cmd, False
        if not self.offboard_lost:
            self.offboard_lost = True
            self.events.append((t, "autopilot: offboard commands stale, level attitude holding height"))
        landing = silent_s > ap.offboard_loss_s
        if landing and self._landing_since is None:
            self._landing_since = t
            self.events.append((t, f"autopilot: no offboard command for {ap.offboard_loss_s:.1f} s, "
                                   f"descending at {ap.loss_descent_m_s:.1f} m/s"))
        if not landing:
            self._landing_since = None
        disarm = False
        if on_ground:
            if self._ground_since is None:
                self._ground_since = t
            if landing and t - self._ground_since > ap.auto_disarm_s:
                disarm = True
                self.events.append((t, "autopilot: landed without offboard commands, disarmed"))
        else:
            self._ground_since = None
        v_down_wanted = ap.loss_descent_m_s if landing else 0.0
        ratio = min(1.1, max(0.7, 1.0 + 0.5 * (v_down_m_s - v_down_wanted)))
        return AttitudeCommand(0.0, 0.0, 0.0, ratio * hover_thrust_n if not on_ground else 0.5 * hover_thrust_n), disarm
