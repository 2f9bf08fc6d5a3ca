"""Clocks for emulated peers: lockstep simulated time, and optional pacing to the wall clock.

An emulated device (the AscTec pty emulator, the MAVLink vehicle on loopback) owns the simulated
vehicle. `LockstepClock.sleep_until(t)` advances in steps of the host's service period (and a last
partial step to t). A step: (1) the peer reads every byte the host has sent, handles it at the
current time, integrates its physics to the step's end and sends its replies; (2) the host reads
every byte the peer sent, stamped with the step's end, then sends what is due. Nothing else
advances time, so a run is deterministic for a seed while the bytes really travel.
"""

from __future__ import annotations

import time
from typing import Callable, Protocol

from hal.backend import Clock


class RealtimePacer:
    """Sleeps so that simulated time does not run ahead of the wall clock."""

    def __init__(self) -> None:
        self._wall0: float | None = None

    def pace(self, sim_time_s: float) -> None:
        if self._wall0 is None:
            self._wall0 = time.monotonic() - sim_time_s
        delay = self._wall0 + sim_time_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)


class SteppedPeer(Protocol):
    """An emulated device that advances the simulated vehicle."""

    time_s: float

    def step_to(self, t_s: float, host_tx_bytes: int) -> None: ...


class ByteCounter(Protocol):
    tx_bytes: int


class LockstepClock(Clock):
    """The peer's simulated time; each step moves bytes both ways (see the module docstring)."""

    def __init__(self, peer: SteppedPeer, transport: ByteCounter, service: Callable[[float], None],
                 step_s: float, physics_rate_hz: float, realtime: bool = False) -> None:
        self._peer = peer
        self._transport = transport
        self._service = service
        self._rate = physics_rate_hz
        self._steps_per_service = max(1, round(step_s * physics_rate_hz))
        self._pacer = RealtimePacer() if realtime else None

    def now(self) -> float:
        return self._peer.time_s

    def sleep_until(self, t_s: float) -> None:
        target = round(t_s * self._rate)
        k = round(self._peer.time_s * self._rate)
        n = self._steps_per_service
        while k < target:
            k = min(target, (k // n + 1) * n)
            self._peer.step_to(k / self._rate, host_tx_bytes=self._transport.tx_bytes)
            self._service(self._peer.time_s)
            if self._pacer is not None:
                self._pacer.pace(self._peer.time_s)
