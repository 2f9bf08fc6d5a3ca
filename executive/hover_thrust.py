"""The hover-thrust estimate, Eq. (7): the mean thrust of past hover periods, used for safe thrust."""

from __future__ import annotations

from collections import deque

import numpy as np


class HoverThrust:
    """Mean thrust while hovering converged; before any, the mean of the last 2 s of control, else m g."""

    def __init__(self, model_hover_n: float, dt_s: float) -> None:
        self.model_hover_n = model_hover_n
        self.hover_samples: list[float] = []  # Eq. (7): thrust while hovering converged
        self.recent: deque[float] = deque(maxlen=int(2.0 / dt_s))

    def add_hover(self, thrust_n: float) -> None:
        self.hover_samples.append(thrust_n)

    def add_recent(self, thrust_n: float) -> None:
        self.recent.append(thrust_n)

    def mean_n(self) -> float:
        """Eq. (7): the mean thrust of past hover periods (else of the last 2 s, else m g)."""
        if self.hover_samples:
            return float(np.mean(self.hover_samples[-2000:]))
        if self.recent:
            return float(np.mean(self.recent))
        return self.model_hover_n
