"""PTAM estimator speed: tracking per frame against map size, bundle adjustment at 50 keyframes,
image-to-pose latency of the whole estimator.

Latency: `update()` time per camera frame over a flight (blind takeoff, out to x = 4.6 m at 1 m as
in the EMAV mission, a side step, back), mapping deterministic (simulation: the jobs run inline, so
the p99 shows them) and in a mapper process (live: the simulator paced to the wall clock; first half of
the flight).
Bundle adjustment: the first 50 keyframes of the map that flight built (~4,600 points), positions
perturbed by 1 cm and points by 2 cm (for the free-rotation variant also rotations by 0.5 deg),
solved with the estimator's settings (local: 5 keyframes; global: all but the two gauge keyframes).
Tracking: keyframe maps of 10 to 300 keyframes over the simulated ground (poses on a grid at 1 m,
~90 map points each, tracks of up to 6 keyframes, from rendered images and ray casting), 200 tracked
points, 752 x 480, while global bundle adjustments of a 50-keyframe map run back to back in another
process (the mapper process's load at its worst). Times are wall clock; tracking also reports the
thread's CPU time, which a machine shared with other work inflates less. OpenCV and Ceres use one
thread.

Prints a readable report, then one JSON object as the last line with the keys:
  benchmark, tracking (per map size: keyframes, points, tracked, median_ms, p99_ms, cpu_median_ms, and
  idle_median_ms, idle_p99_ms: the same frames without the mapping load, three rounds over all map
  sizes in turn), tracking_flatness (idle median at the largest map over the smallest: the cost of
  map size alone), mapping_load_ratio (median with the load over without, at the largest map), local_ba_ms, global_ba_ms,
  global_ba_free_rotations_ms, ba_keyframes, ba_points, ba_observations, latency_process_median_ms,
  latency_process_p99_ms, latency_deterministic_median_ms, latency_deterministic_p99_ms,
  load_average, targets.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import multiprocessing
import os
import time
from dataclasses import replace

import cv2
import numpy as np

from estimators.base import EstimatorContext, TrackingQuality
from estimators.ptam.ba import adjust
from estimators.ptam.camera import CameraModel
from estimators.ptam.estimator import PtamEstimator
from estimators.ptam.features import detect_corners
from estimators.ptam.frames import Pose
from estimators.ptam.mapdata import Keyframe, Map, MapPoint
from estimators.ptam.mapper import MapperCore, MapperParams
from estimators.ptam.params import PtamParams
from estimators.ptam.relocaliser import Relocaliser, RelocaliserParams
from estimators.ptam.tracker import Tracker, TrackerParams
from hal.frames import so3_exp
from hal.sim.backend import SimBackend
from hal.sim.camera import CameraRenderer, Exposure
from hal.simparams import SimParams
from hal.types import AttitudeCommand

TARGETS = {"tracking_median_ms": 5.0, "tracking_p99_ms": 12.0, "tracking_flatness": 1.2, "global_ba_ms": 300.0}


def grid_map(n_keyframes: int, renderer: CameraRenderer, sim: SimBackend, camera: CameraModel, seed: int,
             points_per_kf: int = 92, spacing_m: tuple[float, float] = (0.35, 0.5), height_m: float = 1.0,
             track_length: int = 6) -> Map:
    """Keyframes on a serpentine grid around the origin; map points by ray casting onto z_I = 0, each
    observed by the (at most track_length) nearest keyframes that see it."""
    rng = np.random.default_rng(seed)
    cols = max(1, int(math.ceil(math.sqrt(n_keyframes * spacing_m[1] / spacing_m[0]))))
    poses, images = [], []
    for k in range(n_keyframes):
        row, col = divmod(k, cols)
        col = col if row % 2 == 0 else cols - 1 - col
        x = (col - (cols - 1) / 2) * spacing_m[0]
        y = (row - (n_keyframes // cols) / 2) * spacing_m[1]
        R_IC, p_C = sim.camera_pose(np.array([0.0, 0.0, rng.normal(0, 0.05)]), np.array([x, y, -height_m]))
        images.append(renderer.render(R_IC.T.copy(), p_C, Exposure(1.0, 0.0, False, 3, 5)))
        poses.append(Pose.from_center(R_IC.T, p_C))
    the_map = Map()
    xyz, owner = [], []
    for k, (pose, image) in enumerate(zip(poses, images)):
        corners = detect_corners(image, points_per_kf, 20.0, 0.002)
        rays = camera.rays(corners) @ pose.R
        X = pose.center + rays * (-pose.center[2] / rays[:, 2])[:, None]
        xyz.extend(X)
        owner.extend([k] * len(X))
    xyz = np.array(xyz)
    centers = np.array([p.center for p in poses])
    seen_by: dict[int, list[tuple[float, int, np.ndarray]]] = {pid: [] for pid in range(len(xyz))}
    for k, pose in enumerate(poses):
        near = np.flatnonzero(np.linalg.norm(xyz[:, :2] - centers[k, :2], axis=1) < 1.5)
        uv, front = camera.project(pose.apply(xyz[near]))
        seen = front & camera.inside(uv, 12.0)
        for pid, p_uv in zip(near[seen], uv[seen]):
            seen_by[int(pid)].append((float(np.linalg.norm(centers[k] - centers[owner[pid]])), k, p_uv))
    per_kf: dict[int, list[tuple[int, np.ndarray]]] = {k: [] for k in range(n_keyframes)}
    for pid, views in seen_by.items():
        for _, k, p_uv in sorted(views, key=lambda v: v[0])[:track_length]:
            per_kf[k].append((pid, p_uv + rng.normal(0.0, 0.3, 2)))
    observations: dict[int, dict[int, int]] = {pid: {} for pid in range(len(xyz))}
    for k, (pose, image) in enumerate(zip(poses, images)):
        ids = np.array([pid for pid, _ in per_kf[k]], np.int64)
        uv = np.array([p_uv for _, p_uv in per_kf[k]]).reshape(-1, 2)
        for slot, pid in enumerate(ids):
            observations[int(pid)][k + 1] = slot
        the_map.keyframes[k + 1] = Keyframe(k + 1, float(k), image, pose, uv, ids + 1)
    for pid, obs in observations.items():
        the_map.points[pid + 1] = MapPoint(pid + 1, xyz[pid].copy(), obs, created_kf=owner[pid] + 1)
    the_map._next_kf, the_map._next_point = n_keyframes + 1, len(xyz) + 1
    return the_map


def first_keyframes(the_map: Map, count: int) -> Map:
    """The map of its first `count` keyframes: their observations, points seen at least twice there."""
    m = copy.deepcopy(the_map)
    keep = set(sorted(m.keyframes)[:count])
    for kf_id in sorted(m.keyframes):
        if kf_id not in keep:
            for pid in [int(p) for p in m.keyframes[kf_id].point_ids if p >= 0 and int(p) in m.points]:
                m.remove_observation(pid, kf_id)
            del m.keyframes[kf_id]
    for pid in [pid for pid, p in m.points.items() if len(p.observations) < 2]:
        m.remove_point(pid)
    return m


def perturbed(the_map: Map, rng: np.random.Generator, rotations: bool = True) -> Map:
    """A copy with keyframe poses off by ~1 cm (and 0.5 deg unless the rotations are held, as they are
    with the inertial attitude) and points by ~2 cm; the two gauge keyframes stay exact."""
    m = copy.deepcopy(the_map)
    for kf_id in sorted(m.keyframes)[2:]:
        kf = m.keyframes[kf_id]
        R = so3_exp(rng.normal(0.0, math.radians(0.5) / math.sqrt(3), 3)) @ kf.pose.R if rotations else kf.pose.R
        m.keyframes[kf_id] = replace(kf, pose=Pose.from_center(R, kf.center + rng.normal(0.0, 0.01 / math.sqrt(3), 3)))
    for point in m.points.values():
        point.xyz = point.xyz + rng.normal(0.0, 0.02 / math.sqrt(3), 3)
    return m


def bench_ba(base: Map, camera: CameraModel, repeats: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    ids = sorted(base.keyframes)
    options = MapperParams()
    out = {"local": [], "global": [], "global_free": []}
    for _ in range(repeats):
        for key, variable, ba in (("global", ids[2:], replace(options.global_ba, constant_rotations=True)),
                                  ("global_free", ids[2:], options.global_ba),
                                  ("local", ids[-5:], replace(options.local_ba, constant_rotations=True))):
            m = perturbed(base, rng, rotations=key == "global_free")
            t0 = time.perf_counter()
            adjust(m, camera, variable, ids[:2], ba)
            out[key].append(time.perf_counter() - t0)
    observations = sum(len(p.observations) for p in base.points.values())
    return {k: float(np.median(v)) * 1e3 for k, v in out.items()} | {"points": len(base.points),
                                                                       "observations": observations}


def _ba_loop(maps: list[Map], camera: CameraModel, stop, runs) -> None:
    """Global bundle adjustments of the given maps, back to back, until told to stop (a mapper process)."""
    cv2.setNumThreads(1)
    ids = sorted(maps[0].keyframes)
    options = replace(MapperParams().global_ba, constant_rotations=True)
    while not stop.is_set():
        adjust(maps[runs.value % len(maps)], camera, ids[2:], ids[:2], options)
        runs.value += 1


class BackgroundMapping:
    """The mapper process's load at its worst: global bundle adjustments of a 50-keyframe map, back to back
    (with their Python parts: packing the problem, writing back, culling), in a process of their own as
    the estimator's process mapping mode runs them."""

    def __init__(self, base: Map, camera: CameraModel, copies: int = 4) -> None:
        rng = np.random.default_rng(0)
        context = multiprocessing.get_context("spawn")
        self._stop = context.Event()
        self._runs = context.Value("i", 0)
        maps = [perturbed(base, rng, rotations=False) for _ in range(copies)]
        self._process = context.Process(target=_ba_loop, args=(maps, camera, self._stop, self._runs), daemon=True)

    @property
    def runs(self) -> int:
        return self._runs.value

    def __enter__(self) -> "BackgroundMapping":
        self._process.start()
        while self.runs == 0:  # loaded: the first adjustment has finished
            time.sleep(0.05)
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._process.join(timeout=30.0)


