"""What one step of the executive saw and decided: the immutable records observers receive.

Observers (flight log, rerun, dataset writer, summary recorder, ground-station link) import
these types and nothing else of the executive's internals; they cannot change what it does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from estimators.base import EstimatorSnapshot, PoseEstimate, RealignResult
from hal.types import AttitudeCommand, SensorBatch


@dataclass(frozen=True)
class Transition:
    """A state change with the trigger and the reason that caused it."""

    t_s: float
    source: str
    dest: str
    trigger: str
    reason: str


@dataclass(frozen=True)
class StepRecord:
    """Everything one step saw and decided (no ground truth: that stays on the evaluation channel)."""

    t_s: float
    state: str
    transitions: tuple[Transition, ...]
    flags: tuple[str, ...]
    action: str
    pose: PoseEstimate | None  # the newest pose received in this step, if any
    poses: tuple[PoseEstimate, ...]  # every estimate delivered in this step
    setpoint_r_I: tuple[float, float, float] | None
    command: AttitudeCommand | None
    forces_I: tuple[float, float, float] | None
    battery_v: float | None
    imu_count: int
    frame_count: int
    realign_count: int
    batch: SensorBatch  # what the HAL returned this step (the flight log and replay need it whole)
    realign: RealignResult | None = None  # the estimator's answer when this step realigned
    estimator_error: str | None = None  # the exception the estimator raised this step, if any
    snapshot: EstimatorSnapshot | None = None  # estimator internals, when an observer asked for them
    safe_thrust_n: float | None = None  # Eq. (7): the thrust safe thrust would apply now (mean of hover periods)


Observer = Callable[[StepRecord], None]
