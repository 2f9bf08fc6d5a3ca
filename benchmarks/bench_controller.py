"""Benchmark of one LqgController.step (target: median <= 0.2 ms); the last line printed is a JSON object."""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time

import numpy as np

from executive.control.plugin import LqgController
from hal.vehicle import VehicleParams

TARGET_MEDIAN_MS = 0.2


def run(steps: int, profile: str, warmup: int = 200) -> dict:
    """Time `steps` controller periods on a slowly moving reference with a pose every 4th step missing."""
    ctrl = LqgController(VehicleParams(), profile)
    ctrl.reset(np.zeros(3), 0.0)
    rng = np.random.default_rng(0)
    meas = 0.01 * rng.standard_normal((steps + warmup, 3))
    times = np.empty(steps)
    for k in range(steps + warmup):
        t = k * ctrl.dt_s
        ref = np.array([math.sin(0.2 * t), math.cos(0.2 * t) - 1.0, -1.0])
        y = None if k % 4 == 3 else meas[k]
        t0 = time.perf_counter_ns()
        ctrl.step(y, None if y is None else 0.0, ref, 0.3)
        t1 = time.perf_counter_ns()
        if k >= warmup:
            times[k - warmup] = (t1 - t0) * 1e-6
    median = float(np.median(times))
    return {
        "benchmark": "controller_step",
        "profile": profile,
        "steps": steps,
        "median_ms": round(median, 5),
        "p99_ms": round(float(np.percentile(times, 99)), 5),
        "max_ms": round(float(times.max()), 5),
        "target_median_ms": TARGET_MEDIAN_MS,
        "meets_target": median <= TARGET_MEDIAN_MS,
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--profile", default="default")
    args = parser.parse_args(argv)
    result = run(args.steps, args.profile)
    print(f"controller step ({args.profile}, {args.steps} steps): median {result['median_ms']:.4f} ms, "
          f"p99 {result['p99_ms']:.4f} ms, max {result['max_ms']:.4f} ms (target median <= {TARGET_MEDIAN_MS} ms)")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