def tracking_sequence(frames: int, renderer, sim, seed: int) -> tuple[np.ndarray, list]:
    """The start image and (image, predicted pose) per frame: out and back at 1 m height, slightly tilting,
    the prediction off by ~3 mm and ~0.06 deg as the inertial motion model's."""
    rng = np.random.default_rng(seed)
    r = np.array([0.0, 0.0, -1.0])
    R_IC, p_C = sim.camera_pose(np.zeros(3), r)
    start = renderer.render(R_IC.T.copy(), p_C, Exposure(1.0, 0.0, False, 3, 5))
    sequence = []
    velocity = np.array([0.25, 0.1, 0.0])
    for k in range(frames):
        r = r + velocity / 30.0
        euler = np.array([0.02 * math.sin(k / 9), 0.02 * math.cos(k / 11), 0.01 * k / frames])
        R_IC, p_C = sim.camera_pose(euler, r)
        image = renderer.render(R_IC.T.copy(), p_C, Exposure(1.0, 0.0, False, *rng.integers(0, 60, 2)))
        truth = Pose.from_center(R_IC.T, p_C)
        sequence.append((image, Pose(so3_exp(rng.normal(0.0, 0.001, 3)) @ truth.R, truth.t + rng.normal(0.0, 0.003, 3))))
        if k == frames // 2:
            velocity = -velocity
    return start, sequence


