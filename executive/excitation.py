"""The hover's scale excitation: a vertical bob of the reference that an estimator asks for
(`Estimator.scale_excitation`), within the flight's budget and above the ground."""

from __future__ import annotations

import logging
import math

import numpy as np

from estimators.base import ScaleExcitation
from executive.context import MissionContext

log = logging.getLogger(__name__)

MAX_AMPLITUDE_M = 0.5
MAX_FREQUENCY_HZ = 5.0


class Bob:
    """A vertical sinusoid on the hover's reference from `start_s`: up first (z_I points down)."""

    def __init__(self, request: ScaleExcitation, start_s: float) -> None:
        self.request = request
        self.start_s = start_s

    def offset_I(self, t_s: float) -> np.ndarray:
        phase = 2.0 * math.pi * self.request.frequency_hz * (t_s - self.start_s)
        return np.array([0.0, 0.0, -self.request.amplitude_m * math.sin(phase)])

    def crosses_zero(self, t_s: float, dt_s: float) -> bool:
        """The sinusoid passes zero within half a tick of t_s: a place to stop with the least step."""
        half_cycles = 2.0 * self.request.frequency_hz
        elapsed = t_s - self.start_s
        return math.floor(half_cycles * (elapsed - 0.5 * dt_s)) != math.floor(half_cycles * (elapsed + 0.5 * dt_s))


def requested_excitation(ctx: MissionContext) -> ScaleExcitation | None:
    """The estimator's request, if it is one the vehicle may fly here (budget, height above the ground)."""
    try:
        request = ctx.estimator.scale_excitation()
    except Exception as exc:  # an estimator fault is the pose health's business: no bob
        log.error("t=%.2f the estimator's scale_excitation raised %s: %s", ctx.now_s, type(exc).__name__, exc)
        return None
    params = ctx.params.hover
    if request is None or ctx.progress.excitation_s >= params.excitation_max_s or ctx.setpoint.r_I is None:
        return None
    amplitude, frequency = float(request.amplitude_m), float(request.frequency_hz)
    if not (0.0 < amplitude <= MAX_AMPLITUDE_M and 0.0 < frequency <= MAX_FREQUENCY_HZ):
        return None
    if -float(ctx.setpoint.r_I[2]) - amplitude < params.excitation_min_height_m:
        return None
    return ScaleExcitation(amplitude, frequency)
