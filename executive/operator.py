"""The operator inbox: ground-station commands queued from any thread, applied at the next tick."""

from __future__ import annotations

import queue

from executive.vocabulary import OperatorCommand


class OperatorInbox:
    """Thread-safe queue of (command, source); the tick drains it."""

    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[tuple[OperatorCommand, str]] = queue.SimpleQueue()

    def put(self, command: str, source: str) -> None:
        try:
            self._queue.put((OperatorCommand(command), source))
        except ValueError:
            raise ValueError(f"unknown operator command {command!r} (abort, pause, resume)") from None

    def drain(self) -> list[tuple[OperatorCommand, str]]:
        items = []
        while not self._queue.empty():
            items.append(self._queue.get_nowait())
        return items
