"""Running the mapper off the tick: deterministic (simulation) or in a mapper process (live), same jobs.

Deterministic mode models the mapping thread's latency in frames: a job submitted while frame k
is tracked completes just before frame k + latency is tracked, so a seed reproduces a flight
exactly. Process mode runs the jobs in a child process that owns the map, as PTAM's mapping
thread does; the tracker polls for the newest snapshot. A process rather than a thread: the
mapper's Python (packing bundle adjustments, triangulation, culling) would otherwise take turns
with the tracker for the interpreter lock, and the tracker's worst frame times would follow the
mapper's work. Neither mode ever blocks tracking on a job, except `flush` and the synchronous
map operations (install, reset, fetching the map to save it). Deterministic-process mode runs the
jobs in the mapper process but adopts each snapshot at the deterministic mode's frame, waiting for
it if it is not back yet: the same flight bit for bit, with the mapping on another core.
"""

from __future__ import annotations

import logging
import multiprocessing
import queue
import signal
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from estimators.ptam.camera import CameraModel
from estimators.ptam.mapdata import Map, MapSnapshot
from estimators.ptam.mapper import KeyframeRequest, MapperCore, MapperParams


@dataclass(frozen=True)
class AddKeyframe:
    """The mapping job of a new keyframe (a plain object, so it can cross to the mapper process)."""

    request: KeyframeRequest

    def __call__(self, core: MapperCore) -> MapSnapshot:
        return core.add_keyframe(self.request)


Job = AddKeyframe

log = logging.getLogger(__name__)


class MappingRunner(ABC):
    """Queue of mapping jobs over one map; the tracker reads snapshots only."""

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

    @abstractmethod
    def install(self, the_map: Map) -> MapSnapshot:
        """Replace the map (bootstrap result or stored map), after the queued jobs."""

    @abstractmethod
    def reset(self) -> MapSnapshot:
        """Discard the map, after the queued jobs."""

    @abstractmethod
    def the_map(self) -> Map:
        """The whole current map with every keypoint's descriptor, after the queued jobs (to save it)."""

    @property
    def stopped(self) -> bool:
        """The mapper is gone (its process died): tracking goes on with the last map, nothing new is mapped."""
        return False

    @abstractmethod
    def kill(self) -> None:
        """Stop the mapper for good, as if its process died (fault injection); queued jobs are lost."""

    def close(self) -> None:
        """Stop background work (idempotent)."""


class DeterministicMapping(MappingRunner):
    """Jobs run synchronously at defined frames: submitted at k, done before k + latency_frames."""

    def __init__(self, core: MapperCore, latency_frames: int) -> None:
        self.core = core
        self.latency_frames = max(1, latency_frames)
        self._jobs: list[tuple[int, Job]] = []
        self._dead = False

    @property
    def stopped(self) -> bool:
        return self._dead

    def kill(self) -> None:
        if not self._dead:
            self._dead = True
            self._jobs.clear()
            log.error("the ptam mapper stopped: tracking goes on with the last map, no new keyframes")

    def _check_alive(self) -> None:
        if self._dead:
            raise RuntimeError("the ptam mapper has stopped")

    def submit(self, job: Job, frame_index: int) -> None:
        if self._dead:
            return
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

    def install(self, the_map: Map) -> MapSnapshot:
        self._check_alive()
        self.flush()
        return self.core.install(the_map)

    def reset(self) -> MapSnapshot:
        self._check_alive()
        self.flush()
        return self.core.reset()

    def the_map(self) -> Map:
        self._check_alive()
        self.flush()
        return self.core.described_map()


