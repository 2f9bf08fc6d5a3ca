"""Which timed faults are in force: the schedule the simulator's sensor and link models ask.

The faults themselves are mission parameters (`hal.simparams.FaultSpec`).
"""

from __future__ import annotations

from hal.simparams import TIMED_KINDS, FaultSpec

class FaultSchedule:
    """Answers "which timed faults are active now" for the simulator's sensor and link models."""

    def __init__(self, faults: tuple[FaultSpec, ...] = ()) -> None:
        self.faults = [f for f in faults if f.kind in TIMED_KINDS]

    def add(self, fault: FaultSpec) -> None:
        self.faults.append(fault)

    def any_active(self, kind: str, t_s: float) -> bool:
        return any(f.kind == kind and f.active(t_s) for f in self.faults)

    def active(self, kind: str, t_s: float) -> list[FaultSpec]:
        return [f for f in self.faults if f.kind == kind and f.active(t_s)]

    def imu_bias(self, t_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Sum of the accelerometer and gyro bias steps in force at t."""
        ax = ay = az = gx = gy = gz = 0.0
        for f in self.active("imu_bias_step", t_s):
            ax += f.accel_bias_m_s2[0]; ay += f.accel_bias_m_s2[1]; az += f.accel_bias_m_s2[2]
            gx += f.gyro_bias_rad_s[0]; gy += f.gyro_bias_rad_s[1]; gz += f.gyro_bias_rad_s[2]
        return (ax, ay, az), (gx, gy, gz)