def track_sequence(camera, snapshot, start: np.ndarray, sequence: list, sim, seed: int) -> tuple[list, list, int]:
    """Wall and CPU seconds of Tracker.track per frame over the sequence, from a relocalised start."""
    tracker = Tracker(camera, TrackerParams(), seed)
    R_IC, p_C = sim.camera_pose(np.zeros(3), np.array([0.0, 0.0, -1.0]))
    found = Relocaliser(camera, tracker, RelocaliserParams(), seed).relocalise(start, snapshot,
                                                                               Pose.from_center(R_IC.T, p_C))
    if found is None:
        raise RuntimeError(f"could not start tracking on the {snapshot.num_keyframes}-keyframe map")
    tracker.reset(start, found.point_ids, found.uv)
    wall, cpu = [], []
    for k, (image, predicted) in enumerate(sequence):
        c0, t0 = time.thread_time(), time.perf_counter()
        result = tracker.track(image, predicted, snapshot, hold_rotation=True)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        if result.pose is None:
            raise RuntimeError(f"tracking failed on the {snapshot.num_keyframes}-keyframe map at frame {k}")
    return wall, cpu, tracker.num_tracked


def bench_tracking(sizes: list[int], frames: int, renderer, sim, camera, seed: int, load: Map,
                   idle_rounds: int = 3) -> list[dict]:
    """Per map size: tracking with the mapper process's load; then, in rounds over all sizes in turn (so a
    machine that slows down for a while affects every size alike), the same frames without the load."""
    start, sequence = tracking_sequence(frames, renderer, sim, seed)
    snapshots = [MapperCore(camera, MapperParams()).install(grid_map(n, renderer, sim, camera, seed)) for n in sizes]
    rows = []
    for snapshot in snapshots:
        with BackgroundMapping(load, camera):
            wall, cpu, tracked = track_sequence(camera, snapshot, start, sequence, sim, seed)
        rows.append({"keyframes": snapshot.num_keyframes, "points": snapshot.num_points, "tracked": tracked,
                     "median_ms": float(np.median(wall)) * 1e3, "p99_ms": float(np.percentile(wall, 99)) * 1e3,
                     "cpu_median_ms": float(np.median(cpu)) * 1e3})
    idle: list[list[float]] = [[] for _ in sizes]
    for _ in range(idle_rounds):
        for i, snapshot in enumerate(snapshots):
            idle[i].extend(track_sequence(camera, snapshot, start, sequence, sim, seed)[0])
    for row, times in zip(rows, idle):
        row["idle_median_ms"] = float(np.median(times)) * 1e3
        row["idle_p99_ms"] = float(np.percentile(times, 99)) * 1e3
    return rows


