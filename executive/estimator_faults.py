"""Estimator-side faults (mission section `estimator_faults`): what the simulator cannot inject.

A wrapper around the mission's estimator, built by executive/assembly.py, applies them on the sim
clock (the batch time), so a seed still reproduces a flight:

  pose_delay           {start_s, duration_s, delay_s}: every pose produced in the window is held back
                       delay_s longer (its t_available_s too), in order: later poses queue behind it
  estimator_exception  {start_s, duration_s}: update() raises in the window; the batches are lost to
                       the estimator (as when an exception aborts its processing)
  mapper_death         {start_s}: the estimator's mapper stops for good (Estimator.inject_fault)
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path

from estimators.base import Estimator, EstimatorSnapshot, MapInfo, PoseEstimate, RealignResult, ScaleExcitation
from hal.ranges import above, check_range, check_ranges, closed
from hal.types import SensorBatch

ESTIMATOR_FAULT_KINDS = ("pose_delay", "estimator_exception", "mapper_death")
MAX_POSE_DELAY_S = 2.0
MAX_ESTIMATOR_FAULTS = 64

log = logging.getLogger("executive")


class InjectedEstimatorFault(RuntimeError):
    """What an `estimator_exception` fault raises from update()."""


@dataclass(frozen=True)
class EstimatorFault:
    """One estimator-side fault, active in [start_s, start_s + duration_s) of sim time."""

    kind: str
    start_s: float = 0.0
    duration_s: float = math.inf
    delay_s: float = 0.1  # pose_delay only

    def validate(self) -> None:
        if self.kind not in ESTIMATOR_FAULT_KINDS:
            raise ValueError(f"kind: unknown estimator fault {self.kind!r}; known: {', '.join(ESTIMATOR_FAULT_KINDS)}")
        check_ranges(self, ESTIMATOR_FAULT_RANGES)
        if not (math.isinf(self.duration_s) and self.duration_s > 0):  # left out: until the end of the flight
            check_range("duration_s", self.duration_s, ESTIMATOR_FAULT_DURATION_S)

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


ESTIMATOR_FAULT_RANGES = {"start_s": closed(0.0, 86400.0), "delay_s": above(0.0, MAX_POSE_DELAY_S)}
ESTIMATOR_FAULT_DURATION_S = above(0.0, 86400.0)


class FaultyEstimator(Estimator):
    """The mission's estimator with its estimator faults applied; everything else passes through."""

    def __init__(self, inner: Estimator, faults: tuple[EstimatorFault, ...]) -> None:
        for fault in faults:
            if fault.kind == "mapper_death" and fault.kind not in inner.supported_faults:
                raise ValueError(f"estimator_faults: {type(inner).__name__} cannot inject {fault.kind} "
                                 f"(it supports: {', '.join(inner.supported_faults) or 'none'})")
        self.inner = inner
        self.faults = faults
        self.builds_maps = inner.builds_maps
        self.supported_faults = inner.supported_faults
        self._held: deque[PoseEstimate] = deque()  # delayed poses, by release time
        self._injected: set[int] = set()
        self._announced: set[int] = set()

    def update(self, batch: SensorBatch) -> list[PoseEstimate]:
        t = batch.t_s
        self._announce(t)
        self._inject_due(t)
        if any(f.kind == "estimator_exception" and f.active(t) for f in self.faults):
            raise InjectedEstimatorFault(f"injected estimator fault at t={t:.2f} s")
        delay = max((f.delay_s for f in self.faults if f.kind == "pose_delay" and f.active(t)), default=0.0)
        for pose in self.inner.update(batch):
            release = max(pose.t_available_s + delay, self._held[-1].t_available_s if self._held else 0.0)
            self._held.append(replace(pose, t_available_s=release) if release != pose.t_available_s else pose)
        out = []
        while self._held and self._held[0].t_available_s <= t + 1e-9:
            out.append(self._held.popleft())
        return out

    def _announce(self, t: float) -> None:
        """One log line when each fault begins."""
        for i, fault in enumerate(self.faults):
            if i not in self._announced and t >= fault.start_s:
                self._announced.add(i)
                log.warning("t=%.2f injected estimator fault %s (%s)", t, fault.kind, _describe(fault))

    def _inject_due(self, t: float) -> None:
        for i, fault in enumerate(self.faults):
            if fault.kind == "mapper_death" and i not in self._injected and t >= fault.start_s:
                self._injected.add(i)
                self.inner.inject_fault("mapper_death")

    def realign(self) -> RealignResult:
        return self.inner.realign()

    def restart_bootstrap(self) -> bool:
        return self.inner.restart_bootstrap()

    def scale_excitation(self) -> ScaleExcitation | None:
        return self.inner.scale_excitation()

    def map_info(self) -> MapInfo:
        return self.inner.map_info()

    def save_map(self, path: Path) -> Path:
        return self.inner.save_map(path)

    def load_map(self, path: Path) -> None:
        self.inner.load_map(path)

    def inject_fault(self, name: str) -> None:
        self.inner.inject_fault(name)

    def snapshot(self) -> EstimatorSnapshot | None:
        return self.inner.snapshot()

    def close(self) -> None:
        self.inner.close()


def _describe(fault: EstimatorFault) -> str:
    length = "until the end" if math.isinf(fault.duration_s) else f"for {fault.duration_s:.2f} s"
    if fault.kind == "pose_delay":
        return f"poses {fault.delay_s * 1000:.0f} ms late {length}"
    return "for good" if fault.kind == "mapper_death" else length
