"""Abort: the flight never started (preflight refused) or was refused at arming; motors off."""

from __future__ import annotations

from executive.phases.base import Phase
from executive.vocabulary import State


class Abort(Phase):
    state = State.ABORT
