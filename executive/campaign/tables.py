"""Counting campaign rows: truth outcomes overall, per fault kind and magnitude bin, executive vs truth.

Pure functions of the rows (dicts with the results columns) and the campaign's fault distributions;
report.py writes them as Markdown, plots.py draws them.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from executive.campaign.spec import FAULT_KINDS, FaultDistribution

MAGNITUDE_BINS = 4


@dataclass(frozen=True)
class Tally:
    """Counts of a group of rows."""

    cases: int
    outcomes: dict[str, int]
    misreported: int
    confident_wrong_pose: int
    window_passed: int
    window_cases: int

    def rate(self, outcome: str) -> float:
        return self.outcomes.get(outcome, 0) / self.cases if self.cases else math.nan


def tally(rows: list[dict]) -> Tally:
    windows = [r["window_passed"] for r in rows if r["window_passed"] is not None]
    return Tally(len(rows), dict(Counter(r["truth_outcome"] for r in rows)), sum(bool(r["misreported"]) for r in rows),
                 sum(bool(r["confident_wrong_pose"]) for r in rows), sum(windows), len(windows))


def bin_edges(dist: FaultDistribution) -> np.ndarray:
    """MAGNITUDE_BINS bins over the distribution's magnitude range (log-spaced for a log-scale magnitude)."""
    lo, hi = dist.magnitude_range
    if hi <= lo:
        return np.array([lo, hi])
    if dist.log_scale:
        return np.geomspace(lo, hi, MAGNITUDE_BINS + 1)
    return np.linspace(lo, hi, MAGNITUDE_BINS + 1)


def by_magnitude(rows: list[dict], dist: FaultDistribution) -> list[tuple[float, float, Tally]]:
    """(low, high, tally) per magnitude bin of one fault distribution's rows."""
    mine = [r for r in rows if r["fault_kind"] == dist.name]
    edges = bin_edges(dist)
    out = []
    for i in range(len(edges) - 1):
        last = i == len(edges) - 2
        group = [r for r in mine if edges[i] <= r["fault_magnitude"] < edges[i + 1]
                 or (last and r["fault_magnitude"] == edges[i + 1])]
        out.append((float(edges[i]), float(edges[i + 1]), tally(group)))
    return out


def magnitude_unit(dist: FaultDistribution) -> str:
    return FAULT_KINDS[dist.kind].magnitude


def confusion(rows: list[dict]) -> dict[str, Counter]:
    """Executive outcome -> counts of truth outcomes (the executive's 'none' when the run raised)."""
    table: dict[str, Counter] = {}
    for r in rows:
        table.setdefault(r["outcome"] or "none", Counter())[r["truth_outcome"]] += 1
    return table
