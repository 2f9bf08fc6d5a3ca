"""The vehicle's physical description, shared by the simulator (as truth) and the controller (as model)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.ranges import above, check_ranges, closed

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
        """Raise ValueError naming the first field out of its stated range or not physical."""
        check_ranges(self, VEHICLE_RANGES)
        if not self.max_thrust_n > self.hover_thrust_n:
            raise ValueError(f"max_thrust_n: {self.max_thrust_n!r} is not physical: must exceed m g = "
                             f"{self.hover_thrust_n:g} N")


VEHICLE_RANGES = {
    "mass_kg": closed(0.05, 20.0),
    "attitude_omega_rad_s": closed(2.0, 100.0),
    "attitude_damping": closed(0.3, 3.0),
    "loop_delay_s": closed(0.0, 0.1),
    "max_tilt_rad": closed(0.1, 1.2),
    "max_yaw_rate_rad_s": closed(0.1, 20.0),
    "max_thrust_n": above(0.0, 2000.0),
    "g_m_s2": closed(9.0, 10.5),
}
"""Micro aerial vehicles the LQG/LTR design handles (a longer loop delay makes its yaw law limit-cycle at
20 Hz); a hover on the Earth (g of 9 to 10.5 m/s^2)."""
