"""Plugins (HAL backends, estimators, controllers) registered through entry points, loaded by name.

A plugin that brings a sub-command of its own registers a function `add_parser(subparsers)` under
the group ``executive.commands``, so the command line names no plugin either.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from importlib import metadata

GROUPS = {
    "backend": "executive.backends",
    "estimator": "executive.estimators",
    "controller": "executive.controllers",
}


class PluginError(LookupError):
    """A plugin name that is not registered, or a plugin that failed to import."""


@dataclass(frozen=True)
class PluginInfo:
    """One registered plugin: where it lives, what it says it is, and why it failed to load (if it did)."""

    kind: str
    name: str
    target: str
    description: str
    error: str | None


def _entry_points(kind: str) -> dict[str, metadata.EntryPoint]:
    if kind not in GROUPS:
        raise PluginError(f"unknown plugin kind {kind!r} (kinds: {', '.join(GROUPS)})")
    return {ep.name: ep for ep in metadata.entry_points(group=GROUPS[kind])}


def load(kind: str, name: str) -> type:
    """The plugin class registered as `name` for `kind`; PluginError with a one-line reason otherwise."""
    eps = _entry_points(kind)
    if name not in eps:
        available = ", ".join(sorted(eps)) or "none registered"
        raise PluginError(f"unknown {kind} {name!r} (available: {available})")
    try:
        return eps[name].load()
    except Exception as exc:  # a broken plugin must not take the executive down
        raise PluginError(f"{kind} {name!r} failed to load: {type(exc).__name__}: {exc}") from None


def listing() -> list[PluginInfo]:
    """Every registered plugin, loaded to read its description and to report load failures."""
    infos = []
    for kind in GROUPS:
        for name, ep in sorted(_entry_points(kind).items()):
            try:
                cls = ep.load()
                description, error = getattr(cls, "description", "") or "(no description)", None
            except Exception as exc:
                description, error = "", f"{type(exc).__name__}: {exc}"
            infos.append(PluginInfo(kind, name, ep.value, description, error))
    return infos


COMMANDS_GROUP = "executive.commands"


def add_command_parsers(subparsers: argparse._SubParsersAction) -> None:
    """Let every plugin registered under ``executive.commands`` add its sub-command; a broken one is skipped."""
    for ep in sorted(metadata.entry_points(group=COMMANDS_GROUP), key=lambda e: e.name):
        try:
            ep.load()(subparsers)
        except Exception as exc:  # a broken plugin must not take the command line down
            logging.getLogger("executive").warning("command plugin %r failed to load: %s: %s", ep.name,
                                                   type(exc).__name__, exc)
