"""Simulator speed: sim seconds per wall second without and with camera rendering, render time per frame.

Runs on one core (OpenCV limited to one thread). Prints a readable report, then one JSON
object as the last line with the keys:
  benchmark, sim_s, realtime_factor_no_camera, realtime_factor_camera_30hz,
  render_ms_median, render_ms_p99, target_no_camera, target_camera.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import cv2
import numpy as np

from hal.sim.backend import SimBackend
from hal.simparams import SimParams
from hal.types import AttitudeCommand


def fly(sim_s: float, render: bool, seed: int) -> tuple[float, list[float]]:
    """Hover-ish flight ticked at 20 Hz; returns the wall time and per-frame render times."""
    sim = SimBackend(SimParams(start_height_m=1.0), seed=seed)
    if render:
        sim.ground()  # build the ground raster before timing: it is a one-off at start-up
    sim.arm()
    clock = sim.clock()
    render_times: list[float] = []
    t0 = time.perf_counter()
    for k in range(1, int(sim_s * 20) + 1):
        batch = sim.read()
        if render:
            for frame in batch.frames:
                r0 = time.perf_counter()
                frame.image
                render_times.append(time.perf_counter() - r0)
        sim.write(AttitudeCommand(0.02 * math.sin(0.3 * k), 0.02 * math.cos(0.2 * k), 0.0,
                                  sim.vehicle.hover_thrust_n))
        clock.sleep_until(k / 20)
    return time.perf_counter() - t0, render_times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-s", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    no_cam = [args.sim_s / fly(args.sim_s, False, seed)[0] for seed in range(args.repeats)]
    cam, renders = [], []
    for seed in range(args.repeats):
        wall, times = fly(args.sim_s, True, seed)
        cam.append(args.sim_s / wall)
        renders.extend(times)
    result = {
        "benchmark": "sim_speed",
        "sim_s": args.sim_s,
        "realtime_factor_no_camera": round(float(np.median(no_cam)), 1),
        "realtime_factor_camera_30hz": round(float(np.median(cam)), 1),
        "render_ms_median": round(float(np.median(renders)) * 1e3, 3),
        "render_ms_p99": round(float(np.percentile(renders, 99)) * 1e3, 3),
        "target_no_camera": 50.0,
        "target_camera": 10.0,
    }
    print(f"simulator without camera: {result['realtime_factor_no_camera']}x real time (target >= 50x)")
    print(f"simulator with 30 Hz camera: {result['realtime_factor_camera_30hz']}x real time (target >= 10x)")
    print(f"render per frame: median {result['render_ms_median']} ms, p99 {result['render_ms_p99']} ms")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
