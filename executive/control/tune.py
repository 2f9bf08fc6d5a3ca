"""Offline search of the profile weights stored in profiles.py (run: python -m executive.control.tune PROFILE).

`paper`: least squares on the paper's four figures (PM 27.7 deg, GM 5.5 dB, T90 1 s, 20 % overshoot) with
penalties keeping the non-delay closed-loop poles within 1-32 rad/s and damped >= 0.5 (Figure 7), over
log10 of (q_position, q_velocity, q_integral, q_ltr) and the logit of the set-point weight b. With b = 1
the LQR alone cannot give 20 % overshoot at T90 = 1 s without a regulator pole below 1 rad/s.
`default`, feedback: z maximises its gain crossover subject to PM >= 50 deg, |GM| >= 7.5 dB both ways, a noise
gain max |K_y S| <= 100 N/m (the thrust must not jitter), poles >= 0.5 rad/s damped >= 0.5, log10 weights in
[0, 5] and q <= 1e4. x, y are set by hand in profiles.py for disturbance rejection (gusts); the search here,
minimising the deviation after a 1 N force step under the hand-set's own margins and noise gain (PM >= 46.5 deg,
|GM| >= 6.1 dB, <= 455 N/m, damping >= 0.48, log10 weights in [-2, 5]), checks that it is on the optimum.
`default`, reference: minimises the peak force of a 1 m step subject to T90 <= 0.95 s and overshoot <= 5 % on
the design model (the nominal step of model following does not depend on the feedback).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
from scipy.optimize import minimize

from executive.control.design import axis_plant, reference_force_limits, synthesize
from executive.control.errors import ControlDesignError
from executive.control.profiles import DEFAULT, AxisWeights, ReferenceShaping
from hal.vehicle import VehicleParams

SEARCH_POINTS = 1200
BIG = 1e6


def _axis_weights(params: np.ndarray) -> AxisWeights:
    """Weights from log10 (q_position, q_velocity, q_integral, q_ltr) and optionally logit(setpoint_weight)."""
    qp, qv, qi, q = (10.0 ** np.asarray(params[:4])).tolist()
    b = 1.0 if len(params) < 5 else 1.0 / (1.0 + math.exp(-float(params[4])))
    return AxisWeights(q_position=qp, q_velocity=qv, q_integral=qi, q_ltr=q, setpoint_weight=b)


def _pole_penalty(figures, wn_low: float, wn_high: float, min_damping: float) -> float:
    pen = 0.0
    for p in figures.non_delay_poles:
        pen += (20.0 * max(0.0, wn_low - p.wn_rad_s)) ** 2 + (2.0 * max(0.0, p.wn_rad_s - wn_high)) ** 2
        pen += (20.0 * max(0.0, min_damping - p.damping)) ** 2
    return pen


def paper_cost(plant, log_params: np.ndarray) -> float:
    """Squared, tolerance-scaled distance to the paper's figures plus pole-window penalties."""
    try:
        d = synthesize(plant, _axis_weights(log_params), "predictor", frequency_points=SEARCH_POINTS, disk=False)
    except ControlDesignError:
        return BIG
    f = d.figures
    if not math.isfinite(f.t90_s + f.gain_margin_db + f.phase_margin_deg):
        return BIG
    cost = ((f.phase_margin_deg - 27.7) / 0.3) ** 2 + ((f.gain_margin_db - 5.5) / 0.08) ** 2
    cost += ((f.t90_s - 1.0) / 0.015) ** 2 + ((f.overshoot_pct - 20.0) / 0.5) ** 2
    tie_break = 0.1 * max(0.0, 0.65 - min(p.damping for p in f.non_delay_poles)) ** 2
    return cost + _pole_penalty(f, 1.05, 31.5, 0.5) + tie_break


@dataclass(frozen=True)
class FeedbackGoal:
    """What the default profile's feedback search optimises for one axis family, and under which limits."""

    objective: str  # "crossover" (maximise) or "disturbance" (minimise the 1 N force-step deviation)
    min_phase_margin_deg: float
    min_gain_margin_db: float
    max_noise_gain_n_per_m: float
    min_damping: float
    log_lower: float
    starts: tuple[tuple[float, ...], ...]


FEEDBACK_GOALS = {
    "z": FeedbackGoal("crossover", 50.0, 7.5, 100.0, 0.5, 0.0, ((0.5, 2, 1, 3), (1, 1, 1, 2), (0.5, 1.5, 0.5, 1.5))),
    "xy": FeedbackGoal("disturbance", 46.5, 6.1, 455.0, 0.48, -2.0, ((0, 2, 1, 3), (0, 1.5, 0.5, 2.5), (1, 2, 1, 3))),
}


