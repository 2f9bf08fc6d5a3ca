"""Idle on the pad: the strapdown INS's cost per IMU sample over a long rest before takeoff.

Feeds 10 min (default) of noisy rest at 200 Hz through `Strapdown.add` (the rest detector and the
gravity levelling run on every sample), then a push that ends the rest. A cost that grows with the time
on the pad would show as a ratio above 1 between the last and the first minute.

Prints a readable report, then one JSON object as the last line with the keys:
  benchmark, rest_s, rate_hz, samples, first_minute_median_us, last_minute_median_us, flatness
  (last over first), total_s, load_average.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from estimators.ptam.imu import Strapdown
from hal.types import ImuSample


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rest-s", type=float, default=600.0)
    parser.add_argument("--rate-hz", type=float, default=200.0)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n, per_minute = int(args.rest_s * args.rate_hz), int(60 * args.rate_hz)
    accel = np.array([0.02, -0.01, -9.81]) + rng.normal(0.0, 0.02, (n, 3))
    gyro = rng.normal(0.0, 1e-3, (n, 3))
    samples = [ImuSample(t_s=k / args.rate_hz, accel_H=tuple(accel[k]), gyro_H=tuple(gyro[k])) for k in range(n)]
    ins = Strapdown(np.zeros(3), 0.0, 9.81)
    cost = np.empty(n)
    t_start = time.perf_counter()
    for k, sample in enumerate(samples):
        t0 = time.perf_counter()
        ins.add(sample)
        cost[k] = time.perf_counter() - t0
    total = time.perf_counter() - t_start
    ins.add(ImuSample(t_s=n / args.rate_hz, accel_H=(1.0, 0.0, -9.81), gyro_H=(0.0, 0.0, 0.0)))
    if not ins.rest.moved:
        raise SystemExit("the push after the rest was not detected")
    first = float(np.median(cost[:per_minute])) * 1e6
    last = float(np.median(cost[-per_minute:])) * 1e6
    print(f"{n} rest samples ({args.rest_s:.0f} s at {args.rate_hz:.0f} Hz) in {total:.2f} s: "
          f"median {first:.1f} us per sample in the first minute, {last:.1f} us in the last (x{last / first:.2f})")
    print(json.dumps({"benchmark": "rest_on_pad", "rest_s": args.rest_s, "rate_hz": args.rate_hz, "samples": n,
                      "first_minute_median_us": round(first, 2), "last_minute_median_us": round(last, 2),
                      "flatness": round(last / first, 3), "total_s": round(total, 2),
                      "load_average": os.getloadavg()[0]}))


if __name__ == "__main__":
    main()
