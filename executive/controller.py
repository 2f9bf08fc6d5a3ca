"""The controller plugin interface: what the executive needs of a position controller.

Controllers register under the entry-point group ``executive.controllers`` and are constructed
with ``cls(vehicle, **params)`` (the mission's `controller.params`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from hal.types import AttitudeCommand


class PositionController(ABC):
    """Position in I to an attitude command, at a fixed rate `dt_s`."""

    description: ClassVar[str] = ""
    Params: ClassVar[type | None] = None

    @property
    @abstractmethod
    def dt_s(self) -> float:
        """Control period, s: the executive ticks at this rate."""

    @abstractmethod
    def reset(self, r_I: np.ndarray, yaw_rad: float) -> None:
        """Known position at rest: start holding r_I (observers there, integrators zero)."""

    @abstractmethod
    def step(self, r_I_meas: np.ndarray | None, yaw_meas: float | None, r_I_ref: np.ndarray,
             yaw_ref: float) -> AttitudeCommand:
        """One control period; r_I_meas None means no new pose this period (predict only)."""

    @abstractmethod
    def shift(self, delta_r_I: np.ndarray) -> None:
        """The estimator's frame jumped by delta (realign): shift every internal position with it."""

    def resync(self, r_I: np.ndarray, yaw_rad: float) -> None:
        """The vehicle flew without this controller's commands for a while (a link drop): take the measured pose
        as the state again, keeping what was learnt (the integral). Default: a reset there."""
        self.reset(r_I, yaw_rad)

    def hold(self, hold: bool) -> None:
        """Freeze (True) or release (False) integral action, e.g. on the ground. Default: nothing to hold."""

    last_forces_I: np.ndarray | None = None
    """The force demand in I of the last step (for the log); None when the controller has none."""
