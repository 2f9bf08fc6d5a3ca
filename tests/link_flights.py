"""The executive flying a mission on a protocol backend's emulator (shared by test_asctec and test_mavlink)."""

from __future__ import annotations

from estimators.base import TrackingQuality
from executive.assembly import make_estimator
from executive.assembly import executive_params, make_controller, waypoint_targets
from executive.tick import Executive
from hal.linkbackend import LinkBackend


def executive_on(mission, backend: LinkBackend, observers: list) -> Executive:
    """Wired as executive.flight.run_mission does, with the backend built by the test."""
    return Executive(backend, make_estimator(mission, backend), make_controller(mission), mission.vehicle,
                     executive_params(mission), waypoint_targets(mission), observers=observers)


def fly_and_kill_the_link_in_hover(mission, backend: LinkBackend) -> tuple[list, float | None]:
    """Fly the mission; at the first hover with a good pose, kill the emulated link end (the backend's kill
    fault). The step records and the kill time (None if the hover never came)."""
    killed_at: list[float] = []
    records: list = []

    def kill_when_hovering(record) -> None:
        records.append(record)
        if not killed_at and record.state == "flight_hover" and record.pose is not None \
                and record.pose.quality is TrackingQuality.GOOD:
            backend.inject_fault(backend.kill_fault)
            killed_at.append(record.t_s)

    ex = executive_on(mission, backend, [kill_when_hovering])
    try:
        ex.run(mission.max_time_s)
    finally:
        ex.estimator.close()
        backend.close()
    return records, killed_at[0] if killed_at else None


def assert_the_failsafe_lands_within_half_a_second(records: list, killed_at: float | None) -> None:
    assert killed_at is not None
    failsafe = [t for r in records for t in r.transitions if "link_lost" in t.reason]
    assert failsafe and failsafe[0].dest == "land"
    assert failsafe[0].t_s - killed_at <= 0.5
