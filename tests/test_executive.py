"""The mission executive: every transition's guard (true and false) and effect, scripted PX4-style.

Each test advances the executive's clock by ticking, flips an input on the doubles, and asserts
the state, the command and the side effects.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from estimators.base import ScaleExcitation, TrackingQuality
from executive.failsafe import FLAG_ACTIONS, Action, FailsafePolicy, required_action
from executive.health import Geofence, HealthFlags
from executive.machine import TRANSITIONS, Row, live_transitions, mermaid
from executive.phases import SHIPPED, Phase, groups_of
from executive.vocabulary import State
from executive.params import HoverParams, RealignParams
from tests.doubles import Harness, RecordingController, VerticalWorld, waypoints
from hal.types import AttitudeCommand
from hal.vehicle import VehicleParams

HOVER = (0.0, 0.0, -1.0)


# -- preflight ---------------------------------------------------------------------------------------
def test_start_after_preflight_arms_and_calibrates_g():
    h = Harness()
    h.run_for(0.45)
    assert h.state == "preflight" and not h.backend.armed
    h.backend.specific_force_H = (0.0, 0.0, -9.79)
    h.run_for(0.1)
    assert h.state == "takeoff" and h.backend.armed
    assert h.ctx.g_cal == pytest.approx(9.81, abs=0.02)


@pytest.mark.parametrize("fault", ["link", "battery"])
def test_start_is_refused_without_link_or_with_a_low_battery(fault):
    h = Harness()
    if fault == "link":
        h.backend.connected = False
    else:
        h.backend.battery_v = 10.0
    h.run_for(0.6)
    assert h.state == "abort" and not h.backend.armed and h.ex.finished


# -- blind takeoff ----------------------------------------------------------------------------------
def test_takeoff_ramps_thrust_open_loop_at_level_attitude_until_tracking():
    h = Harness()
    h.run_for(0.55)
    assert h.state == "takeoff"
    h.run_for(1.0)
    thrusts = [c.thrust_n for c in h.backend.writes]
    assert all(b >= a for a, b in zip(thrusts, thrusts[1:])) and thrusts[-1] > thrusts[0]
    assert all(c.roll_rad == 0.0 and c.pitch_rad == 0.0 for c in h.backend.writes)
    assert h.state == "takeoff"  # guard false: no tracking yet
    h.track((0.1, 0.2, -0.2))
    h.tick(2)
    assert h.state != "takeoff"
    assert np.allclose(h.controller.resets[0][0], (0.1, 0.2, -0.2))  # effect: controller engaged at the pose


def test_takeoff_times_out_into_a_blind_landing():
    h = Harness()
    h.run_for(0.55)
    h.run_for(7.9)
    assert h.state == "takeoff"
    h.run_for(0.2)
    assert h.state == "blindland" and h.ctx.progress.degraded


# -- map acquire ------------------------------------------------------------------------------------
def test_map_ready_needs_metric_scale_and_then_hovers_at_takeoff_height():
    h = Harness()
    h.put("acquire")
    h.track((0.3, -0.2, -0.25))
    h.estimator.flags = frozenset({"no_metric_scale"})
    h.tick(3)
    assert h.state == "acquire"
    h.estimator.flags = frozenset()
    h.tick()
    assert h.state == "flight_hover"
    assert np.allclose(h.ctx.setpoint.target_r_I, (0.3, -0.2, -1.0))  # effect: climb to the takeoff height


def test_acquire_retries_then_gives_up_into_a_blind_landing():
    h = Harness()
    h.put("acquire")
    h.track((0.0, 0.0, -0.3))
    h.estimator.flags = frozenset({"no_metric_scale"})
    h.run_for(10.1)
    assert h.state == "acquire" and h.estimator.bootstrap_restarts == 1
    h.run_for(10.1)
    assert h.state == "acquire" and h.estimator.bootstrap_restarts == 2
    h.run_for(10.1)
    assert "blindland" in h.visited


# -- hover ------------------------------------------------------------------------------------------
def converge(h: Harness, at=HOVER, ticks: int = 31) -> None:
    h.track(at)
    h.tick(ticks)


def test_hover_converges_only_below_6_cm_rms_over_30_errors():
    h = Harness(wps=waypoints((1.0, 0.0, -1.0)))
    h.put("flight_hover")
    converge(h, at=(0.07, 0.0, -1.0))  # 7 cm off: not converged
    assert h.state == "flight_hover"
    h.track(HOVER)
    h.tick(7)  # RMS of 23 errors of 7 cm and 7 of 0 over the window of 30: 6.1 cm
    assert h.state == "flight_hover"
    h.tick(1)  # 22 and 8: 5.99 cm
    assert h.state == "flight_waypoint"
    assert np.allclose(h.ctx.setpoint.target_r_I, (1.0, 0.0, -1.0))  # effect: fly to the waypoint


def test_converged_hover_realigns_when_far_enough_travelled():
    h = Harness(wps=waypoints((1.0, 0.0, -1.0)))
    h.put("flight_hover")
    h.ctx.poses.distance_since_realign_m = 0.41
    converge(h)
    assert h.state == "flight_realign"


def test_converged_hover_lands_when_the_plan_is_done_and_stays_when_it_does_not_land():
    h = Harness()
    h.put("flight_hover")
    converge(h)
    assert h.state == "land"
    h = Harness(land_at_end=False)
    h.put("flight_hover")
    converge(h, ticks=60)
    assert h.state == "flight_hover"


def test_hover_thrust_is_recorded_for_safe_thrust_when_converged():
    h = Harness(land_at_end=False)
    h.put("flight_hover")
    h.controller.thrust_n = 12.3
    converge(h, ticks=40)
    assert h.ctx.thrust.hover_samples and h.ctx.thrust.mean_n() == pytest.approx(12.3)


# -- the scale excitation -----------------------------------------------------------------------------
def bobbing(h: Harness) -> Harness:
    """A converged hover whose estimator asks for a +-0.1 m, 0.5 Hz bob."""
    h.put("flight_hover")
    h.estimator.excitation = ScaleExcitation(0.1, 0.5)
    converge(h)
    return h


def test_a_converged_hover_bobs_its_reference_while_the_estimator_asks_for_a_scale_excitation():
    h = bobbing(Harness(wps=waypoints((1.0, 0.0, -1.0)), land_at_end=False))
    h.controller.refs.clear()
    samples = len(h.ctx.thrust.hover_samples)
    h.run_for(4.0)
    assert h.state == "flight_hover"  # guard false: no plan step while the estimator asks
    z = np.array([r[2] for r in h.controller.refs])
    assert z.min() == pytest.approx(-1.1, abs=0.002) and z.max() == pytest.approx(-0.9, abs=0.002)
    assert np.allclose(h.ctx.setpoint.r_I, HOVER)
    assert len(h.ctx.thrust.hover_samples) == samples  # no Eq. (7) samples: the thrust swings with the bob
    h.estimator.excitation = None
    h.run_for(1.0)  # the bob ends where the sinusoid crosses zero, then the hover converges anew
    assert h.state == "flight_hover" and np.allclose(h.ctx.setpoint.offset_I, 0.0)
    assert h.ctx.progress.excitation_s == pytest.approx(4.5, abs=0.6)
    converge(h)
    assert h.state == "flight_waypoint"


def test_the_bob_ends_without_a_step_in_the_reference():
    h = bobbing(Harness(land_at_end=False))
    h.run_for(0.6)
    h.estimator.excitation = None
    h.controller.refs.clear()
    h.run_for(1.5)
    z = np.array([r[2] for r in h.controller.refs]) + 1.0
    assert np.max(np.abs(np.diff(z))) < 0.016 and z[-1] == 0.0  # at most one tick's change of the sinusoid


def test_the_flights_excitation_budget_ends_the_bob_and_the_hover_goes_on():
    h = bobbing(Harness(hover=dataclasses.replace(HoverParams(), excitation_max_s=3.0)))
    h.run_for(3.6)
    assert h.ctx.progress.excitation_s >= 3.0 and h.ctx.setpoint.offset_I[2] == 0.0
    converge(h)
    assert h.state == "land"  # the estimator still asks: the budget is spent


def test_a_failsafe_ends_the_bob_at_once():
    h = bobbing(Harness(land_at_end=False))
    h.run_for(0.4)
    assert h.ctx.setpoint.offset_I[2] != 0.0
    h.lose()
    h.tick(3)
    assert h.state == "safethrust" and np.allclose(h.ctx.setpoint.offset_I, 0.0)


def test_no_bob_near_the_ground_or_when_the_estimator_raises():
    h = Harness()
    h.put("flight_hover", setpoint=(0.0, 0.0, -0.55))
    h.estimator.excitation = ScaleExcitation(0.1, 0.5)
    converge(h, at=(0.0, 0.0, -0.55))
    assert h.state == "land"  # guard false: the bob's bottom would be under 0.5 m
    h = Harness()
    h.put("flight_hover")
    h.estimator.scale_excitation = lambda: 1 / 0
    converge(h)
    assert h.state == "land"


def test_a_due_realign_comes_before_the_bob_and_returns_to_the_hover_for_it():
    h = Harness(wps=waypoints((1.0, 0.0, -1.0)))
    h.put("flight_hover")
    h.estimator.excitation = ScaleExcitation(0.1, 0.5)
    h.ctx.poses.distance_since_realign_m = 0.41
    converge(h)
    assert h.state == "flight_realign"
    converge(h)
    assert h.state == "flight_hover" and h.estimator.realign_calls == 1  # guard true: the estimator asks
    h.estimator.excitation = None
    h.put("flight_realign")
    converge(h)
    assert h.state == "flight_waypoint"  # guard false: on to the waypoint


# -- waypoints --------------------------------------------------------------------------------------
def test_waypoint_reached_below_10_cm_then_next_waypoint():
    h = Harness(wps=waypoints((1.0, 0.0, -1.0), (1.3, 0.0, -1.0)), realign=RealignParams(enabled=False))
    h.put("flight_waypoint", setpoint=(1.0, 0.0, -1.0))
    converge(h, at=(1.11, 0.0, -1.0))
    assert h.state == "flight_waypoint" and h.ctx.progress.waypoint_index == 0  # guard false: 11 cm
    converge(h, at=(1.05, 0.0, -1.0))
    assert h.state == "flight_waypoint" and h.ctx.progress.waypoint_index == 1
    assert np.allclose(h.ctx.setpoint.r_I, (1.3, 0.0, -1.0))


def test_the_setpoint_travels_along_the_leg_at_the_cruise_speed():
    h = Harness(wps=waypoints((2.0, 0.0, -1.0)), cruise_speed_m_s=0.5)
    h.put("flight_hover", setpoint=(0.0, 0.0, -1.0))
    converge(h, at=(0.0, 0.0, -1.0))
    assert h.state == "flight_waypoint"
    h.run_for(2.0)
    assert h.ctx.setpoint.r_I == pytest.approx([1.0, 0.0, -1.0], abs=0.03)
    h.track((1.9, 0.0, -1.0))
    h.run_for(1.0)
    assert h.state == "flight_waypoint"  # guard false: within 10 cm of the setpoint, but not arrived
    h.track((2.0, 0.0, -1.0))
    h.run_for(2.5)
    assert h.state == "flight_realign"  # 2 m travelled: realign before going on
    assert np.allclose(h.ctx.setpoint.r_I, (2.0, 0.0, -1.0))


def test_waypoint_dwell_holds_before_accepting():
    h = Harness(wps=waypoints((1.0, 0.0, -1.0), dwell_s=2.0))
    h.put("flight_waypoint", setpoint=(1.0, 0.0, -1.0))
    h.track((1.0, 0.0, -1.0))
    h.run_for(3.0)
    assert h.state == "flight_waypoint"
    h.run_for(1.2)
    assert h.state == "flight_hover" and h.ctx.progress.waypoint_index == 1  # last waypoint: hover


def test_reached_waypoint_realigns_when_due():
    h = Harness(wps=waypoints((1.0, 0.0, -1.0), (2.0, 0.0, -1.0)))
    h.put("flight_waypoint", setpoint=(1.0, 0.0, -1.0))
    h.ctx.poses.distance_since_realign_m = 1.0
    converge(h, at=(1.0, 0.0, -1.0))
    assert h.state == "flight_realign" and h.ctx.progress.waypoint_index == 1


def test_waypoint_timeout_lands():
    h = Harness(wps=waypoints((5.0, 0.0, -1.0)))
    h.put("flight_waypoint", setpoint=(5.0, 0.0, -1.0))
    h.track(HOVER)
    h.run_for(29.9)
    assert h.state == "flight_waypoint"
    h.run_for(0.2)
    assert h.state == "land" and h.ctx.progress.degraded


# -- realign ----------------------------------------------------------------------------------------
def test_realign_waits_for_level_hover_then_shifts_setpoint_and_controller():
    h = Harness(wps=waypoints((2.0, 0.0, -1.0)))
    h.put("flight_realign", setpoint=(1.0, 0.0, -1.0))
    h.estimator.realign_delta = np.array([0.02, -0.01, 0.0])
    converge(h, at=(1.08, 0.0, -1.0))
    assert h.state == "flight_realign" and h.estimator.realign_calls == 0
    converge(h, at=(1.0, 0.0, -1.0))
    assert h.estimator.realign_calls == 1 and h.ctx.progress.realign_count == 1
    assert np.allclose(h.controller.shifts[0], (0.02, -0.01, 0.0))
    assert h.state == "flight_waypoint" and np.allclose(h.ctx.setpoint.r_I, (2.0, 0.0, -1.0))
    assert h.ctx.poses.distance_since_realign_m < 0.1


def test_realign_without_waypoints_left_returns_to_hover():
    h = Harness()
    h.put("flight_realign")
    converge(h)
    assert h.state in ("flight_hover", "land")
    assert h.estimator.realign_calls == 1


def test_realign_retries_from_a_hover_when_never_level_then_lands_rather_than_fly_on_off_gravity():
    """A realign skipped after a delay spike let the EMAV flight go on to the window on a tilted map and crash."""
    h = Harness(wps=waypoints((3.0, 0.0, -1.0)), land_at_end=False)
    h.ctx.poses.distance_since_realign_m = 1.0
    h.put("flight_realign")
    h.track((0.1, 0.0, -1.0))  # never within 6 cm
    h.run_for(6.2)
    assert h.state == "flight_hover" and h.estimator.realign_calls == 0 and h.ctx.progress.realign_attempts == 1
    h.put("flight_realign")
    h.run_for(6.2)
    assert h.ctx.progress.realign_attempts == 2
    h.put("flight_realign")
    h.run_for(6.2)
    assert h.state == "land" and h.ctx.progress.degraded and "flight_waypoint" not in h.visited


# -- failsafe-driven transitions ---------------------------------------------------------------------
def test_poor_tracking_holds_position_during_a_waypoint():
    h = Harness(wps=waypoints((2.0, 0.0, -1.0)))
    h.put("flight_waypoint", setpoint=(2.0, 0.0, -1.0))
    h.track((1.2, 0.0, -1.0), TrackingQuality.POOR)
    h.tick(2)
    assert h.state == "flight_hover" and np.allclose(h.ctx.setpoint.r_I, (1.2, 0.0, -1.0))


def test_lost_tracking_goes_to_safe_thrust_at_the_mean_hover_thrust():
    h = Harness(land_at_end=False)
    h.put("flight_hover")
    h.controller.thrust_n = 12.0
    converge(h, ticks=40)
    h.lose()
    h.tick(2)
    assert h.state == "safethrust" and not h.ctx.progress.degraded  # a recovery would finish the mission normally
    last = h.backend.writes[-1]
    assert (last.roll_rad, last.pitch_rad, last.yaw_rate_rad_s) == (0.0, 0.0, 0.0)
    assert last.thrust_n == pytest.approx(12.0)  # Eq. (7)


def test_safe_thrust_recovers_to_hover_when_tracking_returns():
    h = Harness(land_at_end=False)
    h.put("safethrust")
    h.lose()
    h.run_for(1.0)
    assert h.state == "safethrust"  # guard false: still lost
    h.track((0.4, 0.1, -1.1))
    h.run_for(0.7)  # hysteresis: the policy relaxes after 0.5 s clear
    assert h.state == "flight_hover"
    assert np.allclose(h.controller.resets[-1][0], (0.4, 0.1, -1.1))
    assert np.allclose(h.ctx.setpoint.r_I, (0.4, 0.1, -1.1))


def test_tracking_lost_twice_on_one_leg_lands_on_the_recovery_instead_of_flying_into_the_loss_again():
    """Campaign case 1012 (ptam, a texture-less stretch past EMAV's window): lost, recovered, retried the leg,
    lost again there, four times, each a blind coast nearer the wall, until the fourth hit it. Guard: the
    losses since the last waypoint was reached; the first recovery still resumes the mission."""
    h = Harness(wps=waypoints((3.0, 0.0, -1.0)))
    h.track((0.0, 0.0, -1.0))
    h.put("flight_waypoint")
    h.tick()
    for loss in (1, 2):
        h.lose()
        h.run_for(0.5)
        assert h.state == "safethrust" and h.ctx.progress.leg_losses == loss
        h.track((0.2 * loss, 0.0, -1.0))
        h.run_for(0.7)
        if loss == 1:
            assert h.state != "land" and not h.ctx.progress.degraded  # guard false: one loss is retried
    assert h.state == "land" and h.ctx.progress.degraded
    assert np.allclose(h.controller.resets[-1][0], (0.4, 0.0, -1.0))  # on the pose of the recovery
    from executive import rules
    rules.waypoint_done(h.ctx)
    assert h.ctx.progress.leg_losses == 0  # a reached waypoint starts a new leg
    h.ctx.progress.leg_losses = 1
    rules.hover_at_takeoff(h.ctx)
    assert h.ctx.progress.leg_losses == 0  # ...and a loss while acquiring the map is not the first leg's


def test_long_tracking_loss_ends_in_a_blind_landing():
    h = Harness()
    h.put("safethrust")
    h.lose()
    h.run_for(2.9)
    assert h.state == "safethrust"
    h.run_for(0.2)
    assert h.state == "blindland" and h.ctx.progress.degraded


def test_battery_low_lands_from_flight():
    h = Harness(land_at_end=False)
    h.put("flight_hover")
    h.track(HOVER)
    h.tick()
    h.backend.battery_v = 9.5  # a thrust peak sags the pack for 0.2 s: filtered, not a low battery
    h.run_for(0.2)
    h.backend.battery_v = 12.0
    h.run_for(1.0)
    assert h.state == "flight_hover"
    h.backend.battery_v = 10.5
    h.run_for(2.0)
    assert h.state == "flight_hover"
    h.run_for(2.0)  # the 2 s low-pass has come down below 10.8 V
    assert h.state == "land" and h.ctx.progress.degraded


def test_stale_pose_goes_to_safe_thrust():
    h = Harness(land_at_end=False)
    h.put("flight_hover")
    h.track(HOVER)
    h.tick()
    h.estimator.r_I = None  # silent: no pose at all from now on
    h.run_for(0.2)
    assert h.state == "flight_hover" or h.state == "safethrust"
    h.run_for(0.3)
    assert h.state == "safethrust"


def test_estimator_exception_is_a_flag_not_a_crash():
    h = Harness(land_at_end=False)
    h.put("flight_hover")
    h.estimator.raises = True
    record = h.tick()
    assert "estimator_exception" in record.flags and h.state == "safethrust"


def test_a_pose_the_estimator_flags_inconsistent_is_not_flown_on_and_a_run_of_them_goes_stale():
    """Fault case 1224: in a landing two POOR poses the estimator flagged inconsistent_motion jumped 5.6 cm in a
    frame; the LQG flew on them, pitched 0.74 rad and the blind landing that followed drifted out of the fence."""
    h = Harness(land_at_end=False)
    h.put("flight_hover")
    h.track(HOVER)
    h.tick(5)
    h.controller.measurements.clear()
    h.track((0.06, 0.0, -1.0), quality=TrackingQuality.POOR)
    h.estimator.flags = frozenset({"inconsistent_motion"})
    h.tick()
    assert not h.controller.measurements and np.allclose(h.ctx.poses.good.r_I, HOVER)  # effect: no measurement
    assert h.state == "flight_hover"
    h.run_for(0.5)
    assert h.state == "safethrust"  # guard: no pose to fly on for pose_stale_s
    h = Harness(land_at_end=False)
    h.put("flight_hover")
    h.track((0.06, 0.0, -1.0), quality=TrackingQuality.POOR)
    h.tick(5)
    assert len(h.controller.measurements) == 5  # a POOR pose without the flag is flown on with care


def test_pose_lost_high_during_landing_goes_blind():
    h = Harness()
    h.put("land")
    h.track((0.0, 0.0, -1.5))
    h.tick()
    h.estimator.r_I = None
    h.run_for(0.5)
    assert h.state == "blindland"


def test_tumbling_stops_the_motors_by_the_emergency_path_and_a_touchdown_by_the_normal_one():
    h = Harness()
    h.put("flight_hover")
    h.track(HOVER)
    h.backend.roll_rad = 1.3
    h.tick()
    assert h.state == "emergency" and not h.backend.armed and h.backend.emergency
    h = airborne(0.1)
    h.put("blindland")
    h.lose()
    fly_until_landed(h, 20.0)
    assert not h.backend.emergency  # the autopilot's landed check agrees: a normal disarm


def impact(h: Harness) -> None:
    """The ground stops the falling vehicle within one tick, then holds it up."""
    h.backend.specific_force_H = (0.0, 0.0, -9.81 - h.ctx.vertical.v_down_m_s / h.ex.dt_s)
    h.tick()
    h.backend.specific_force_H = (0.0, 0.0, -9.81)


def test_mission_time_limit_lands_on_the_pose_when_there_is_one():
    h = Harness(land_at_end=False)
    h.track(HOVER)
    entered = []
    h.ex.observers.append(lambda record: entered.extend(t.dest for t in record.transitions))
    h.ex.run(max_time_s=5.0)
    assert entered[:4] == ["takeoff", "acquire", "flight_hover", "land"]
    assert "blindland" not in entered and h.ctx.progress.degraded


def test_mission_time_limit_without_a_pose_lands_blind_and_never_cuts_the_motors_for_the_clock():
    h = Harness(land_at_end=False)
    h.put("safethrust")
    h.lose()
    h.ex.step(t_end_s=0.0)
    assert h.state == "blindland" and h.backend.armed
    h.backend.specific_force_H = (0.0, 0.0, -9.81 * 0.9)  # still in the air: the low thrust accelerates it down
    for _ in range(40):
        h.ex.step(t_end_s=0.0)
    assert h.state == "blindland" and h.backend.armed
    impact(h)
    for _ in range(40):
        h.ex.step(t_end_s=0.0)
    assert h.state == "landed" and not h.backend.armed


# -- operator commands ----------------------------------------------------------------------------
def test_operator_abort_lands_from_flight_and_lands_blind_from_safe_thrust():
    h = Harness(wps=waypoints((2.0, 0.0, -1.0)))
    h.put("flight_waypoint", setpoint=(2.0, 0.0, -1.0))
    h.track(HOVER)
    h.ex.operator("abort", "gcs")
    h.tick()
    assert h.state == "land" and h.ctx.progress.degraded
    h = Harness()
    h.put("safethrust")
    h.lose()
    h.ex.operator("abort")
    h.tick()
    assert h.state == "blindland"


def test_operator_pause_holds_until_resume():
    h = Harness(wps=waypoints((2.0, 0.0, -1.0), (3.0, 0.0, -1.0)))
    h.put("flight_waypoint", setpoint=(2.0, 0.0, -1.0))
    h.track((1.5, 0.0, -1.0))
    h.ex.operator("pause")
    h.tick()
    assert h.state == "flight_hover" and np.allclose(h.ctx.setpoint.target_r_I, (1.5, 0.0, -1.0))
    h.tick(60)
    assert h.state == "flight_hover"  # converged, but paused: no mission progress
    h.ex.operator("resume")
    h.tick(2)
    assert h.state == "flight_waypoint" and np.allclose(h.ctx.setpoint.target_r_I, (2.0, 0.0, -1.0))


def test_unknown_operator_commands_are_refused():
    with pytest.raises(ValueError, match="unknown operator command"):
        Harness().ex.operator("self_destruct")


# -- landing ------------------------------------------------------------------------------------------
def test_land_descends_at_the_set_rate_then_touches_down_on_the_imu():
    h = Harness()
    h.put("land", setpoint=(0.0, 0.0, -1.0))
    h.track((0.0, 0.0, -1.0))
    h.run_for(1.0)
    assert h.ctx.setpoint.r_I[2] == pytest.approx(-0.7, abs=0.02)  # 0.3 m/s down
    h.track((0.0, 0.0, -0.2))  # below the blind height: final descent on the vertical filter
    h.tick()
    h.lose()  # the camera is too close to the floor
    h.backend.specific_force_H = (0.0, 0.0, -9.81 * 0.9)  # in the air the low thrust accelerates it down...
    h.run_for(1.0)
    assert h.state == "land" and h.backend.armed  # ...so it is not on the ground
    impact(h)
    h.run_for(1.5)
    assert h.state == "landed" and not h.backend.armed
    assert not h.ctx.progress.degraded
    thrusts = [c.thrust_n / h.ctx.thrust.mean_n() for c in h.backend.writes[-30:]]
    assert max(thrusts) < 1.0  # the blind descent never commands the hover thrust


def test_a_vehicle_that_refuses_to_arm_aborts_without_a_crash():
    from hal.backend import HalError

    h = Harness()

    def refuse() -> None:
        raise HalError("motors locked by the safety switch")

    h.backend.arm = refuse
    h.run_for(0.7)
    assert h.state == "abort" and h.ex.finished and "refused to arm" in h.ctx.progress.refusal


def test_blind_landing_touchdown_disarms():
    h = Harness()
    h.put("blindland")
    h.backend.specific_force_H = (0.0, 0.0, -9.81)
    h.run_for(2.0)
    assert h.state == "landed" and not h.backend.armed


# -- failsafe policy -----------------------------------------------------------------------------------
def test_every_combination_of_flags_resolves_to_the_most_severe_action():
    names = HealthFlags.names()
    for bits in itertools.product((False, True), repeat=len(names)):
        flags = HealthFlags(**dict(zip(names, bits)))
        action, reasons = required_action(flags)
        raised = [n for n, b in zip(names, bits) if b]
        expected = max((FLAG_ACTIONS[n] for n in raised), default=Action.NONE)
        assert action == expected
        assert set(reasons) == {n for n in raised if FLAG_ACTIONS[n] == expected}
        assert all(FLAG_ACTIONS[n] <= action for n in raised)


def test_policy_escalates_at_once_and_relaxes_only_after_the_clear_time():
    policy = FailsafePolicy(clear_s=0.5)
    assert policy.update(0.0, HealthFlags(battery_low=True)).action is Action.LAND
    assert policy.update(0.1, HealthFlags(battery_low=True, estimator_lost=True)).action is Action.SAFE_THRUST
    assert policy.update(0.2, HealthFlags(battery_low=True)).action is Action.SAFE_THRUST
    assert policy.update(0.6, HealthFlags(battery_low=True)).action is Action.SAFE_THRUST
    decision = policy.update(0.71, HealthFlags(battery_low=True))
    assert decision.action is Action.LAND and decision.changed
    assert policy.update(0.8, HealthFlags(estimator_lost=True)).action is Action.SAFE_THRUST


# -- the machine itself -------------------------------------------------------------------------------
def test_the_graph_is_drawn_from_the_live_machine_and_covers_the_table():
    h = Harness()
    rows = live_transitions(h.ex.machine)
    expanded = sum(len(row.sources(groups_of(SHIPPED))) for row in TRANSITIONS)
    assert len(rows) == expanded
    text = mermaid(h.ex.machine)
    assert text.startswith("stateDiagram-v2") and "flight_hover --> flight_realign: converged [realign_due]" in text


def test_state_names_do_not_collide_with_the_nesting_separator():
    h = Harness()
    assert set(h.ex.machine.get_nested_state_names()) >= {
        "preflight", "takeoff", "acquire", "flight", "flight_hover", "flight_waypoint", "flight_realign",
        "safethrust", "land", "blindland", "landed", "abort", "emergency"}


# -- a new state is one new module -----------------------------------------------------------------------------
def _inspection_wanted(ctx) -> bool:
    return not ctx.params.land_at_end


class Inspect(Phase):
    """A toy state brought by this test alone: after a converged hover, hold 1 s for an inspection, then hover."""

    state = "inspect"
    airborne = tracked = True  # so the shipped failsafe rows apply here too
    rows = (Row("converged", State.HOVER, "inspect", guard=_inspection_wanted),
            Row("inspected", "inspect", State.HOVER))

    def enter(self, ctx) -> None:
        ctx.hold_here()

    def expects_tracking(self, ctx) -> bool:
        return True

    def step(self, ctx, batch, elapsed_s):
        command = ctx.control()
        if elapsed_s >= 1.0:
            ctx.fire("inspected", f"inspected for {elapsed_s:.1f} s")
        return command


def test_a_toy_phase_joins_the_machine_without_editing_any_other_module():
    h = Harness(phases=SHIPPED + (Inspect,), land_at_end=False)
    h.put("flight_hover")
    h.track(HOVER)
    while h.state == "flight_hover":
        h.tick()
    assert h.state == "inspect" and "inspect" in h.ex.machine.get_nested_state_names()
    entered, refs = h.ex.now_s, len(h.controller.refs)
    while h.state == "inspect":
        h.tick()
    assert h.ex.now_s - entered == pytest.approx(1.0)  # left on the tick 1 s after it entered
    assert len(h.controller.refs) - refs == 20  # the toy phase controlled on the pose every tick
    assert h.state == "flight_hover" and h.visited[-2:] == ["inspect", "flight_hover"]
    h.lose()
    h.put("inspect")
    h.tick(2)
    assert h.state == "safethrust"  # the shipped failsafe rows cover the toy state through its group


def test_without_the_toy_phase_a_converged_hover_with_nothing_left_stays():
    h = Harness(land_at_end=False)
    h.put("flight_hover")
    converge(h)
    assert h.state == "flight_hover" and "inspect" not in h.ex.machine.get_nested_state_names()


# -- fault behaviours (issue 13): the world decides, never the executive's own report ------------------------
MG = 1.2 * 9.81


def airborne(height_m: float = 1.0, params: dict | None = None, **world) -> Harness:
    """A harness over a vertical world, hovering at height_m on the hover thrust."""
    h = Harness(world=VerticalWorld(height_m=height_m, thrust_n=MG, **world), **(params or {}))
    h.ctx.thrust.hover_samples.extend([MG] * 40)
    h.ctx.vertical.x[0] = -height_m
    return h


def fly_until_landed(h: Harness, seconds: float) -> None:
    """Tick; the executive may say landed only with the world on the ground, motors then off."""
    for _ in range(int(round(seconds / h.ex.dt_s))):
        h.tick()
        if h.state == "landed":
            assert h.backend.world.on_ground, f"landed declared {h.backend.world.height_m:.2f} m up"
            assert not h.backend.armed
            return
    raise AssertionError(f"no touchdown in {seconds} s: {h.state} at {h.backend.world.height_m:.2f} m")


def test_a_link_drop_in_the_blind_landing_never_passes_for_a_touchdown():
    """Class 1: while the link is down no IMU arrives; the old detector fired one step after it came back."""
    h = airborne(1.0)
    h.put("blindland")
    h.lose()
    h.run_for(1.0)
    h.backend.connected = False
    h.run_for(2.0)
    h.backend.connected = True
    fly_until_landed(h, 20.0)
    assert h.backend.world.max_impact_m_s < 1.0


def test_a_landing_the_failsafe_asks_for_flies_on_a_pose_that_is_back_during_the_blind_landing():
    """Campaign (issue 12, rect_loop): the pose came back 0.6 m up in the blind landing, but outside the geofence:
    the policy asked for a landing (not all clear), so the blind descent went on drifting with the wind."""
    far = Geofence(x_m=(-1.0, 1.0), y_m=(-1.0, 1.0), max_height_m=3.0)
    h = airborne(0.8, {"geofence": far})
    h.put("blindland")
    h.lose()
    h.tick(5)
    h.track((0.5, -1.2, -0.8))  # back, beyond the fence
    record = h.tick()
    assert "geofence_breach" in record.flags and record.action == "LAND"
    assert h.state == "land"
    low = airborne(0.2, {"geofence": far})  # guard false: below blind_below_m the blind descent goes on
    low.put("blindland")
    low.lose()
    low.tick(5)
    low.track((0.5, -1.2, -0.2))
    low.tick(2)
    assert low.state in ("blindland", "landed")


def test_a_blind_descent_cannot_climb_on_an_accelerometer_bias_or_a_high_hover_estimate():
    """Class 2: with +0.3 m/s^2 of accelerometer bias and a hover estimate 2 % high the old descent climbed."""
    h = airborne(1.0, accel_bias_m_s2=0.3)
    h.ctx.thrust.hover_samples.clear()
    h.ctx.thrust.hover_samples.extend([1.02 * MG] * 40)
    h.put("blindland")
    h.lose()
    fly_until_landed(h, 30.0)
    world = h.backend.world
    assert world.max_height_m < 1.05 and world.max_impact_m_s < 1.0
    thrust_ratios = [c.thrust_n / (1.02 * MG) for c in h.backend.writes]
    assert max(thrust_ratios) < 1.0  # never the hover estimate or more


def test_a_blind_descent_keeps_its_ceiling_through_a_data_gap_so_it_can_brake_after_it():
    """Campaign cases 1030, 1072, 1200 (ptam, link drops of 2.0-2.5 s): while the link was down the filter's
    speed read 0, the ceiling fell to 0.9 of hover, and the descent the autopilot began meanwhile hit the
    ground at 1.03 m/s. A stale speed says nothing: the ceiling waits for fresh data."""
    from executive.descent import BlindDescent, DescentLimits
    d = BlindDescent(MG, 0.3, 1.0, DescentLimits(), height_m=1.0)
    for k in range(200):  # 2 s without fresh data, the speed stuck at 0
        d.update(0.01 * k, 0.0, fresh=False)
    assert d.ceiling_ratio == DescentLimits().ceiling_ratio
    thrust = d.update(2.01, 0.6)  # data again: descending at twice the rate
    assert thrust == pytest.approx(DescentLimits().ceiling_ratio * MG)
    for k in range(100):  # and a fresh speed that does not descend still lowers the ceiling
        d.update(2.02 + 0.01 * k, 0.0)
    assert d.ceiling_ratio < DescentLimits().ceiling_ratio - 0.04


def test_a_blind_landing_takes_a_metric_pose_that_comes_back():
    """Class 2: the blind descent ignored a good pose that was available."""
    h = airborne(1.0)
    h.put("blindland")
    h.lose()
    h.run_for(1.0)
    h.track((0.0, 0.0, -h.backend.world.height_m))
    h.run_for(1.0)
    assert h.state == "land" and "land" in h.visited


def test_on_the_ground_the_thrust_never_creeps_back_up_to_a_lift_off():
    """Class 3: a touchdown the detector missed let the integrated speed drift and the thrust creep up."""
    h = airborne(0.3, accel_bias_m_s2=-0.2, baro=False)
    h.put("blindland")
    h.lose()
    fly_until_landed(h, 30.0)
    assert not h.backend.world.left_ground_after_landing


def test_safe_thrust_brakes_the_velocity_at_the_loss_over_the_hover_trim():
    """Class 4: level-attitude safe thrust drifted on at the speed of the loss into the wall."""
    h = Harness(wps=waypoints((3.0, 0.0, -1.0)))
    h.put("flight_waypoint")
    for k in range(12):  # flying +x at 0.5 m/s
        h.track((0.5 * k * h.ex.dt_s, 0.0, -1.0))
        h.tick()
    h.ctx.thrust.hover_samples.clear()
    h.ctx.thrust._attitudes.clear()
    for _ in range(30):  # the hovers before held it at this attitude
        h.ctx.thrust.add_hover(AttitudeCommand(0.02, -0.01, 0.0, MG))
        h.ctx.thrust.add_holding(AttitudeCommand(0.02, -0.01, 0.0, MG))
    h.lose()
    h.run_for(0.4)
    assert h.state == "safethrust"
    braking = h.backend.writes[-1]
    assert braking.pitch_rad > -0.01 + 0.02  # nose up against +x, beyond the trim
    h.run_for(2.5)
    settled = h.backend.writes[-1]
    assert settled.roll_rad == pytest.approx(0.02, abs=1e-3) and settled.pitch_rad == pytest.approx(-0.01, abs=1e-3)


def test_the_trim_is_learnt_while_holding_a_setpoint_even_when_gusts_keep_the_hover_unconverged():
    """Campaign (issue 12, EMAV in gusts): the hover RMS stayed over the 6 cm gate, no trim sample came, and safe
    thrust flew level: the onboard trim error and the wind took the vehicle 0.5 m sideways into the wall."""
    h = Harness()
    h.controller.attitude_rad = (-0.012, 0.009)  # what holds this vehicle against its trim error and the wind
    h.put("flight_hover")
    for k in range(60):  # 3 s at the setpoint, 10 cm off on either side: RMS over the gate
        h.track((HOVER[0] + (0.1 if k % 2 else -0.1), HOVER[1], HOVER[2]))
        h.tick()
    assert not h.ctx.thrust.hover_samples
    assert h.ctx.thrust.trim_rad() == pytest.approx((-0.012, 0.009), abs=1e-9)
    h.lose()
    h.run_for(3.0)
    assert h.state == "safethrust"
    held = h.backend.writes[-1]
    assert (held.roll_rad, held.pitch_rad) == pytest.approx((-0.012, 0.009), abs=1e-3)


def test_a_landing_beside_a_wall_moves_off_it_before_it_descends():
    """Campaign (issue 12, EMAV): safe thrust stopped the vehicle 0.15-0.35 m from the window's wall, and the landing
    on the pose came straight down into the solid wall below the window."""
    from hal.world import Opening, Wall, World

    from executive.phases.land import Land

    wall = Wall((3.0, -2.0), (3.0, 2.0), openings=(Opening(2.0, 1.0, 1.0),))
    h = Harness()
    h.ctx.params = dataclasses.replace(h.ctx.params, world=World(walls=(wall,)))
    h.ctx.setpoint.cruise_speed_m_s = 0.5
    h.put("flight_hover", setpoint=(2.8, 0.0, -1.0))
    h.track((2.8, 0.0, -1.0))
    h.tick()
    h.put("land", setpoint=(2.8, 0.0, -1.0))
    Land().enter(h.ctx)
    h.tick()
    clear_x = 3.0 - wall.thickness_m / 2 - h.ctx.params.vehicle_radius_m - h.ctx.params.land.wall_margin_m
    assert h.ctx.setpoint.target_r_I == pytest.approx([clear_x, 0.0, -1.0])
    for _ in range(60):  # the setpoint goes out at cruise speed first, at the same height
        h.track((2.8, 0.0, -1.0))
        h.tick()
        if h.ctx.setpoint.target_r_I is None:
            break
        assert h.ctx.setpoint.r_I[2] == pytest.approx(-1.0)
    assert h.ctx.setpoint.r_I[0] == pytest.approx(clear_x)
    h.track((clear_x, 0.0, -1.0))
    h.tick(4)
    assert h.ctx.setpoint.r_I[2] > -1.0 and h.ctx.setpoint.r_I[0] == pytest.approx(clear_x)  # now it descends


def test_a_landing_place_is_inside_the_geofence_and_a_seen_breach_is_said_in_the_outcome():
    """Campaign case 797: the wind took the blind vehicle 5 cm out of the fence; it landed there and said
    safe_landed. Now the landing comes back in first, and the outcome says the fence was left."""
    from executive.summary import outcome

    h = Harness(geofence=Geofence(x_m=(-1.0, 4.5), y_m=(-1.0, 3.0), max_height_m=2.5))
    margin = h.ctx.params.vehicle_radius_m + h.ctx.params.land.wall_margin_m
    assert h.ctx.safe_place_xy(0.4, -1.05) == pytest.approx((0.4, -1.0 + margin))
    assert h.ctx.safe_place_xy(2.0, 1.0) == (2.0, 1.0)
    assert outcome("landed", True, False, fence_breached=True) == "left_geofence"
    assert outcome("landed", True, False) == "safe_landed" and outcome("landed", True, True, True) == "crashed"


def test_a_hold_on_a_poor_pose_lands_on_it_after_the_hold_timeout():
    """Class 8: a POOR pose held the vehicle for 220 s until the mission time limit started a blind landing."""
    h = Harness(wps=waypoints((1.0, 0.0, -1.0)))
    h.put("flight_waypoint")
    h.track(HOVER, TrackingQuality.POOR)
    h.run_for(9.5)
    assert h.state == "flight_hover"
    h.run_for(1.0)
    assert h.state == "land" and h.ctx.progress.degraded


def test_a_takeoff_without_tracking_climbs_no_higher_than_the_blind_hover_height():
    """Class 7: on low-detail ground the open-loop ramp kept climbing, to 5.5 m in a 2.5 m building."""
    h = Harness(world=VerticalWorld())
    h.lose()
    fly_until_landed(h, 30.0)
    world = h.backend.world
    assert 0.2 < world.max_height_m < h.ctx.params.takeoff.blind_hover_height_m + 0.15
    assert "blindland" in h.visited and world.max_impact_m_s < 1.0


class _Raising(RecordingController):
    def step(self, *args):
        raise RuntimeError("controller exploded")


class _NonFinite(RecordingController):
    def step(self, *args):
        return AttitudeCommand(0.0, 0.0, 0.0, float("inf"))


@pytest.mark.parametrize("controller", [_Raising, _NonFinite])
def test_a_controller_that_fails_hands_over_to_the_blind_landing_and_never_leaves_the_loop(controller):
    """Class 9: an exception in controller.step, or a non-finite command, ended the run armed in the air."""
    h = airborne(1.0)
    h.ex.controller = h.ctx.controller = controller()
    h.put("flight_hover")
    h.track(HOVER)
    h.tick()
    assert h.ctx.progress.controller_failed and h.backend.armed
    h.tick()
    assert h.state == "blindland"
    h.lose()
    fly_until_landed(h, 30.0)


def test_a_realign_that_raises_is_not_applied_and_the_flight_goes_on():
    """Class 9: an exception in estimator.realign ended the run."""
    h = Harness(wps=waypoints((1.0, 0.0, -1.0)))

    def explode():
        raise RuntimeError("realign exploded")

    h.estimator.realign = explode
    h.put("flight_realign")
    converge(h)
    assert h.state == "flight_waypoint" and h.ctx.progress.realign_count == 0


def test_a_phase_that_raises_fails_over_to_the_blind_landing():
    """Class 9: anything else a phase raises stays inside the tick."""
    h = airborne(1.0)
    h.put("flight_hover")
    h.track(HOVER)
    h.ctx.setpoint.r_I = None  # a broken setpoint: the hover phase raises
    h.tick()
    assert h.ctx.progress.executive_failed and h.backend.writes[-1].thrust_n == pytest.approx(MG)
    h.tick()
    assert h.state == "blindland"
    h.lose()
    fly_until_landed(h, 30.0)


def test_poses_later_than_the_controller_can_take_are_not_flown_on():
    """Pose delay spikes of 0.25-0.3 s (issue 12's campaign) made the loop oscillate by 0.2 m and more, and 0.225 s
    on a leg rang at 0.8 rad of pitch into the window: past max_pose_latency_s, safe thrust with a hold on the
    late poses instead."""
    h = Harness()
    h.put("flight_hover")
    h.track(HOVER)
    h.estimator.latency_s = 0.12
    h.tick(3)
    assert h.state == "flight_hover"
    h.estimator.latency_s = 0.2
    h.tick(2)
    assert h.state == "safethrust" and "pose_late" in h.tick().flags
    for k in range(20):  # the late poses show the vehicle drifting off along +x: held back to where they began
        h.track((0.02 * k, 0.0, -1.0))
        h.tick()
    assert h.backend.writes[-1].pitch_rad > 0.02  # nose up: accelerating back along -x


def test_the_hold_on_late_poses_carries_them_forward_over_the_accelerations_commanded_since():
    """A pose 0.3 s late shows the speed of 0.3 s ago; the hold brakes on the speed now (a Smith predictor), so
    the delay does not ring the loop: a second command after braking at the limit sees the braking."""
    from executive.coast import InertialCoast

    vehicle = VehicleParams()
    coast = InertialCoast(np.zeros(3), (0.0, 0.0), 0.0, vehicle, 0.8, 0.14)
    v_late = np.array([0.5, 0.0, 0.0])
    first = coast.command(10.0, MG, (np.array([2.0, 0.0, -1.0]), v_late, 9.7))
    assert coast.v_xy[0] == pytest.approx(0.5)  # nothing commanded after 9.7 s: the speed then is the speed now
    brake = InertialCoast.HOLD_KP_PER_S2 * 0.5 * 0.3 + InertialCoast.HOLD_KV_PER_S * 0.5  # 0.15 m past the hold
    assert first.pitch_rad == pytest.approx(math.atan(brake / vehicle.g_m_s2), abs=1e-3)  # nose up against +x
    coast.command(10.3, MG, (np.array([2.15, 0.0, -1.0]), v_late, 10.0))
    assert coast.v_xy[0] == pytest.approx(0.5 - brake * 0.3, abs=1e-9)  # braked for 0.3 s since that capture


def test_a_touchdown_is_found_even_when_the_vertical_speed_estimate_has_drifted():
    """Class 10: on a backend without a barometer a wrong accelerometer bias kept the speed estimate 'descending'
    on the ground; the thrust stayed up and touchdown came 14-26 s late (or never)."""
    h = airborne(0.2, baro=False)
    h.put("blindland")
    h.lose()
    h.ctx.vertical.x[2] = -0.3  # the filter's bias is off: on the ground it reads a steady descent
    fly_until_landed(h, 20.0)
    assert h.ex.now_s < 10.0 and not h.backend.world.left_ground_after_landing


def test_while_the_link_is_down_the_controller_is_held_and_starts_again_from_the_pose():
    """Campaign finding: during a link drop the controller integrated errors the vehicle never saw and the land
    setpoint ran on down; when the link came back the command was a 38 deg tilt."""
    h = Harness(wps=waypoints((3.0, 0.0, -1.0)))
    h.put("flight_waypoint", setpoint=(1.0, 0.0, -1.0))
    h.track((1.0, 0.0, -1.0))
    h.tick(3)
    h.backend.connected = False
    h.run_for(1.0)
    assert h.controller.holds == [True] and h.state == "land"
    h.track((1.4, 0.1, -1.0))  # the vehicle coasted on while the link was down
    h.backend.connected = True
    h.tick()
    assert h.controller.holds == [True, False]
    assert np.allclose(h.controller.resyncs[-1][0], (1.4, 0.1, -1.0))
    assert np.allclose(h.ctx.setpoint.r_I, (1.4, 0.1, -1.0), atol=0.02)


@pytest.mark.parametrize("roll_rad", [float("nan"), float("inf"), -float("inf")])
def test_a_non_finite_attitude_is_no_attitude_neither_level_nor_tumbling(roll_rad):
    """A backend that lets a NaN or infinite roll through: no disarm (that would cut the motors on a bad
    number), no exception in the tick; the health check reads it as no attitude this step."""
    from executive.health import attitude_tilt

    assert attitude_tilt(None) is None and attitude_tilt(_attitude(roll_rad)) is None
    assert attitude_tilt(_attitude(0.3)) == pytest.approx(0.3)
    h = Harness()
    h.put("flight_hover")
    h.track(HOVER)
    h.backend.roll_rad = roll_rad
    h.tick(5)
    assert h.state == "flight_hover" and h.backend.armed and not h.ctx.flags.attitude_excessive
    h.backend.roll_rad = 1.3  # a real tumble still disarms
    h.tick()
    assert h.state == "emergency" and not h.backend.armed


def _attitude(roll_rad: float):
    from hal.types import AttitudeEstimate

    return AttitudeEstimate(0.0, roll_rad, 0.0, 0.0)


def test_a_step_of_the_barometers_zero_is_not_read_as_a_climb():
    """Issue 18's emulators once switched between two barometers 10 m apart: the takeoff read it as a climb."""
    h = Harness(world=VerticalWorld())
    h.lose()
    h.run_for(1.5)
    h.backend.world.baro_offset_m += 10.0
    h.run_for(1.0)
    assert abs(h.ctx.vertical.height_m - h.backend.world.height_m) < 0.2


def test_the_liftoff_tilt_is_the_gyro_from_the_pad_minus_the_onboard_attitude():
    """On the pad level (the onboard attitude off by its trim); in the air the gyro sees the body tilt to it."""
    from executive.liftoff_tilt import LiftoffTilt
    from hal.types import AttitudeEstimate, ImuSample, LinkHealth, SensorBatch
    trim = (0.010, -0.008)

    def batch(t, gyro, body):
        imu = tuple(ImuSample(t - 0.05 + 0.005 * k, (0.0, 0.0, -9.81), gyro) for k in range(1, 11))
        return SensorBatch(t, imu, (), AttitudeEstimate(t, body[0] - trim[0], body[1] - trim[1], 0.0), None,
                           LinkHealth(True, t), True)

    tilt = LiftoffTilt()
    for k in range(10):
        tilt.at_rest(batch(0.05 * (k + 1), (0.001, 0.0, 0.0), (0.0, 0.0)))  # a gyro bias of 1 mrad/s
    assert tilt.tilt_rad(0.5) is None  # no flight data yet
    t, body = 0.5, np.zeros(2)
    for k in range(40):  # lift-off: the body rolls and pitches to the trim in 0.5 s, then holds it for 1.5 s
        rate = np.array(trim) / 0.5 if k < 10 else np.zeros(2)
        t += 0.05
        body = body + rate * 0.05
        tilt.update(batch(t, (rate[0] + 0.001, rate[1], 0.0), body))
    assert tilt.tilt_rad(t) == pytest.approx(trim, abs=5e-4)
    assert tilt.tilt_rad(t + 60.0) is None  # the gyro is not trusted for ever
    gap = batch(t + 0.5, (0.0, 0.0, 0.0), trim)  # a link drop: the rotation over it is unknown
    tilt.update(gap)
    assert tilt.tilt_rad(t + 0.5) is None
    faulty = LiftoffTilt()  # a gyro bias step in the blind takeoff: a tilt no trim can be is not commanded
    faulty.at_rest(batch(0.05, (0.0, 0.0, 0.0), (0.0, 0.0)))
    t = 0.05
    for k in range(40):
        t += 0.05
        faulty.update(batch(t, (0.03, 0.0, 0.0), (0.0, 0.0)))
    assert faulty.tilt_rad(t) is None


def test_the_pads_offset_is_the_rest_gravity_minus_the_mean_onboard_attitude():
    """The pad's dead reckoning starts with body minus onboard (roll, pitch) from the rest: the body from the
    resting accelerometer, the onboard attitude the mean of the rest's (one reading is off by its noise: 9 mrad in
    the sim, 0.09 m/s^2 of false acceleration). A tilt larger than a trim error can be is not used."""
    from executive.liftoff_tilt import LiftoffTilt
    from hal.types import AttitudeEstimate, ImuSample, LinkHealth, SensorBatch
    trim, rng = (0.010, -0.008), np.random.default_rng(0)

    def batch(t, trim_rad):
        imu = tuple(ImuSample(t - 0.05 + 0.005 * k, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)) for k in range(1, 11))
        noise = rng.normal(0.0, 0.009, 3)
        return SensorBatch(t, imu, (), AttitudeEstimate(t, -trim_rad[0] + noise[0], -trim_rad[1] + noise[1],
                                                        0.3 + noise[2]), None, LinkHealth(True, t), True)

    tilt = LiftoffTilt()
    assert tilt.pad_offset_rad() is None
    for k in range(40):
        tilt.at_rest(batch(0.05 * (k + 1), trim))
    np.testing.assert_allclose(tilt.pad_offset_rad(), trim, atol=0.004)
    assert tilt.rest_yaw_rad == pytest.approx(0.3, abs=0.004)
    crooked = LiftoffTilt()
    crooked.at_rest(batch(0.05, (0.05, 0.0)))
    assert crooked.pad_offset_rad() is None


def test_a_blind_takeoff_climbs_level_then_glides_on_the_pads_dead_reckoning_and_lands_near_the_pad():
    """The ramp and the climb fly level: the drift of the autopilot's trim error gives the bootstrap its first
    baseline (with the tilt commanded away 26 of 300 fault-campaign flights never tracked, against 7). Level for
    the whole blind takeoff, though, the trim error and gusts of 0.3 m/s drifted fault case 1239 4.1 m in 11 s and
    out of the fence (a flyaway reported as safe_landed). On top of the climb the vehicle now glides, on dead
    reckoning from the pad, between where it is and a place 0.6 m towards the middle of the fence (a baseline a
    hover has not), and the blind landing after the timeout holds there: it lands within 1.5 m of the pad."""
    from executive.phases.takeoff import EXCURSION_M
    from executive.tick import Executive
    from hal.sim.backend import SimBackend
    from hal.simparams import SimParams, WindParams
    from tests.doubles import ScriptedEstimator, default_params
    fence = Geofence(x_m=(-1.0, 4.5), y_m=(-1.0, 3.0), max_height_m=2.5)
    for seed in (1, 2, 3):
        sim = SimBackend(SimParams(wind=WindParams(gust_std_m_s=0.3)), seed=seed)
        params = default_params(geofence=fence)
        ex = Executive(sim, ScriptedEstimator(), RecordingController(), VehicleParams(), params, [])
        truth = sim.evaluation_channel()
        level_while_climbing, path = [], []
        while ex.now_s < 25.0 and ex.state != "landed":
            state, height = ex.state, truth.latest().height_m
            record = ex.tick()
            path.append(truth.latest().r_I[:2].copy())
            if state == "takeoff" and record.command is not None and height < 0.3:
                level_while_climbing.append((record.command.roll_rad, record.command.pitch_rad) == (0.0, 0.0))
        assert ex.state == "landed" and truth.latest().on_ground and not truth.latest().crashed
        assert level_while_climbing and all(level_while_climbing)
        path = np.array(path)
        end = path[-1]
        # level all the way: 2-4 m; the glide: 1.12 m at most (seed 1; 0.81 m on the ideal IMU, without the
        # realistic one's 3e-3 m/s^3/sqrt(Hz) accelerometer walk and vibration)
        assert float(np.linalg.norm(end)) < 1.5, (seed, end)
        towards = np.array([1.75, 1.0]) / np.linalg.norm([1.75, 1.0])
        reach = float(np.max(path @ towards))
        assert 0.5 * EXCURSION_M < reach < EXCURSION_M + 0.5, (seed, reach)  # the glide went towards the middle
    sim = SimBackend(SimParams(wind=WindParams(gust_std_m_s=0.3)), seed=1)
    estimator = ScriptedEstimator()
    ex = Executive(sim, estimator, RecordingController(), VehicleParams(), default_params(geofence=fence), [])
    while ex.now_s < 6.0:
        ex.tick()
    assert ex.state == "takeoff" and ex.ctx.coast is not None and ex.ctx.ins.dead_reckoning  # gliding
    estimator.r_I, estimator.quality = sim.evaluation_channel().latest().r_I.copy(), TrackingQuality.GOOD
    ex.tick(), ex.tick()
    assert ex.state != "takeoff" and ex.ctx.coast is None and not ex.ctx.ins.dead_reckoning  # on the poses


def test_dead_reckoning_takes_each_imu_sample_with_the_attitude_at_its_time():
    """Campaign case 1012: a coast began in the pitch-down after a hard brake (0.18 to 0.04 rad in 0.5 s); with
    the newest attitude of each 50 ms batch for all its samples the dead reckoning missed 0.13 m/s of the brake,
    believed it drifted away from the window's wall and flew into it. Each sample now takes the attitude
    interpolated to its time: the velocity after the pitch-down is the true one within 1 cm/s."""
    from executive.ins import HorizontalIns
    from hal.frames import R_IH as euler_to_R
    from hal.types import AttitudeEstimate, ImuSample, LinkHealth, SensorBatch
    g = 9.81

    def pitch(t):  # brake and release: up to 0.18 rad over 0.15 s, back to 0.04 over 0.5 s
        return 0.18 * min(t / 0.15, 1.0) if t < 0.15 else 0.18 - 0.14 * min((t - 0.15) / 0.5, 1.0)

    def a_x(t):  # level flight: thrust along -z_H holds the height, the tilt accelerates
        return -g * math.tan(pitch(t))

    def batch(t):
        imu = []
        for k in range(1, 11):
            ts = t - 0.05 + 0.005 * k
            R = euler_to_R(0.0, pitch(ts), 0.0)
            imu.append(ImuSample(ts, tuple(R.T @ np.array([a_x(ts), 0.0, -g])), (0.0, 0.0, 0.0)))
        return SensorBatch(t, tuple(imu), (), AttitudeEstimate(t, 0.0, pitch(t), 0.0), None, LinkHealth(True, t), True)

    ins = HorizontalIns(g)
    ins.samples(batch(0.15))  # the batch before the coast: its attitude is the interpolation's start
    ins.start(np.zeros(2), np.zeros(2), 0.15)
    t = 0.15
    while t < 0.8 - 1e-9:
        t += 0.05
        ins.propagate(ins.samples(batch(t)), t)
    ts = np.linspace(0.15, 0.8, 6501)
    v_true = float(np.sum([a_x(x) for x in ts[1:]]) * (ts[1] - ts[0]))
    assert abs(float(ins.v_xy[0]) - v_true) < 0.01, (ins.v_xy, v_true)


def test_a_coast_starts_from_the_last_good_pose_with_the_accelerations_flown_since():
    """Campaign case 1012: the poses went POOR passing EMAV's window, the hold braked hard for 0.2 s, then tracking
    was lost; the coast took the poses' cruise speed (0.44 m/s, from before the brake) as its start, believed the
    vehicle drifted away from the wall behind it and flew into it. The start now replays the accelerations
    recorded since the last good pose: after a 0.3 s brake of 1.5 m/s^2 from 0.45 m/s it starts at rest."""
    from executive.ins import HorizontalIns
    from hal.types import AttitudeEstimate, ImuSample, LinkHealth, SensorBatch
    g = 9.81

    def batch(t, a_x):
        imu = tuple(ImuSample(t - 0.05 + 0.005 * k, (a_x, 0.0, -g), (0.0, 0.0, 0.0)) for k in range(1, 11))
        return SensorBatch(t, imu, (), AttitudeEstimate(t, 0.0, 0.0, 0.0), None, LinkHealth(True, t), True)

    ins, t = HorizontalIns(g), 0.0
    for _ in range(160):  # cruising at a steady 0.45 m/s with good poses
        t += 0.05
        b = batch(t, 0.0)
        ins.learn(b, ins.samples(b), (0.0, 0.0, 0.0), (t - 0.3, np.array([0.45, 0.0, 0.0])))
    assert ins.ready and np.allclose(ins.bias_I, 0.0, atol=1e-6)
    t_good, x_good = t, 2.0
    for _ in range(6):  # the brake on POOR poses: the accelerations are recorded, no pose teaches anything
        t += 0.05
        b = batch(t, -1.5)
        ins.learn(b, ins.samples(b), None, None)
    ins.start(np.array([x_good, 0.0]), np.array([0.45, 0.0]), t_good, t_good - 0.3, t)
    assert ins.v_xy == pytest.approx((0.0, 0.0), abs=1e-6)
    assert ins.r_xy[0] == pytest.approx(x_good + 0.45 * 0.3 - 0.5 * 1.5 * 0.3 ** 2, abs=1e-3)
    ins.propagate(ins.samples(batch(t + 0.05, 0.0)), t + 0.05)  # the coast goes on from there, once
    assert ins.v_xy == pytest.approx((0.0, 0.0), abs=1e-6)


def test_horizontal_dead_reckoning_learns_the_attitude_offset_and_bias_and_follows_a_drift():
    """Campaign cases 1002 and 797: blind for 6 s in gusts, the vehicle drifted 1.1 m out of the fence while the
    brake's model said it held still. The drag that carries it is a force the accelerometer feels: rotated with
    the onboard attitude plus the offset learnt against the poses (trim 0.75 deg, yaw reference 0.1 rad off),
    its bias (0.05 m/s^2) learnt against the poses' velocity, it follows a 0.1 m/s^2 drift over 5 s."""
    from executive.ins import HorizontalIns
    from hal.frames import R_IH as euler_to_R
    from hal.types import AttitudeEstimate, ImuSample, LinkHealth, SensorBatch
    g, trim, yaw = 9.81, (0.010, -0.008), 0.3
    R_true = euler_to_R(trim[0], trim[1], yaw)
    bias_H = np.array([0.05, 0.0, 0.0])
    body = (trim[0], trim[1], yaw)

    def batch(t, a_I):
        f_H = R_true.T @ (np.asarray(a_I, float) - np.array([0.0, 0.0, g])) + bias_H
        imu = tuple(ImuSample(t - 0.05 + 0.005 * k, tuple(f_H), (0.0, 0.0, 0.0)) for k in range(1, 11))
        return SensorBatch(t, imu, (), AttitudeEstimate(t, 0.0, 0.0, yaw - 0.1), None, LinkHealth(True, t), True)

    ins = HorizontalIns(g)
    t = 0.0
    for _ in range(160):  # 8 s of hover with good poses
        t += 0.05
        b = batch(t, (0.0, 0.0, 0.0))
        ins.learn(b, ins.samples(b), body, (t - 0.3, np.zeros(3)))
    assert ins.ready
    assert np.allclose(ins.offset_rad, trim, atol=1e-4) and ins.yaw_offset_rad == pytest.approx(0.1, abs=1e-4)
    assert np.allclose(ins.bias_I, (R_true @ bias_H)[:2], atol=0.005)
    ins.start(np.zeros(2), np.zeros(2), t)
    t0 = t
    for _ in range(100):  # 5 s drifting at 0.1 m/s^2 along x
        t += 0.05
        ins.propagate(ins.samples(batch(t, (0.1, 0.0, 0.0))), t)
    assert ins.v_xy == pytest.approx((0.1 * (t - t0), 0.0), abs=0.03)
    assert ins.r_xy == pytest.approx((0.05 * (t - t0) ** 2, 0.0), abs=0.1)
    ins.samples(batch(t + 0.5, (0.0, 0.0, 0.0)))  # a data gap: the motion over it is unknown
    assert not ins.dead_reckoning
    moving = HorizontalIns(g)  # case 1097: wrong GOOD attitudes over a texture-less pad taught a moving offset
    t = 0.0
    for k in range(160):
        t += 0.05
        b = batch(t, (0.0, 0.0, 0.0))
        wrong = (trim[0] + (0.1 * (k - 130) / 30 if k > 130 else 0.0), trim[1], yaw)
        moving.learn(b, moving.samples(b), wrong, (t - 0.3, np.zeros(3)))
        if k == 130:
            assert moving.ready
    assert not moving.ready  # the offset moved 4 mrad and more within 5 s: the hold stays on the brake's model
    jumped = HorizontalIns(g)  # case 1138: a pose that jumped at a recovery faked a velocity change
    t = 0.0
    for k in range(200):
        t += 0.05
        b = batch(t, (0.0, 0.0, 0.0))
        v = np.array([1.0, 0.0, 0.0]) if k >= 190 else np.zeros(3)  # the last 0.5 s: a velocity the poses faked
        jumped.learn(b, jumped.samples(b), body, (t - 0.3, v))
    assert np.allclose(jumped.bias_I, (R_true @ bias_H)[:2], atol=0.005)
