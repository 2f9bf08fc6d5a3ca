"""The setpoint generator: the position reference moves towards a target at the cruise speed."""

from __future__ import annotations

import math
from collections import deque

import numpy as np


class Setpoint:
    """The controller's reference `r_I` and where it is heading (`target_r_I`; None: stay where it is)."""

    def __init__(self, cruise_speed_m_s: float, dt_s: float) -> None:
        self.cruise_speed_m_s = cruise_speed_m_s
        self.dt_s = dt_s
        self.r_I: np.ndarray | None = None
        self.target_r_I: np.ndarray | None = None
        self.yaw_rad = 0.0
        self.offset_I = np.zeros(3)  # an excitation on top of r_I (the hover's scale bob), zero otherwise

    @property
    def reference_I(self) -> np.ndarray | None:
        """What the controller tracks: r_I plus the excitation's offset."""
        return None if self.r_I is None else self.r_I + self.offset_I

    def hold(self, r_I: np.ndarray) -> None:
        """Setpoint and target at r_I."""
        self.r_I = r_I.copy()
        self.target_r_I = self.r_I.copy()

    def advance(self) -> bool:
        """Move the setpoint towards the target by at most cruise speed x dt; True once it is there."""
        if self.target_r_I is None:
            return True
        gap = self.target_r_I - self.r_I
        distance = float(np.linalg.norm(gap))
        step = self.cruise_speed_m_s * self.dt_s
        if self.cruise_speed_m_s <= 0 or distance <= step:
            self.r_I = self.target_r_I.copy()
            return True
        self.r_I = self.r_I + gap * (step / distance)
        return False

    def shift(self, delta_r_I: np.ndarray) -> None:
        """The estimator's frame jumped by delta (realign): move the setpoint and target with it."""
        self.r_I = self.r_I + delta_r_I
        if self.target_r_I is not None:
            self.target_r_I = self.target_r_I + delta_r_I


class ErrorWindow:
    """The last `window` position errors to the setpoint (paper: 30, about 1.5 s) and their RMS."""

    def __init__(self, window: int) -> None:
        self.errors: deque[float] = deque(maxlen=window)

    def add(self, error_m: float) -> None:
        self.errors.append(error_m)

    def clear(self) -> None:
        self.errors.clear()

    @property
    def full(self) -> bool:
        return len(self.errors) == self.errors.maxlen

    def __len__(self) -> int:
        return len(self.errors)

    def rms(self) -> float:
        if not self.errors:
            return math.inf
        return math.sqrt(sum(e * e for e in self.errors) / len(self.errors))
