"""Whole missions: sim seconds per wall second with the motion-capture estimator (target >= 50x, one core),
and the ptam EMAV flight's real-time factor per core (target >= 8x).

OpenCV is limited to one thread, in the mapper process too. The ptam EMAV flight is flown `--runs`
times (default 3) in this process with each mapping mode: `deterministic` (mapping jobs inline at
their fixed frames, the simulation default) and `deterministic_process` (the same jobs in a mapper
process, adopted at the same frames: the same flight bit for bit). The first flight also builds the
ground texture (a one-off per process, as for a campaign worker's first case); medians are over all
runs. "Per core" is honest CPU time: sim_time_s over the CPU seconds of this process during the
flight loop plus every CPU second of the mapper process (its start-up included).

Last line: one JSON object with keys benchmark, missions {name: {sim_time_s, wall_time_s,
realtime_factor, outcome}}, median_realtime_factor, target_realtime_factor (motion capture; as before),
and for ptam: ptam_emav {mode: {runs: [{sim_time_s, wall_time_s, realtime_factor, cpu_s, mapper_cpu_s,
setup_cpu_s, realtime_factor_per_core, outcome}], median_realtime_factor, median_realtime_factor_per_core,
median_cpu_s, median_mapper_cpu_s}}, ptam_realtime_factor and ptam_realtime_factor_per_core (the medians
of the deterministic mode), ptam_target_realtime_factor_per_core. realtime_factor is sim_time_s /
wall_time_s of the flight loop (the summary's); cpu_s is this process's CPU over that loop, mapper_cpu_s
the mapper process's, setup_cpu_s this process's CPU outside the loop (controller design, plugins).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time
from dataclasses import replace
from pathlib import Path

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
PTAM_MODES = ("deterministic", "deterministic_process")


class LoopCpu:
    """Observer of the executive's ticks: this process's CPU time from the first tick to the last."""

    def __init__(self) -> None:
        self.first: float | None = None
        self.last = 0.0

    def __call__(self, record) -> None:
        self.last = time.process_time()
        if self.first is None:
            self.first = self.last


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def ptam_flight(mode: str) -> dict:
    """One EMAV flight with the ptam estimator in the given mapping mode, with its CPU accounting.

    The project is imported here, not at the top: the mapper process re-imports this script's top level
    when it starts, and should cost what it costs under `executive run`.
    """
    from estimators.ptam.params import PtamParams
    from executive.flight import run_mission
    from executive.mission.model import load_mission

    mission = load_mission(MISSIONS / "emav_window.yaml")
    mission = replace(mission, estimator=replace(mission.estimator, name="ptam",
                                                 params=PtamParams(mapping_mode=mode)))
    loop = LoopCpu()
    cpu0, children0 = time.process_time(), children_cpu_s()
    s = run_mission(mission, observers=[loop]).summary
    cpu, mapper_cpu = time.process_time() - cpu0, children_cpu_s() - children0
    loop_cpu = loop.last - (loop.first or loop.last)
    return {"sim_time_s": s["sim_time_s"], "wall_time_s": s["wall_time_s"], "realtime_factor": s["realtime_factor"],
            "cpu_s": round(loop_cpu, 3), "mapper_cpu_s": round(mapper_cpu, 3),
            "setup_cpu_s": round(cpu - loop_cpu, 3),
            "realtime_factor_per_core": round(s["sim_time_s"] / (loop_cpu + mapper_cpu), 2),
            "outcome": s["outcome"]}


def ptam_emav(runs: int) -> dict:
    results = {}
    for mode in PTAM_MODES:
        flights = []
        for _ in range(runs):
            f = ptam_flight(mode)
            flights.append(f)
            print(f"ptam emav_window {mode:<22} {f['outcome']:<12} {f['sim_time_s']:6.1f} s sim in "
                  f"{f['wall_time_s']:6.2f} s wall ({f['realtime_factor']}x); CPU {f['cpu_s']:.2f} s + mapper "
                  f"{f['mapper_cpu_s']:.2f} s: {f['realtime_factor_per_core']}x per core")
        results[mode] = {"runs": flights,
                         **{f"median_{k}": statistics.median(f[k] for f in flights)
                            for k in ("realtime_factor", "realtime_factor_per_core", "cpu_s", "mapper_cpu_s")}}
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("missions", nargs="*", default=["emav_window.yaml", "hover_60s.yaml", "rect_loop.yaml"],
                        help="mission files (motion capture)")
    parser.add_argument("--runs", type=int, default=3, help="ptam EMAV flights per mapping mode (0: none)")
    args = parser.parse_args()
    import cv2

    from executive.flight import run_mission
    from executive.mission.model import load_mission

    cv2.setNumThreads(1)
    results = {}
    for name in args.missions:
        s = run_mission(load_mission(MISSIONS / name), estimator_name="mocap").summary
        results[name] = {k: s[k] for k in ("sim_time_s", "wall_time_s", "realtime_factor", "outcome")}
        print(f"{name:<20} {s['outcome']:<12} {s['sim_time_s']:7.1f} s sim in {s['wall_time_s']:6.2f} s wall: "
              f"{s['realtime_factor']}x")
    median = statistics.median(r["realtime_factor"] for r in results.values()) if results else None
    report = {"benchmark": "mission_speed", "missions": results, "median_realtime_factor": median,
              "target_realtime_factor": 50.0}
    if args.runs > 0:
        ptam = ptam_emav(args.runs)
        report.update(ptam_emav=ptam, ptam_realtime_factor=ptam["deterministic"]["median_realtime_factor"],
                      ptam_realtime_factor_per_core=ptam["deterministic"]["median_realtime_factor_per_core"],
                      ptam_target_realtime_factor_per_core=8.0)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
