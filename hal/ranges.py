"""Stated ranges for parameter fields: every number finite and inside an interval that the error names.

A parameter dataclass lists its fields' intervals and calls `check_ranges` first in `validate()`, so a
value out of range gives "field: must be in [lo, hi], got v" before any arithmetic sees it. Comparisons
are exact for integers of any size and false for NaN, so no value slips through or overflows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping


@dataclass(frozen=True)
class Interval:
    """lo .. hi, each end open or closed."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False

    def __contains__(self, value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below

    def __str__(self) -> str:
        return f"{'(' if self.lo_open else '['}{show(self.lo)}, {show(self.hi)}{')' if self.hi_open else ']'}"


def closed(lo: float, hi: float) -> Interval:
    """[lo, hi]"""
    return Interval(lo, hi)


def above(lo: float, hi: float) -> Interval:
    """(lo, hi]: positive quantities with a sane upper bound."""
    return Interval(lo, hi, lo_open=True)


def between(lo: float, hi: float) -> Interval:
    """(lo, hi)"""
    return Interval(lo, hi, lo_open=True, hi_open=True)


def show(value: Any) -> str:
    """A number for an error message: short, and never the 4300-digit conversion error of a huge int."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10 ** 15:
        return f"an integer of ~{int(abs(value).bit_length() * 0.30103) + 1} digits"
    if isinstance(value, float):
        return f"{value:g}"
    return repr(value)


def check_range(name: str, value: Any, interval: Interval) -> None:
    """Raise ValueError("name: must be in [lo, hi], got v") unless value (each item of a tuple) is inside."""
    items = value if isinstance(value, tuple) else (value,)
    for index, item in enumerate(items):
        if item not in interval:
            where = f"{name}[{index}]" if isinstance(value, tuple) else name
            raise ValueError(f"{where}: must be in {interval}, got {show(item)}")


def check_ranges(obj: Any, ranges: Mapping[str, Interval]) -> None:
    """check_range for each named field of obj; None (an optional value left out) passes."""
    for name, interval in ranges.items():
        value = getattr(obj, name)
        if value is not None:
            check_range(name, value, interval)
