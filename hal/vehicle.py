"""The vehicle's physical description, shared by the simulator (as truth) and the controller (as model)."""

from __future__ import annotations

import math
from dataclasses import dataclass

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class VehicleParams:
    """Mass, onboard attitude-loop model and loop delay (paper Section 5 defaults, AscTec Pelican)."""

    mass_kg: float = 1.2
    attitude_omega_rad_s: float = 15.92  # natural frequency of roll/pitch loop, Eq. (3)
    attitude_damping: float = 1.22  # damping of roll/pitch loop, Eq. (3)
    loop_delay_s: float = 0.0806  # pose-to-command delay, mostly SLAM
    max_tilt_rad: float = math.radians(45.0)  # the Pelican LL accepts up to 51.2 deg
    max_yaw_rate_rad_s: float = math.radians(200.0)
    max_thrust_n: float = 30.0
    g_m_s2: float = GRAVITY_M_S2

    @property
    def hover_thrust_n(self) -> float:
        """Thrust that balances gravity: m g."""
        return self.mass_kg * self.g_m_s2

    def validate(self) -> None:
        """Raise ValueError naming the first non-physical field."""
        checks = {
            "mass_kg": self.mass_kg > 0,
            "attitude_omega_rad_s": self.attitude_omega_rad_s > 0,
            "attitude_damping": self.attitude_damping > 0,
            "loop_delay_s": self.loop_delay_s >= 0,
            "max_tilt_rad": 0 < self.max_tilt_rad < math.pi / 2,
            "max_yaw_rate_rad_s": self.max_yaw_rate_rad_s > 0,
            "max_thrust_n": self.max_thrust_n > self.hover_thrust_n,
            "g_m_s2": self.g_m_s2 > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"{name}: {getattr(self, name)!r} is not physical")