# (x_m, y_m, seconds) at 1 m height: out along x as in the EMAV mission, one side step, back.
SURVEY_LEGS = ((0.0, 0.0, 3.0), (1.2, 0.0, 4.0), (2.4, 0.0, 4.0), (3.6, 0.0, 4.0), (4.6, 0.0, 4.0),
               (4.6, 1.2, 4.0), (3.0, 1.2, 4.0), (1.5, 1.2, 4.0), (0.0, 1.2, 4.0))


def bench_latency(mode: str, seed: int, legs: tuple[tuple[float, float, float], ...]
                  ) -> tuple[float, float, PtamEstimator]:
    """update() time per camera frame over a blind takeoff and legs at 1 m height. With a mapper process
    the simulator is paced to the wall clock, so keyframes reach the mapper at a real flight's rate."""
    sim = SimBackend(SimParams(start_xy_m=(0.0, 0.0), realtime=mode == "process"), seed=seed)
    est = PtamEstimator(PtamParams(mapping_mode=mode), EstimatorContext(sim.vehicle, seed, sim.camera_calibration()))
    sim.arm()
    clock = sim.clock()
    times, k, t_track = [], 0, None
    m, g = sim.vehicle.mass_kg, sim.vehicle.g_m_s2
    ends = np.cumsum([d for _, _, d in legs])
    while t_track is None or k * 0.05 - t_track < ends[-1]:
        k += 1
        t = k * 0.05
        if t_track is None:
            command = AttitudeCommand(0.0, 0.0, 0.0, min(1.25, 0.6 + 0.25 * max(0.0, t - 0.5)) * m * g)
        else:
            s = sim.body.state
            leg = min(int(np.searchsorted(ends, t - t_track, side="right")), len(legs) - 1)
            target = np.array([legs[leg][0], legs[leg][1], -1.0])
            a = np.clip(2.0 * (target - np.array(s[0:3])) - 2.5 * np.array(s[3:6]), -2.0, 2.0)
            command = AttitudeCommand(a[1] / g, -a[0] / g, 0.0, m * (g - a[2]))
        sim.write(command)
        clock.sleep_until(t)
        batch = sim.read()
        for frame in batch.frames:
            frame.image  # delivered rendered, as a camera driver would
        t0 = time.perf_counter()
        poses = est.update(batch)
        elapsed = time.perf_counter() - t0
        if batch.frames and t_track is not None:
            times.append(elapsed / len(batch.frames))
        if t_track is None and any(p.quality is TrackingQuality.GOOD for p in poses):
            t_track = t
    est.close()
    return float(np.median(times)) * 1e3, float(np.percentile(times, 99)) * 1e3, est


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 50, 100, 200, 300])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    sim = SimBackend(SimParams(), seed=args.seed)
    camera = CameraModel.from_calibration(sim.camera_calibration())
    renderer = CameraRenderer(sim.params.camera, sim.ground(), args.seed)
    lat_det = bench_latency("deterministic", args.seed, SURVEY_LEGS)
    flight_map = first_keyframes(lat_det[2].runner.the_map(), 50)
    print(f"image-to-pose latency, deterministic mapping (simulation): median {lat_det[0]:.1f} ms, "
          f"p99 {lat_det[1]:.1f} ms (mapping jobs run inline at defined frames)")
    ba = bench_ba(flight_map, camera, args.repeats, args.seed)
    print(f"bundle adjustment of the flight's map (its first {len(flight_map.keyframes)} keyframes), "
          f"{ba['points']} points, {ba['observations']} observations, perturbed 1 cm / 2 cm:")
    print(f"  local (5 keyframes) {ba['local']:.0f} ms, global {ba['global']:.0f} ms (rotations held, as with "
          f"the IMU); free rotations perturbed 0.5 deg {ba['global_free']:.0f} ms")
    lat_thr = bench_latency("process", args.seed, SURVEY_LEGS[:4])
    print(f"image-to-pose latency, mapper process (live): median {lat_thr[0]:.1f} ms, p99 {lat_thr[1]:.1f} ms")
    print(f"machine load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    base50 = grid_map(50, renderer, sim, camera, args.seed)
    tracking = bench_tracking(args.sizes, args.frames, renderer, sim, camera, args.seed, base50)
    print("tracking per frame (752 x 480, 200 points, global BAs of a 50-keyframe map in another process):")
    for row in tracking:
        print(f"  {row['keyframes']:4d} keyframes {row['points']:6d} points: median {row['median_ms']:.2f} ms, "
              f"p99 {row['p99_ms']:.2f} ms, CPU median {row['cpu_median_ms']:.2f} ms ({row['tracked']} tracked); "
              f"without the mapping load: median {row['idle_median_ms']:.2f} ms, p99 {row['idle_p99_ms']:.2f} ms")
    flatness = tracking[-1]["idle_median_ms"] / tracking[0]["idle_median_ms"]
    print(f"flatness (idle median, {tracking[-1]['keyframes']} over {tracking[0]['keyframes']} keyframes): "
          f"{flatness:.3f}; with the mapping load over without, at {tracking[-1]['keyframes']} keyframes: "
          f"{tracking[-1]['median_ms'] / tracking[-1]['idle_median_ms']:.3f}")
    result = {
        "benchmark": "ptam",
        "tracking": tracking,
        "tracking_flatness": round(flatness, 3),
        "mapping_load_ratio": round(tracking[-1]["median_ms"] / tracking[-1]["idle_median_ms"], 3),
        "local_ba_ms": round(ba["local"], 1),
        "global_ba_ms": round(ba["global"], 1),
        "global_ba_free_rotations_ms": round(ba["global_free"], 1),
        "ba_keyframes": len(flight_map.keyframes),
        "ba_points": ba["points"],
        "ba_observations": ba["observations"],
        "latency_process_median_ms": round(lat_thr[0], 2),
        "latency_process_p99_ms": round(lat_thr[1], 2),
        "latency_deterministic_median_ms": round(lat_det[0], 2),
        "latency_deterministic_p99_ms": round(lat_det[1], 2),
        "load_average": round(os.getloadavg()[0], 2),
        "targets": TARGETS,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
