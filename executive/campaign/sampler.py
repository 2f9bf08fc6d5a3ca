"""Cases of a campaign: drawn deterministically from (campaign seed, case id), so case 417 is the same
flight on every machine and in every process.

Case ids run in blocks per estimator (file order). Within a block, case j flies base mission
j % M and the (j // M) % F-th fault that applies to the estimator, so missions and fault kinds are
covered evenly; the flight seed, backend, ground, fault timing and magnitude are drawn from
`np.random.default_rng(np.random.SeedSequence([seed, case_id]))`, always the same numbers in the
same order. Sampled values are rounded so the case's mission file states them exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from executive.campaign.spec import FAULT_KINDS, Campaign, EstimatorChoice, FaultDistribution
from executive.mission.model import MISSION_RANGES
from hal.world import GROUND_RANGES

_UNIFORMS = 8  # random numbers drawn per case after the seed, whatever the case uses


@dataclass(frozen=True)
class SampledFault:
    """The fault a case flies with: its label, timing, scalar magnitude, and its mission-file entry."""

    label: str
    kind: str
    start_s: float
    duration_s: float | None  # None: until the end
    magnitude: float
    entry: dict[str, Any]  # as written under backend.params.faults or estimator_faults
    target: str  # "sim" or "estimator"


@dataclass(frozen=True)
class Case:
    """One flight of a campaign."""

    case_id: int
    mission_index: int
    estimator: EstimatorChoice
    backend: str
    seed: int
    ground: str | None  # None: the base mission's own ground
    ground_seed: int | None
    fault: SampledFault | None


def case_ids(campaign: Campaign) -> range:
    return range(campaign.count)


def _block(campaign: Campaign, case_id: int) -> tuple[EstimatorChoice, int]:
    """The estimator block a case id falls in and the index inside it."""
    start = 0
    for choice in campaign.estimators:
        if case_id < start + choice.cases:
            return choice, case_id - start
        start += choice.cases
    raise ValueError(f"case {case_id}: the campaign has cases 0 to {campaign.count - 1}")


def sample_case(campaign: Campaign, case_id: int, paths_xy: list[list[tuple[float, float]]]) -> Case:
    """Case `case_id`; `paths_xy[m]` is base mission m's path (start and waypoints, x/y) for ground regions."""
    choice, j = _block(campaign, case_id)
    rng = np.random.default_rng(np.random.SeedSequence([campaign.seed, case_id]))
    seed = int(rng.integers(0, MISSION_RANGES["seed"].hi + 1))
    u = rng.random(_UNIFORMS)
    mission_index = j % len(campaign.missions)
    weights = np.array([b.weight for b in campaign.backends])
    backend = campaign.backends[int(np.searchsorted(np.cumsum(weights) / weights.sum(), u[0], side="right"))].name
    ground = ground_seed = None
    if campaign.grounds:
        ground = campaign.grounds[min(int(u[1] * len(campaign.grounds)), len(campaign.grounds) - 1)]
        ground_seed = int(u[2] * GROUND_RANGES["seed"].hi)
    fault = None
    applicable = [f for f in campaign.faults if not f.estimators or choice.name in f.estimators]
    if applicable:
        dist = applicable[(j // len(campaign.missions)) % len(applicable)]
        fault = sample_fault(dist, u[3:], paths_xy[mission_index])
    return Case(case_id, mission_index, choice, backend, seed, ground, ground_seed, fault)


def _draw(bounds: tuple[float, float] | None, u: float, log: bool = False) -> float | None:
    if bounds is None:
        return None
    lo, hi, u = float(bounds[0]), float(bounds[1]), float(u)
    if log:
        return math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
    return lo + u * (hi - lo)


def _sig(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}")


def sample_fault(dist: FaultDistribution, u: np.ndarray, path_xy: list[tuple[float, float]]) -> SampledFault:
    """A fault from its distribution and five uniform numbers (start, duration, magnitude, two for direction
    or place)."""
    kind = FAULT_KINDS[dist.kind]
    start = _draw(dist.start_s, u[0])
    start = round(start, 2) if start is not None else 0.0
    duration = _draw(dist.duration_s, u[1])
    duration = _sig(duration) if duration is not None else None
    raw = _draw(dist.magnitude, u[2], dist.log_scale)
    value = _sig(raw) if raw is not None else None
    entry: dict[str, Any] = {"kind": kind.fault}
    if dist.start_s is not None:
        entry["start_s"] = start
    if duration is not None:
        entry["duration_s"] = duration
    entry.update(_magnitude_entry(dist, value, u[3:5], path_xy))
    magnitude = {"duration_s": duration, "start_s": start}.get(kind.magnitude, value)
    return SampledFault(dist.name, dist.kind, start, duration, magnitude, entry, kind.target)


def _magnitude_entry(dist: FaultDistribution, value: float | None, u: np.ndarray,
                     path_xy: list[tuple[float, float]]) -> dict[str, Any]:
    """The kind's magnitude keys in the mission file."""
    what = FAULT_KINDS[dist.kind].magnitude
    if what in ("fraction", "gain", "gust_std_m_s", "delay_s"):
        return {what: value}
    if what in ("accel_bias_m_s2", "gyro_bias_rad_s"):
        return {what: [_sig(value * c) for c in _direction(dist.axis, u)]}
    if what == "side_m":
        cx, cy = _along(path_xy, float(u[0]))
        half = value / 2.0
        region = [round(cx - half, 3), round(cy - half, 3), round(cx + half, 3), round(cy + half, 3)]
        return {"region_m": region, "cell_m": dist.cell_m} if dist.kind == "checker_region" else {"region_m": region}
    return {}


def _direction(axis: str, u: np.ndarray) -> tuple[float, float, float]:
    """A unit vector: along an axis with a random sign, or uniform on the sphere."""
    if axis == "random":
        z = 2.0 * float(u[0]) - 1.0
        phi = 2.0 * math.pi * float(u[1])
        r = math.sqrt(max(0.0, 1.0 - z * z))
        return (r * math.cos(phi), r * math.sin(phi), z)
    sign = 1.0 if u[0] < 0.5 else -1.0
    return tuple(sign if a == axis else 0.0 for a in ("x", "y", "z"))


def _along(path_xy: list[tuple[float, float]], fraction: float) -> tuple[float, float]:
    """The point at `fraction` of the path's length (the start point for a path of one point)."""
    points = np.asarray(path_xy, float)
    if len(points) < 2:
        return float(points[0][0]), float(points[0][1])
    legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
    total = float(legs.sum())
    if total <= 0:
        return float(points[0][0]), float(points[0][1])
    target = fraction * total
    ends = np.cumsum(legs)
    i = min(int(np.searchsorted(ends, target)), len(legs) - 1)
    before = ends[i] - legs[i]
    t = (target - before) / legs[i] if legs[i] > 0 else 0.0
    p = points[i] + t * (points[i + 1] - points[i])
    return float(p[0]), float(p[1])
