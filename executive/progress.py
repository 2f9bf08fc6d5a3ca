"""A small text progress bar on stderr for long work (replay, plotting); silent when stderr is not a tty."""

from __future__ import annotations

import sys


class Progress:
    """Context manager; call `update(done, total)`."""

    def __init__(self, label: str, width: int = 30) -> None:
        self.label = label
        self.width = width
        self.enabled = sys.stderr.isatty()
        self._last = -1

    def update(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        filled = int(self.width * done / total)
        if filled != self._last or done == total:
            self._last = filled
            bar = "#" * filled + "-" * (self.width - filled)
            sys.stderr.write(f"\r{self.label} [{bar}] {done}/{total}")
            sys.stderr.flush()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled and self._last >= 0:
            sys.stderr.write("\n")