def _mapper_process(requests, replies, camera: CameraModel, params: MapperParams, cv_threads: int) -> None:
    """The mapper process: owns a MapperCore, runs requests in order, answers each one.

    Snapshots go back without the keyframe images the tracker already holds: each image crosses
    once, with the first snapshot that contains its keyframe. Ctrl-C is the parent's to handle (it
    stops the mapper after saving the map); a mapper whose parent died exits on its own. OpenCV gets
    the tracker's thread budget (one thread where the tracker has one: a core per process).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    cv2.setNumThreads(cv_threads)
    core = MapperCore(camera, params)
    sent_images: set[int] = set()

    def lean(snapshot: MapSnapshot) -> MapSnapshot:
        keyframes = tuple(kf if kf.id not in sent_images else replace(kf, image=None) for kf in snapshot.keyframes)
        sent_images.update(kf.id for kf in snapshot.keyframes)
        return replace(snapshot, keyframes=keyframes)

    while True:
        try:
            kind, payload = requests.get(timeout=1.0)
        except queue.Empty:
            parent = multiprocessing.parent_process()
            if parent is not None and not parent.is_alive():
                return
            continue
        try:
            if kind == "stop":
                replies.put(("stopped", None))
                return
            if kind == "job":
                replies.put(("snapshot", lean(payload(core))))
            elif kind == "install":
                snapshot = core.install(payload)
                sent_images.clear()
                sent_images.update(kf.id for kf in snapshot.keyframes)
                replies.put(("installed", lean(snapshot)))
            elif kind == "reset":
                sent_images.clear()
                replies.put(("installed", core.reset()))
            elif kind == "map":
                replies.put(("map", core.described_map()))
            elif kind == "flush":
                replies.put(("flushed", payload))
        except Exception as exc:  # reported to the tracker, the process goes on
            replies.put(("error", (kind, f"{type(exc).__name__}: {exc}")))


class ProcessMapping(MappingRunner):
    """Jobs run in a mapper process in submission order; the tracker picks up snapshots when it polls.

    Requests travel through a queue with a feeder thread, so submitting a keyframe never waits for
    the mapper; replies are read by a receiver thread, so a poll never waits for a snapshot still
    being written into the pipe.
    """

    def __init__(self, camera: CameraModel, params: MapperParams) -> None:
        context = multiprocessing.get_context("spawn")
        self._requests, self._replies = context.Queue(), context.Queue()
        self._process = context.Process(target=_mapper_process, name="ptam-mapping", daemon=True,
                                        args=(self._requests, self._replies, camera, params, cv2.getNumThreads()))
        self._process.start()
        self._requests.cancel_join_thread()  # at exit nothing queued for a mapper has to be delivered
        self._images: dict[int, np.ndarray] = {}  # keyframe images, kept on the tracker's side
        self._latest: MapSnapshot | None = None
        self._pending = 0
        self._errors: list[str] = []
        self._flushes = 0
        self._closed = False
        self._dead = False
        self._unreadable = False
        self._inbox: list[tuple[str, Any]] = []
        self._arrived = threading.Condition()
        self._receiver = threading.Thread(target=self._receive, name="ptam-mapping-replies", daemon=True)
        self._receiver.start()

    # -- messages ------------------------------------------------------------------------------------
    def _receive(self) -> None:
        """Receiver thread: move each reply into the inbox as soon as it has arrived whole (until the
        mapper's "stopped", or the sentinel close() sends when the mapper is gone)."""
        while True:
            try:
                reply = self._replies.get()
            except Exception as exc:  # a reply that cannot be read: no later one can be trusted
                log.error("ptam mapper replies unreadable (%s: %s): mapping stops", type(exc).__name__, exc)
                with self._arrived:
                    self._unreadable = True
                    self._arrived.notify_all()
                return
            with self._arrived:
                self._inbox.append(reply)
                self._arrived.notify_all()
            if reply[0] == "stopped":
                return

    def _take(self, block_s: float = 0.0) -> list[tuple[str, Any]]:
        """The replies that have arrived (waiting up to block_s for at least one)."""
        with self._arrived:
            if not self._inbox and block_s > 0:
                self._arrived.wait(block_s)
            replies, self._inbox = self._inbox, []
        return replies

    def _handle(self, kind: str, payload: Any) -> None:
        if kind == "snapshot":
            self._pending = max(0, self._pending - 1)
            self._latest = self._with_images(payload)
        elif kind == "error":
            request, message = payload
            if request != "job":
                raise RuntimeError(f"mapper {request} failed: {message}")
            self._pending = max(0, self._pending - 1)
            self._errors.append(message)

    def _await(self, expected: str, timeout_s: float = 120.0) -> Any:
        """Block until the reply `expected` arrives (handling the replies before it; later ones stay queued)."""
        deadline = time.monotonic() + timeout_s
        while True:
            replies = self._take(block_s=min(0.5, max(0.0, deadline - time.monotonic())))
            if not replies and (not self._process.is_alive() or self._unreadable):
                self._mapper_died()
                raise RuntimeError(f"the mapper process has exited (code {self._process.exitcode})"
                                   if not self._process.is_alive() else "the mapper's replies are unreadable")
            if not replies and time.monotonic() >= deadline:
                raise RuntimeError(f"the mapper process did not answer within {timeout_s:.0f} s")
            for i, (kind, payload) in enumerate(replies):
                try:
                    self._handle(kind, payload)
                except RuntimeError:
                    self._requeue(replies[i + 1:])
                    raise
                if kind == expected:
                    self._requeue(replies[i + 1:])
                    return payload

    def _requeue(self, replies: list[tuple[str, Any]]) -> None:
        """Put replies taken but not handled back at the head of the inbox."""
        with self._arrived:
            self._inbox[:0] = replies

    def _with_images(self, snapshot: MapSnapshot) -> MapSnapshot:
        for kf in snapshot.keyframes:
            if kf.image is not None:
                self._images[kf.id] = kf.image
        return replace(snapshot, keyframes=tuple(kf if kf.image is not None else replace(kf, image=self._images[kf.id])
                                                 for kf in snapshot.keyframes))

    def _mapper_died(self) -> bool:
        """True once the mapper process has exited unasked (logged once; its pending jobs are lost)."""
        if not self._dead and not self._closed and (self._unreadable or not self._process.is_alive()):
            self._dead = True
            self._pending = 0
            log.error("the ptam mapper process exited (code %s): tracking goes on with the last map, "
                      "no new keyframes", self._process.exitcode)
        return self._dead

    @property
    def stopped(self) -> bool:
        return self._mapper_died()

    def kill(self) -> None:
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=10.0)
        self._mapper_died()

    def _raise_errors(self) -> None:
        if self._errors:
            error, self._errors = self._errors[0], []
            raise RuntimeError(f"mapping job failed: {error}")

    # -- runner --------------------------------------------------------------------------------------
    def submit(self, job: Job, frame_index: int) -> None:
        if self._mapper_died():
            return
        self._pending += 1
        self._requests.put(("job", job))

    def poll(self, frame_index: int) -> MapSnapshot | None:
        for kind, payload in self._take():
            self._handle(kind, payload)
        self._mapper_died()
        self._raise_errors()
        snapshot, self._latest = self._latest, None
        return snapshot

    @property
    def pending(self) -> int:
        return self._pending

    def flush(self) -> MapSnapshot | None:
        if self._mapper_died():
            return self.poll(-1)
        self._flushes += 1
        self._requests.put(("flush", self._flushes))
        while self._await("flushed") != self._flushes:
            pass
        return self.poll(-1)

    def install(self, the_map: Map) -> MapSnapshot:
        self.flush()
        self._images = {kf_id: kf.image for kf_id, kf in the_map.keyframes.items()}
        self._requests.put(("install", the_map))
        return self._with_images(self._await("installed"))

    def reset(self) -> MapSnapshot:
        self.flush()
        self._images = {}
        self._requests.put(("reset", None))
        return self._await("installed")

    def the_map(self) -> Map:
        self.flush()
        self._requests.put(("map", None))
        return self._await("map")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._process.is_alive():
            self._requests.put(("stop", None))
            try:
                self._await("stopped", timeout_s=10.0)
            except RuntimeError:
                pass
        self._process.join(timeout=10.0)
        if self._process.is_alive():
            self._process.terminate()
        if self._receiver.is_alive():
            self._replies.put(("stopped", None))  # the mapper is gone without a word: release the receiver
        self._receiver.join(timeout=1.0)
        for q in (self._requests, self._replies):
            q.cancel_join_thread()  # the mapper is gone: nothing left to deliver
            q.close()


