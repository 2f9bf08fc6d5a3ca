"""One module per mission state (executive.phases.base has the lifecycle); SHIPPED lists them in order."""

from __future__ import annotations

from executive.phases.abort import Abort
from executive.phases.acquire import Acquire
from executive.phases.base import Phase, TrackedPhase, groups_of
from executive.phases.blindland import BlindLand
from executive.phases.emergency import Emergency
from executive.phases.hover import Hover
from executive.phases.land import Land
from executive.phases.landed import Landed
from executive.phases.preflight import Preflight
from executive.phases.realign import Realign
from executive.phases.safethrust import SafeThrust
from executive.phases.takeoff import Takeoff
from executive.phases.waypoint import Waypoint

SHIPPED: tuple[type[Phase], ...] = (Preflight, Takeoff, Acquire, Hover, Waypoint, Realign, SafeThrust, Land,
                                    BlindLand, Landed, Abort, Emergency)

__all__ = ["Phase", "TrackedPhase", "SHIPPED", "groups_of"]
