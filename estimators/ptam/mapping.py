"""Running the mapper off the tick: deterministic (simulation) or in a thread (live), same jobs.

Deterministic mode models the mapping thread's latency in frames: a job submitted while frame k
is tracked completes just before frame k + latency is tracked, so a seed reproduces a flight
exactly. Threaded mode runs the jobs in a worker thread (pycolmap releases the GIL in its
solvers) and the tracker polls for the newest snapshot. Neither ever blocks tracking on a job,
except `flush`, which saving a map and closing use.
"""

from __future__ import annotations

import queue
import sys
import threading
from abc import ABC, abstractmethod
from typing import Callable

from estimators.ptam.ba import ProcessSolver
from estimators.ptam.mapdata import MapSnapshot
from estimators.ptam.mapper import MapperCore

Job = Callable[[MapperCore], MapSnapshot | None]


class MappingRunner(ABC):
    """Queue of mapping jobs over one MapperCore; the tracker reads snapshots only."""

    def __init__(self, core: MapperCore) -> None:
        self.core = core

    @abstractmethod
    def submit(self, job: Job, frame_index: int) -> None:
        """Queue a job (submitted while tracking frame `frame_index`)."""

    @abstractmethod
    def poll(self, frame_index: int) -> MapSnapshot | None:
        """The newest snapshot produced since the last poll, if any (before tracking `frame_index`)."""

    @property
    @abstractmethod
    def pending(self) -> int:
        """Jobs queued or running."""

    @abstractmethod
    def flush(self) -> MapSnapshot | None:
        """Finish every queued job now; the newest snapshot if any job produced one."""

    def close(self) -> None:
        """Stop background work (idempotent)."""


class DeterministicMapping(MappingRunner):
    """Jobs run synchronously at defined frames: submitted at k, done before k + latency_frames."""

    def __init__(self, core: MapperCore, latency_frames: int) -> None:
        super().__init__(core)
        self.latency_frames = max(1, latency_frames)
        self._jobs: list[tuple[int, Job]] = []

    def submit(self, job: Job, frame_index: int) -> None:
        self._jobs.append((frame_index + self.latency_frames, job))

    def poll(self, frame_index: int) -> MapSnapshot | None:
        snapshot = None
        while self._jobs and self._jobs[0][0] <= frame_index:
            _, job = self._jobs.pop(0)
            snapshot = job(self.core) or snapshot
        return snapshot

    @property
    def pending(self) -> int:
        return len(self._jobs)

    def flush(self) -> MapSnapshot | None:
        snapshot = None
        while self._jobs:
            _, job = self._jobs.pop(0)
            snapshot = job(self.core) or snapshot
        return snapshot


class ThreadedMapping(MappingRunner):
    """Jobs run in a worker thread in submission order; the tracker picks up snapshots when it polls.

    Bundle adjustment is solved in a child process (pycolmap's adjuster holds the GIL while it
    solves). The mapper's remaining Python parts still take turns with the tracker; with CPython's
    default 5 ms switch interval every GIL hand-back to the tracker could wait that long, so the
    interval is lowered (process-wide) while a threaded mapper runs.
    """

    SWITCH_INTERVAL_S = 0.0005

    def __init__(self, core: MapperCore) -> None:
        super().__init__(core)
        core.solver = ProcessSolver()
        self._saved_switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._saved_switch_interval, self.SWITCH_INTERVAL_S))
        self._queue: queue.Queue[Job | None] = queue.Queue()
        self._lock = threading.Lock()
        self._latest: MapSnapshot | None = None
        self._pending = 0
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="ptam-mapping", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            try:
                snapshot = job(self.core)
            except BaseException as exc:  # surfaced to the tracker at its next poll
                snapshot = None
                with self._lock:
                    self._error = exc
            with self._lock:
                if snapshot is not None:
                    self._latest = snapshot
                self._pending -= 1

    def submit(self, job: Job, frame_index: int) -> None:
        with self._lock:
            self._pending += 1
        self._queue.put(job)

    def poll(self, frame_index: int) -> MapSnapshot | None:
        with self._lock:
            if self._error is not None:
                error, self._error = self._error, None
                raise RuntimeError(f"mapping job failed: {type(error).__name__}: {error}") from error
            snapshot, self._latest = self._latest, None
        return snapshot

    @property
    def pending(self) -> int:
        with self._lock:
            return self._pending

    def flush(self) -> MapSnapshot | None:
        done = threading.Event()
        self.submit(lambda core: done.set(), -1)
        done.wait()
        return self.poll(-1)

    def close(self) -> None:
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join(timeout=10.0)
            self.core.solver.close()
            sys.setswitchinterval(self._saved_switch_interval)