class FixedFrameProcessMapping(ProcessMapping):
    """Jobs in the mapper process, each snapshot adopted just before frame k + latency_frames (k: the frame
    that submitted it), as DeterministicMapping adopts it: the mapper computes exactly what the inline
    runner would, and nothing depends on when its answers arrive. Tracking waits only for a job still
    running at its frame."""

    def __init__(self, camera: CameraModel, params: MapperParams, latency_frames: int) -> None:
        super().__init__(camera, params)
        self.latency_frames = max(1, latency_frames)
        self._due: deque[int] = deque()  # adoption frame of each submitted job not yet adopted

    def submit(self, job: Job, frame_index: int) -> None:
        if self._mapper_died():
            return
        self._due.append(frame_index + self.latency_frames)
        super().submit(job, frame_index)

    @property
    def pending(self) -> int:
        return len(self._due)

    def poll(self, frame_index: int) -> MapSnapshot | None:
        while self._due and self._due[0] <= frame_index and not self._mapper_died():
            self._due.popleft()
            self._await_job()
        self._raise_errors()
        snapshot, self._latest = self._latest, None
        return snapshot

    def flush(self) -> MapSnapshot | None:
        snapshot = super().flush()
        self._due.clear()
        return snapshot

    def _await_job(self, timeout_s: float = 120.0) -> None:
        """Block until the oldest job's answer (snapshot or error) is handled; later replies stay queued."""
        deadline = time.monotonic() + timeout_s
        while True:
            replies = self._take(block_s=min(0.5, max(0.0, deadline - time.monotonic())))
            if not replies and self._mapper_died():
                return
            if not replies and time.monotonic() >= deadline:
                raise RuntimeError(f"the mapper process did not answer within {timeout_s:.0f} s")
            for i, (kind, payload) in enumerate(replies):
                self._handle(kind, payload)
                if kind == "snapshot" or (kind == "error" and payload[0] == "job"):
                    self._requeue(replies[i + 1:])
                    return