def default_feedback_cost(plant, goal: FeedbackGoal, log_params: np.ndarray) -> float:
    """The goal's objective plus penalties for margins, noise gain, slow or poorly damped poles."""
    lp = np.asarray(log_params)
    if lp[3] > 4.0 or np.any(lp < goal.log_lower) or np.any(lp > 5.0):
        return BIG
    try:
        d = synthesize(plant, _axis_weights(lp), "filter", frequency_points=SEARCH_POINTS, disk=False)
    except ControlDesignError:
        return BIG
    f = d.figures
    gm = goal.min_gain_margin_db
    pen = (max(0.0, goal.min_phase_margin_deg - f.phase_margin_deg)) ** 2
    pen += (10.0 * max(0.0, gm - f.gain_margin_upper_db)) ** 2 + (10.0 * max(0.0, gm + f.gain_margin_lower_db)) ** 2
    pen += _pole_penalty(f, 0.5, math.inf, goal.min_damping)
    pen += (max(0.0, f.noise_gain_n_per_m - goal.max_noise_gain_n_per_m) / 5.0) ** 2
    if goal.objective == "crossover":
        return -f.gain_crossover_rad_s + pen
    return f.disturbance_peak_m_per_n + pen


def default_reference_cost(plant, feedback: AxisWeights, limits: tuple[float, float], log_params: np.ndarray) -> float:
    """Peak force of the shaped 1 m step (relative to the clip) plus penalties for T90 > 0.95 s, overshoot > 5 %."""
    qp, qv, r = (10.0 ** np.asarray(log_params)).tolist()
    shaping = ReferenceShaping(q_position=qp, q_velocity=qv, q_force=0.0, r_force_rate=r)
    try:
        d = synthesize(plant, feedback, "filter", shaping, limits, frequency_points=200, disk=False)
    except ControlDesignError:
        return BIG
    f = d.figures
    if not math.isfinite(f.t90_s):
        return BIG
    pen = (max(0.0, f.overshoot_pct - 5.0)) ** 2 + (max(0.0, f.t90_s - 0.95) / 0.005) ** 2
    return f.peak_command_n / limits[1] + pen


def _search(cost: Callable[[np.ndarray], float], starts: list[tuple[float, ...]], iterations: int) -> np.ndarray:
    """Multi-start Nelder-Mead over log10 weights; returns the best point."""
    best_x, best_f = None, math.inf
    for x0 in starts:
        res = minimize(cost, np.asarray(x0, dtype=float), method="Nelder-Mead",
                       options={"maxiter": iterations, "xatol": 1e-4, "fatol": 1e-6})
        print(f"  start {x0}: cost {res.fun:.6g} at log10 weights {np.round(res.x, 5).tolist()}", flush=True)
        if res.fun < best_f:
            best_x, best_f = res.x, res.fun
    return best_x


def tune_paper(vehicle: VehicleParams) -> dict[str, AxisWeights]:
    """Weights for the paper profile, per axis family ('xy', 'z')."""
    out = {}
    for family, axis in (("xy", "x"), ("z", "z")):
        plant = axis_plant(vehicle, axis, 20.0, vehicle.loop_delay_s)
        print(f"paper {family}:", flush=True)
        starts = [(2, 1, 2, 2, 1), (2, 0, 2, 1, 1), (1, 1, 2, 3, 1), (0, 1, 2, 2, 0.5)]
        x = _search(lambda p: paper_cost(plant, p), starts, 1500)
        out[family] = _axis_weights(x)
    return out


def tune_default(vehicle: VehicleParams, part: str = "all") -> tuple[dict[str, AxisWeights], dict[str, ReferenceShaping]]:
    """Feedback weights and reference shaping for the default profile, per axis family.

    part "feedback" or "reference" searches only that half and keeps the stored other half (the nominal
    step response of model following does not depend on the feedback, nor the margins on the reference).
    """
    weights, shaping = {}, {}
    for family, axis in (("xy", "x"), ("z", "z")):
        plant = axis_plant(vehicle, axis, 20.0, vehicle.loop_delay_s)
        template = DEFAULT.reference_xy if family == "xy" else DEFAULT.reference_z
        if part == "reference":
            weights[family] = DEFAULT.weights(axis)
        else:
            print(f"default {family} feedback:", flush=True)
            goal = FEEDBACK_GOALS[family]
            x = _search(lambda p: default_feedback_cost(plant, goal, p), list(goal.starts), 800)
            weights[family] = _axis_weights(x)
        if part == "feedback":
            shaping[family] = template
            continue
        limits = reference_force_limits(vehicle, axis, template)
        print(f"default {family} reference:", flush=True)
        xr = _search(lambda p: default_reference_cost(plant, weights[family], limits, p),
                     [(1.5, 0, -2), (2.5, 1, -1), (2, 0.5, -1.5)], 600)
        qp, qv, r = (10.0 ** xr).tolist()
        shaping[family] = replace(template, q_position=qp, q_velocity=qv, q_force=0.0, r_force_rate=r)
    return weights, shaping


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("profile", choices=["paper", "default"])
    parser.add_argument("--part", choices=["all", "feedback", "reference"], default="all",
                        help="default profile only: search just the feedback or the reference half")
    args = parser.parse_args(argv)
    vehicle = VehicleParams()
    if args.profile == "paper":
        found = tune_paper(vehicle)
        for family, w in found.items():
            print(f"{family} = {w!r}")
    else:
        weights, shaping = tune_default(vehicle, args.part)
        for family in weights:
            print(f"{family} = {weights[family]!r}")
            print(f"reference_{family} = {shaping[family]!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
