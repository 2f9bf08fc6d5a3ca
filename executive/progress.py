"""Live console output of long commands: tqdm progress bars with an ETA, and each state change as one log line.

Bars go to stderr and only to a terminal (tqdm's own check), never under -q; state changes go through the
`executive.console` logger, so -q silences them and they never interleave with a bar.
"""

from __future__ import annotations

import logging

from tqdm import tqdm

from executive.logs import CONSOLE, quiet
from executive.records import StepRecord
from executive.vocabulary import State, Trigger

console = logging.getLogger(CONSOLE)


class Progress:
    """Context manager around a tqdm bar; call `update(done, total)` (the total may be learnt late)."""

    def __init__(self, label: str, unit: str = "step", total: float | None = None) -> None:
        self.bar = tqdm(desc=label, unit=unit, total=total, disable=True if quiet() else None, dynamic_ncols=True,
                        leave=False)

    def update(self, done: float, total: float, postfix: str | None = None) -> None:
        if self.bar.disable:
            return
        if self.bar.total != total:
            self.bar.total = total
        self.bar.n = done
        if postfix is not None:
            self.bar.set_postfix_str(postfix, refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class FlightProgress(Progress):
    """Executive observer: a bar over the plan's legs (takeoff, each waypoint, landing), the state and sim time
    as postfix; tqdm's ETA is the wall time the remaining legs take at the rate of those flown."""

    def __init__(self, label: str, waypoints: int) -> None:
        super().__init__(label, unit="leg", total=waypoints + 2)
        self.done = 0

    def __call__(self, record: StepRecord) -> None:
        for t in record.transitions:
            takeoff_done = t.source == State.ACQUIRE and t.dest.startswith(State.FLIGHT)
            waypoint_done = t.source == State.WAYPOINT and t.trigger == Trigger.REACHED
            if takeoff_done or waypoint_done:
                self.done = min(self.done + 1, self.bar.total - 1)
        if record.state == State.LANDED:
            self.done = self.bar.total
        self.update(self.done, self.bar.total, postfix=f"{record.state}, t={record.t_s:.1f} s")


class StateChangeLog:
    """Executive observer: every transition as one console line, `t= 12.34 s  source -> dest  (trigger: reason)`."""

    def __call__(self, record: StepRecord) -> None:
        for t in record.transitions:
            console.info("t=%7.2f s  %s -> %s  (%s: %s)", t.t_s, t.source, t.dest, t.trigger, t.reason)


def tracking_change(t_s: float, before: str | None, after: str) -> None:
    """One console line when an estimator's tracking quality changes (`executive estimate` has no states)."""
    console.info("t=%7.2f s  tracking %s -> %s", t_s, before or "start", after)
