"""Where the package's log records go: the console (by verbosity, through tqdm so bars stay whole) and a run's
executive.log (every logger of the package, with its level and name).

Loggers of the package: `executive.*`, `estimators.*`, `hal.*`. The console shows warnings and errors of all of
them and the live state changes (`executive.console`, written by `StateChangeLog`); `-q` shows errors only, `-v`
every INFO record, `-vv` DEBUG. A run's executive.log takes INFO and above of every package logger.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from pathlib import Path
from typing import Iterator

PACKAGE_LOGGERS = ("executive", "estimators", "hal")
CONSOLE = "executive.console"  # the live console lines (state changes), kept out of executive.log: the tick logs them
FILE_FORMAT = "%(levelname)s %(name)s %(message)s"

_console: logging.Handler | None = None
_verbosity = 0


class _TqdmHandler(logging.StreamHandler):
    """A stderr handler that writes through tqdm, so a progress bar on the terminal is redrawn below the line."""

    def emit(self, record: logging.LogRecord) -> None:
        from tqdm import tqdm

        try:
            tqdm.write(self.format(record), file=self.stream)
        except Exception:  # logging must never take the run down
            self.handleError(record)


class _ConsoleFormat(logging.Formatter):
    """State changes as they are; every other record as `LEVEL name: message`."""

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.name == CONSOLE:
            return text
        return f"{record.levelname} {record.name}: {text}"


class _ConsoleFilter(logging.Filter):
    """At the default verbosity INFO records pass only from the console logger; warnings and errors always."""

    def filter(self, record: logging.LogRecord) -> bool:
        if _verbosity == 0 and record.levelno < logging.WARNING:
            return record.name == CONSOLE
        return True


def _level(verbosity: int) -> int:
    return {-1: logging.ERROR, 0: logging.INFO, 1: logging.INFO}.get(verbosity, logging.DEBUG)


def configure_console(verbosity: int = 0, stream=None) -> None:
    """Install (or replace) the console handler: -1 quiet (errors), 0 default, 1 verbose (INFO), 2 debug."""
    global _console, _verbosity
    _verbosity = max(-1, min(2, verbosity))
    if _console is not None:
        for name in PACKAGE_LOGGERS:
            logging.getLogger(name).removeHandler(_console)
    _console = _TqdmHandler(stream or sys.stderr)
    _console.setLevel(_level(_verbosity))
    _console.setFormatter(_ConsoleFormat())
    _console.addFilter(_ConsoleFilter())
    for name in PACKAGE_LOGGERS:
        logger = logging.getLogger(name)
        logger.addHandler(_console)
        logger.setLevel(min(_level(_verbosity), logging.INFO))


def quiet() -> bool:
    """True under -q: no progress bars either."""
    return _verbosity < 0


def _not_console(record: logging.LogRecord) -> bool:
    return record.name != CONSOLE


@contextlib.contextmanager
def run_log(path: Path, level: int = logging.INFO) -> Iterator[logging.Handler]:
    """Every package logger into the file at `path` (replaced) for the duration; levels restored after."""
    handler = logging.FileHandler(path, mode="w")
    handler.setFormatter(logging.Formatter(FILE_FORMAT))
    handler.setLevel(level)
    handler.addFilter(_not_console)
    loggers = [logging.getLogger(name) for name in PACKAGE_LOGGERS]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.addHandler(handler)
        if logger.getEffectiveLevel() > level:
            logger.setLevel(level)
    try:
        yield handler
    finally:
        for logger, previous in zip(loggers, levels):
            logger.removeHandler(handler)
            logger.setLevel(previous)
        handler.close()
