"""The hover command, Eq. (7): the mean thrust of past hover periods, and the mean attitude they needed.

Safe thrust applies both: the thrust that held the vehicle up and the attitude (trim, wind) that held
it in place, instead of a level attitude that drifts off with the onboard trim error.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from hal.types import AttitudeCommand

KEPT = 400  # hover samples averaged: the last 20 s of hovering at 20 Hz (the battery sags over a flight)
TRIM_SAMPLES = 20  # fewer hover samples than this (1 s) give no trim: one command is mostly noise


class HoverThrust:
    """Mean thrust while hovering converged (any tracked phase at its setpoint with the error RMS below the hover
    threshold; before any, the thrust of the last 2 s, else m g) and mean attitude while holding a setpoint
    (the gusts that keep the RMS over the threshold are part of what the attitude holds against)."""

    def __init__(self, model_hover_n: float, dt_s: float) -> None:
        self.model_hover_n = model_hover_n
        self.hover_samples: deque[float] = deque(maxlen=KEPT)  # Eq. (7): thrust while hovering converged
        self._attitudes: deque[tuple[float, float]] = deque(maxlen=KEPT)
        self.recent: deque[float] = deque(maxlen=int(2.0 / dt_s))

    def add_hover(self, command: AttitudeCommand) -> None:
        """A command of converged hovering: an Eq. (7) thrust sample."""
        self.hover_samples.append(command.thrust_n)

    def add_holding(self, command: AttitudeCommand) -> None:
        """A command while holding a reached setpoint (converged or not): a sample of the trim and wind."""
        self._attitudes.append((command.roll_rad, command.pitch_rad))

    def add_recent(self, thrust_n: float) -> None:
        self.recent.append(thrust_n)

    def mean_n(self) -> float:
        """Eq. (7): the mean thrust of past hover periods (else of the last 2 s, else m g)."""
        if self.hover_samples:
            return float(np.mean(self.hover_samples))
        if self.recent:
            return float(np.mean(self.recent))
        return self.model_hover_n

    @property
    def has_trim(self) -> bool:
        """A trim has been learnt (1 s of holding)."""
        return len(self._attitudes) >= TRIM_SAMPLES

    def trim_rad(self) -> tuple[float, float]:
        """(roll, pitch) that held the reached setpoints, on average; level before 1 s of holding."""
        if len(self._attitudes) < TRIM_SAMPLES:
            return 0.0, 0.0
        roll, pitch = np.mean(np.array(self._attitudes), axis=0)
        return float(roll), float(pitch)
