"""`executive design`: design the three axes of a profile and print, save (JSON) or plot their figures."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

from executive.control.errors import ControlDesignError
from executive.control.profiles import PROFILES, TUNED_DELAY_SAMPLES, TUNED_RATE_HZ
from hal.vehicle import VehicleParams


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the `design` sub-command to an argparse subparsers object."""
    parser = subparsers.add_parser(
        "design", help="design the LQG/LTR position controller and print its figures",
        description="Design the per-axis LQG/LTR controllers of a profile on the design model and print margins, "
                    "poles and 1 m step figures (loop broken at the plant input).")
    parser.add_argument("--profile", default="default", help=f"controller profile ({', '.join(sorted(PROFILES))})")
    parser.add_argument("--rate-hz", type=float, default=20.0, help="control rate in Hz (default 20)")
    parser.add_argument("--delay-s", type=float, default=None,
                        help="loop delay in s (default: the vehicle's 0.0806), rounded up to whole samples")
    parser.add_argument("--json", metavar="FILE", default=None,
                        help="write figures, discrete plant and controller state-space to FILE")
    parser.add_argument("--plots", metavar="DIR", default=None, help="write Nyquist, Bode, step and pole-zero PNGs")
    parser.set_defaults(func=run)
    return parser


def design_report(profile: str, rate_hz: float, delay_s: float | None, vehicle: VehicleParams | None = None) -> dict:
    """JSON-ready report of the three axes (the `--json` content)."""
    from executive.control.design import check_rate_and_delay, design_all

    vehicle = vehicle or VehicleParams()
    delay = vehicle.loop_delay_s if delay_s is None else delay_s
    n_delay = check_rate_and_delay(rate_hz, delay)
    designs = design_all(vehicle, profile, float(rate_hz), float(delay))
    return {
        "profile": profile,
        "rate_hz": rate_hz,
        "delay_s": delay,
        "delay_samples": n_delay,
        "delay_rounding": "ceil (never design for less delay than the vehicle has)",
        "margins_loop": "broken at the plant input, L = -K_y P, negative feedback",
        "vehicle": dataclasses.asdict(vehicle),
        "axes": {axis: d.to_dict() for axis, d in designs.items()},
    }


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None or not math.isfinite(value) else format(value, spec)


def format_report(report: dict) -> str:
    """Human-readable summary of a design report."""
    lines = [f"profile {report['profile']}: {report['rate_hz']:g} Hz, delay {report['delay_s']:g} s -> "
             f"{report['delay_samples']} samples (rounded up); margins with the loop broken at the plant input"]
    if report["rate_hz"] != TUNED_RATE_HZ or report["delay_samples"] != TUNED_DELAY_SAMPLES:
        lines.append(f"note: the profile weights were tuned at {TUNED_RATE_HZ:g} Hz with {TUNED_DELAY_SAMPLES} delay "
                     "samples; at this rate and delay they are not re-tuned")
    for axis, d in report["axes"].items():
        f = d["figures"]
        lines.append(f"axis {axis} ({d['observer_form']} observer"
                     f"{', reference model' if d['reference_shaping'] else ', static feed-forward'}):")
        lines.append(f"  phase margin {_fmt(f['phase_margin_deg'], '.1f')} deg at {_fmt(f['gain_crossover_rad_s'], '.2f')} rad/s; "
                     f"gain margin {_fmt(f['gain_margin_db'], '.2f')} dB at {_fmt(f['phase_crossover_rad_s'], '.2f')} rad/s "
                     f"(upper {_fmt(f['gain_margin_upper_db'], '.2f')} dB, lower {_fmt(f['gain_margin_lower_db'], '.2f')} dB)")
        lines.append(f"  modulus margin {_fmt(f['modulus_margin'], '.3f')} at {_fmt(f['modulus_margin_rad_s'], '.2f')} rad/s; "
                     f"disk margin {_fmt(f['disk_margin'], '.3f')} (+-{_fmt(f['disk_gain_margin_db'], '.2f')} dB, "
                     f"+-{_fmt(f['disk_phase_margin_deg'], '.1f')} deg)")
        lines.append(f"  1 m step: T90 {_fmt(f['t90_s'], '.3f')} s, overshoot {_fmt(f['overshoot_pct'], '.1f')} %, "
                     f"5 % settling {_fmt(f['settling_5pct_s'], '.2f')} s, peak command {_fmt(f['peak_command_n'], '.2f')} N")
        lines.append(f"  1 N force step disturbance: peak deviation {_fmt(f['disturbance_peak_m_per_n'], '.3f')} m; "
                     f"noise gain max |K S| {_fmt(f['noise_gain_n_per_m'], '.0f')} N/m at {_fmt(f['noise_gain_rad_s'], '.1f')} rad/s")
        delay_poles = [p for p in f["poles"] if p["delay"]]
        others = sorted((p for p in f["poles"] if not p["delay"]), key=lambda p: (p["wn_rad_s"] or math.inf))
        seen = set()
        parts = []
        for p in others:
            key = (p["source"], round(p["wn_rad_s"], 2), round(p["damping"], 3))
            if key in seen:
                continue
            seen.add(key)
            pair = " (pair)" if abs(p["z_im"]) > 1e-6 else ""
            parts.append(f"{p['source'][:3]} {_fmt(p['wn_rad_s'], '.2f')}/{_fmt(p['damping'], '.2f')}{pair}")
        max_z = max((math.hypot(p["z_re"], p["z_im"]) for p in delay_poles), default=0.0)
        lines.append("  closed-loop poles, wn rad/s / damping: " + ", ".join(parts))
        lines.append(f"  plus {len(delay_poles)} delay poles with |z| <= {max_z:.2g}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the sub-command; known errors print one line to stderr and return 1."""
    try:
        report = design_report(args.profile, args.rate_hz, args.delay_s)
        print(format_report(report))
        if args.json:
            Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
            print(f"wrote {args.json}")
        if args.plots:
            from executive.control.design import design_all
            from executive.control.plots import write_plots

            vehicle = VehicleParams()
            delay = vehicle.loop_delay_s if args.delay_s is None else args.delay_s
            for path in write_plots(design_all(vehicle, args.profile, float(args.rate_hz), float(delay)), args.plots):
                print(f"wrote {path}")
    except ControlDesignError as exc:
        print(f"executive design: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"executive design: cannot write output: {exc}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (python -m executive.control.cli_design) until the main CLI wires add_parser."""
    parser = argparse.ArgumentParser(prog="executive")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
