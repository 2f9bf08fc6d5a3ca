"""Emergency: the motors were cut in the air (the vehicle was tumbling, or the time limit ran out)."""

from __future__ import annotations

from executive.phases.base import Phase
from executive.vocabulary import State


class Emergency(Phase):
    state = State.EMERGENCY
