"""The vehicle boundary: one small interface every backend (sim, AscTec, MAVLink) implements.

Only the minimum is abstract; optional capabilities have safe "not supported" defaults,
as ArduPilot's AP_HAL does, so callers ask instead of crashing.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from hal.types import AttitudeCommand, CameraCalibration, CommandLimits, SensorBatch


class HalError(RuntimeError):
    """A backend could not do what was asked (link down, device refused)."""


class NotSupported(HalError):
    """The backend lacks an optional capability."""


class Clock(ABC):
    """The executive's time source. Simulated backends step their world when it advances."""

    simulated: ClassVar[bool] = True  # time advances only when the executive sleeps (no real-time deadline)

    @abstractmethod
    def now(self) -> float:
        """Current time in seconds."""

    @abstractmethod
    def sleep_until(self, t_s: float) -> None:
        """Advance to t_s (simulated: integrate the world; real: wait)."""


class WallClock(Clock):
    """Monotonic wall time, for hardware backends."""

    simulated = False

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t_s: float) -> None:
        delay = t_s - self.now()
        if delay > 0:
            time.sleep(delay)


class VehicleBackend(ABC):
    """A vehicle behind the HAL: read sensors, write one attitude command, arm, close.

    Implementations register under the entry-point group ``executive.backends`` and
    are constructed with ``cls(params, vehicle, world, seed)``.
    """

    description: ClassVar[str] = ""
    Params: ClassVar[type | None] = None  # dataclass of backend-specific mission parameters

    @classmethod
    def adopt_params(cls, other: Any) -> Any | None:
        """This backend's parameters built from another backend's (the mission named that one and the
        command line chose this one), or None to use the defaults. Default: None."""
        return None

    @abstractmethod
    def clock(self) -> Clock:
        """The clock the executive must use with this backend."""

    @abstractmethod
    def read(self) -> SensorBatch:
        """All sensor data that arrived since the previous read, oldest first."""

    @abstractmethod
    def write(self, cmd: AttitudeCommand) -> None:
        """Send one attitude command; out-of-range values are clamped to `limits()`."""

    @abstractmethod
    def arm(self) -> None:
        """Start the motors (idle thrust until commanded). Raises HalError if refused."""

    @abstractmethod
    def disarm(self) -> None:
        """Stop the motors once the vehicle is down. Safe to call at any time, also when already disarmed;
        an autopilot with a landed check may refuse while it believes the vehicle flies (logged)."""

    @abstractmethod
    def limits(self) -> CommandLimits:
        """The command ranges the vehicle accepts."""

    @abstractmethod
    def close(self) -> None:
        """Release the link. Idempotent."""

    # Optional capabilities: safe defaults.
    def emergency_disarm(self) -> None:
        """Cut the motors now, in flight too, past any landed check: the emergency path only (a tumbling
        vehicle). Default: `disarm()`, for vehicles whose disarm has no landed check."""
        self.disarm()

    def camera_calibration(self) -> CameraCalibration | None:
        """Intrinsics and mount of the downward camera, or None when there is no camera."""
        return None

    def evaluation_channel(self) -> Any:
        """Ground truth for tests, scoring and motion capture; raises NotSupported on real vehicles."""
        raise NotSupported(f"{type(self).__name__} has no evaluation channel (ground truth)")

    def start_pose(self) -> tuple[tuple[float, float], float] | None:
        """((x, y) in I, yaw) where the vehicle stands at the start, when the backend knows (a simulator);
        None on a real vehicle, whose inertial frame starts where it stands."""
        return None

    def send_vision_pose(self, t_capture_s: float, r_I, R_IH, reset: bool) -> bool:
        """Forward the estimator's pose to the autopilot (external vision); False when not supported or off."""
        return False

    def supports_faults(self) -> bool:
        """True when named faults can be injected (simulators, emulators)."""
        return False

    def inject_fault(self, name: str, **params: float) -> None:
        """Inject a named fault now; raises NotSupported unless `supports_faults()`."""
        raise NotSupported(f"{type(self).__name__} cannot inject faults")

    def send_vision_pose(self, t_capture_s: float, r_I: np.ndarray, R_IH: np.ndarray, reset: bool) -> bool:
        """Give the vehicle's own estimator an external pose (position r_I, attitude R_IH, captured at
        t_capture_s; `reset` when the estimate jumped, e.g. after a realign). True when it was sent;
        the default, a vehicle that takes no vision input, sends nothing and returns False."""
        return False

    def clamp(self, cmd: AttitudeCommand) -> AttitudeCommand:
        """Clamp a command to `limits()`: the HAL edge never forwards an out-of-range value."""
        lim = self.limits()
        return AttitudeCommand(
            roll_rad=min(max(cmd.roll_rad, -lim.max_tilt_rad), lim.max_tilt_rad),
            pitch_rad=min(max(cmd.pitch_rad, -lim.max_tilt_rad), lim.max_tilt_rad),
            yaw_rate_rad_s=min(max(cmd.yaw_rate_rad_s, -lim.max_yaw_rate_rad_s), lim.max_yaw_rate_rad_s),
            thrust_n=min(max(cmd.thrust_n, 0.0), lim.max_thrust_n),
        )
