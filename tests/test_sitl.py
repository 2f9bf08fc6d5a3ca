"""Simulation in the loop: whole missions on the sim backend with the motion-capture estimator, fixed seeds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from executive.flight import run_mission
from tests.shipped import mocap_mission

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
PAPER_HOVER_RMS_M = (0.0289, 0.0302, 0.0186)  # paper Figure 12
PAPER_LOOP_RMS_M = (0.0995, 0.0748, 0.0423)  # paper Figure 16


def fly(name: str, estimator_params: dict | None = None, **plan):
    mission = mocap_mission(MISSIONS / name)
    if estimator_params:
        mission = dataclasses.replace(mission, estimator=dataclasses.replace(
            mission.estimator, params=dataclasses.replace(mission.estimator.params, **estimator_params)))
    if plan:
        mission = dataclasses.replace(mission, mission=dataclasses.replace(mission.mission, **plan))
    return run_mission(mission)


def entered(summary: dict) -> list[str]:
    return [state for _, state in summary["states"]]


def test_emav_takes_off_passes_the_window_and_lands():
    s = fly("emav_window.yaml").summary
    assert s["outcome"] == "landed", s["transitions"]
    assert s["window_passed"] is True
    assert entered(s)[:4] == ["preflight", "takeoff", "acquire", "flight_hover"]
    assert s["realign_count"] >= 3
    assert not any(e.startswith("crash") for _, e in s["events"])


def test_hover_60s_holds_the_papers_rms_or_better():
    """Disturbances: gusts 0.3 m/s std (1.5 s), mocap noise 2 mm, 80.6 ms delay, 10-40 Hz pose rate."""
    result = fly("hover_60s.yaml")
    s = result.summary
    assert s["outcome"] == "landed"
    for key in ("phases", "truth_phases"):
        hover = s[key]["flight_waypoint"]
        assert hover["samples"] > 900  # ~60 s of dwell
        for axis, paper in zip(("x_rms_m", "y_rms_m", "z_rms_m"), PAPER_HOVER_RMS_M):
            assert hover[axis] <= paper, (key, axis, hover[axis])


def test_rect_loop_completes_within_the_papers_rms():
    """With a rotational map drift of 0.5 deg/m for the realign stops to remove."""
    result = fly("rect_loop.yaml", estimator_params={"map_drift_deg_per_m": 0.5})
    s = result.summary
    assert s["outcome"] == "landed", s["transitions"]
    flown = [p for p in ("flight_waypoint", "flight_realign", "flight_hover") if p in s["phases"]]
    errors = [s["phases"][p] for p in flown]
    for axis, paper in zip(("x_rms_m", "y_rms_m", "z_rms_m"), PAPER_LOOP_RMS_M):
        n = sum(e["samples"] for e in errors)
        rms = np.sqrt(sum(e[axis] ** 2 * e["samples"] for e in errors) / n)
        assert rms <= paper, (axis, rms)
    truth = np.array([t.r_I for t in result.recorder.truth_at_pose])
    path = float(np.sum(np.linalg.norm(np.diff(truth, axis=0), axis=1)))
    assert path > 10.0
    extent = truth.max(axis=0) - truth.min(axis=0)
    assert extent[0] < 3.9 and extent[1] < 2.4
    assert s["realign_count"] >= 8


def test_a_tracking_loss_goes_through_safe_thrust_and_recovers():
    s = fly("hover_60s.yaml", estimator_params={"outages_s": ((25.0, 1.5),)}).summary
    states = entered(s)
    i = states.index("safethrust")
    assert states[i + 1] == "flight_hover"
    assert s["outcome"] == "landed"


def test_a_long_tracking_loss_ends_in_a_blind_landing_not_a_crash():
    s = fly("hover_60s.yaml", estimator_params={"outages_s": ((25.0, 60.0),)}).summary
    states = entered(s)
    assert states[-3:] == ["safethrust", "blindland", "landed"]
    assert s["outcome"] == "safe_landed"
    assert not any(e.startswith("crash") for _, e in s["events"])


def test_a_1_m_step_in_closed_loop_matches_the_design_within_15_percent():
    """Sim backend + mocap estimator (delay, jitter, noise; gusts off): a 1 m step in x from a settled hover.

    T90 within 15 % of the design. The overshoot lies between the design model's (no drag) and the same
    controller's on the design plant with the simulator's linear drag, each with 15 % to spare: the drag
    damps the step; a step from an unsettled integrator lands anywhere in between.
    """
    from executive.control.design import design_all

    mission = mocap_mission(MISSIONS / "hover_60s.yaml")
    calm = dataclasses.replace(mission.backend.params, wind=dataclasses.replace(mission.backend.params.wind,
                                                                                 gust_std_m_s=0.0))
    hover = mission.mission.waypoints[0]
    step = dataclasses.replace(hover, xy_m=(1.0, 0.0), dwell_s=6.0, acceptance_rms_m=0.03)
    start = dataclasses.replace(hover, dwell_s=6.0, acceptance_rms_m=0.02)  # the integrator settles first
    mission = dataclasses.replace(
        mission, backend=dataclasses.replace(mission.backend, params=calm),
        realign=dataclasses.replace(mission.realign, enabled=False),
        mission=dataclasses.replace(mission.mission, waypoints=(start, step), cruise_speed_m_s=0.0))
    result = run_mission(mission)
    records = result.recorder.records
    t_step = next(t.t_s for r in records for t in r.transitions
                  if t.dest == "flight_waypoint" and t.trigger == "reached")
    rows = [(r.t_s, x[0]) for r, x in zip(records, result.recorder.truth_at_step) if r.t_s >= t_step]
    t = np.array([a for a, _ in rows]) - t_step
    x = np.array([b for _, b in rows])
    x0 = x[0]
    t90 = float(t[np.argmax(x - x0 >= 0.9)])
    overshoot_pct = float((x.max() - x0 - 1.0) * 100.0)
    design = design_all(mission.vehicle, "default")["x"]
    damped = _overshoot_with_drag_pct(design, mission.vehicle.mass_kg, calm.physics.drag_n_s_m)
    assert t90 == pytest.approx(design.figures.t90_s, rel=0.15)
    assert 0.85 * damped <= overshoot_pct <= 1.15 * design.figures.overshoot_pct


def _overshoot_with_drag_pct(design, mass_kg: float, drag_n_s_m: float) -> float:
    """The design's controller on its own plant with a linear drag on the velocity: 1 m step overshoot."""
    import control as ct

    from executive.control.analysis import step_figures
    from executive.control.design import _closed_loop

    p = design.plant
    A = p.A_cont.copy()
    A[1, 1] = -drag_n_s_m / mass_kg
    discrete = ct.c2d(ct.ss(A, p.B_cont, np.eye(p.n_plant)[:1], 0.0), p.dt_s, method="zoh")
    F, G = p.F.copy(), p.G.copy()
    F[:p.n_plant, :p.n_plant], G[:p.n_plant] = discrete.A, discrete.B
    closed = _closed_loop(dataclasses.replace(p, F=F, G=G), design.A_c, design.B_c, design.C_c, design.D_c)
    return step_figures(closed, p.dt_s)["overshoot_pct"]