"""Landed: on the ground, motors off; the flight is over."""

from __future__ import annotations

from executive.phases.base import Phase
from executive.vocabulary import State


class Landed(Phase):
    state = State.LANDED
