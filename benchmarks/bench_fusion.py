"""Fusion filter speed (#16, `estimators/fusion/ekf.py`): wall time per IMU sample over a synthetic flight at 200 Hz
with poses at 28.6 Hz handed in 80 ms late (each late pose re-propagates the 16 samples since its capture).

Prints a readable line, then one JSON object as the last line with the keys: benchmark, samples, poses,
repropagated, per_sample_median_us (median over the repeats of the whole run's time per sample, updates and
re-propagation included), per_sample_min_us, load_average, targets.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.test_fusion import _flight, _fly  # noqa: E402

TARGETS = {"per_sample_us": 100.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    imu, poses, truth = _flight(seed=1, duration_s=args.seconds)
    times, ekf = [], None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        ekf = _fly(imu, poses, truth)
        times.append((time.perf_counter() - t0) / len(imu) * 1e6)
    result = {"benchmark": "fusion", "samples": len(imu), "poses": len(poses), "repropagated": ekf.repropagated,
              "per_sample_median_us": round(float(np.median(times)), 1), "per_sample_min_us": round(min(times), 1),
              "load_average": round(os.getloadavg()[0], 2), "targets": TARGETS}
    print(f"fusion: {len(imu)} IMU samples, {len(poses)} late poses ({ekf.repropagated} samples re-propagated): "
          f"median {result['per_sample_median_us']} us a sample (target {TARGETS['per_sample_us']:.0f})")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
