"""The estimator contract: one test class every estimator plugin must pass (mocap, ptam, replay).

A test module subclasses `EstimatorContract` and implements `make(sim)`. `SimPilot` flies the simulated
vehicle (a blind takeoff, then a PD loop on the simulator's own state, which the estimator under test
never sees) and hands every sensor batch to the estimator, recording its estimates and ground truth.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import pytest

from estimators.base import CapabilityMissing, Estimator, EstimatorSnapshot, MapInfo, PoseEstimate, PoseFlag
from estimators.base import RealignResult, TrackingQuality
from hal.sim.backend import SimBackend, SimParams
from hal.types import AttitudeCommand, LinkHealth, SensorBatch
from hal.world import World

TICK_S = 0.05


class SimPilot:
    """Flies the sim with its own state; records (estimate, truth at capture) for the estimator under test."""

    def __init__(self, make_estimator: Callable[[SimBackend], Estimator], seed: int = 3,
                 sim_params: SimParams | None = None, prepare: Callable[[SimBackend], None] | None = None,
                 world: World | None = None) -> None:
        self.sim = SimBackend(sim_params or SimParams(), seed=seed, world=world)
        if prepare is not None:
            prepare(self.sim)
        self.estimator = make_estimator(self.sim)
        self.poses: list[PoseEstimate] = []
        self.truth: list = []
        self.steps: list[tuple[float, list[PoseEstimate]]] = []  # (batch time, estimates) per tick
        self.k = 0

    def _command(self, target: np.ndarray) -> AttitudeCommand:
        s = self.sim.body.state
        m, g = self.sim.vehicle.mass_kg, self.sim.vehicle.g_m_s2
        a = np.clip(2.0 * (target - np.array(s[0:3])) - 2.5 * np.array(s[3:6]), -3.0, 3.0)
        force = m * (a - np.array([0.0, 0.0, g]))
        thrust = float(np.linalg.norm(force))
        z_b = -force / thrust
        yaw = s[10]
        y_b = np.cross(z_b, [math.cos(yaw), math.sin(yaw), 0.0])
        y_b /= np.linalg.norm(y_b)
        R = np.column_stack((np.cross(y_b, z_b), y_b, z_b))
        return AttitudeCommand(math.atan2(R[2, 1], R[2, 2]), math.asin(-R[2, 0]), -yaw, thrust)

    def _step(self, command: AttitudeCommand | None) -> None:
        self.k += 1
        if command is not None:
            self.sim.write(command)
        self.sim.clock().sleep_until(self.k * TICK_S)
        batch = self.sim.read()
        poses = self.estimator.update(batch)
        self.steps.append((batch.t_s, poses))
        for pose in poses:
            self.poses.append(pose)
            self.truth.append(self.sim.evaluation_channel().at(pose.t_capture_s))

    def takeoff(self, timeout_s: float = 6.0) -> "SimPilot":
        """Ramp thrust at level attitude, as the executive's blind takeoff does, until a GOOD estimate."""
        self.sim.arm()
        for _ in range(10):
            self._step(AttitudeCommand.idle())
        t0 = self.k * TICK_S
        while self.k * TICK_S - t0 < timeout_s:
            ratio = min(1.25, 0.6 + 0.25 * (self.k * TICK_S - t0))
            self._step(AttitudeCommand(0.0, 0.0, 0.0, ratio * self.sim.vehicle.hover_thrust_n))
            if self.poses and self.poses[-1].quality is TrackingQuality.GOOD:
                return self
        raise AssertionError("the estimator never tracked during the blind takeoff")

    def legs(self, plan: list[tuple[tuple[float, float, float], float]]) -> "SimPilot":
        for target, duration in plan:
            for _ in range(int(round(duration / TICK_S))):
                self._step(self._command(np.array(target, float)))
        return self

    def errors(self, qualities=(TrackingQuality.GOOD,)) -> np.ndarray:
        return np.array([np.linalg.norm(p.r_I - t.r_I) for p, t in zip(self.poses, self.truth)
                         if p.has_pose and p.quality in qualities])

    def close(self) -> None:
        self.estimator.close()


class EstimatorContract:
    """What the executive relies on from every estimator."""

    good_pose_tolerance_m = 0.10  # a GOOD pose further than this from truth is a confident wrong pose

    def make(self, sim: SimBackend) -> Estimator:
        raise NotImplementedError

    @pytest.fixture(scope="class")
    @classmethod
    def flight(cls):
        pilot = SimPilot(cls().make).takeoff().legs([((0.0, 0.0, -1.0), 2.0), ((0.3, 0.0, -1.0), 2.0)])
        yield pilot
        pilot.close()

    def test_estimates_are_well_formed(self, flight):
        assert flight.poses
        for p in flight.poses:
            assert isinstance(p.quality, TrackingQuality) and p.t_available_s >= p.t_capture_s
            assert all(isinstance(f, PoseFlag) for f in p.flags)
            if p.has_pose:
                assert p.r_I.shape == (3,) and np.all(np.isfinite(p.r_I))
                assert np.allclose(p.R_IH @ p.R_IH.T, np.eye(3), atol=1e-6) and np.linalg.det(p.R_IH) > 0.0

    def test_estimates_come_oldest_first_and_never_from_the_future(self, flight):
        times = [p.t_capture_s for p in flight.poses]
        assert times == sorted(times)
        for t_batch, poses in flight.steps:
            assert all(p.t_capture_s <= t_batch + 1e-9 for p in poses)

    def test_good_poses_are_near_the_truth(self, flight):
        good = flight.errors()
        assert len(good) > 20 and good.max() < self.good_pose_tolerance_m

    def test_an_empty_batch_is_accepted(self, flight):
        t = flight.sim.time_s
        empty = SensorBatch(t, (), (), None, None, LinkHealth(True, t), True)
        assert isinstance(flight.estimator.update(empty), list)

    def test_realign_and_the_optional_capabilities_answer_safely(self, flight, tmp_path):
        est = flight.estimator
        result = est.realign()
        assert isinstance(result, RealignResult) and np.asarray(result.delta_r_I).shape == (3,)
        assert isinstance(est.map_info(), MapInfo)
        snapshot = est.snapshot()
        assert snapshot is None or isinstance(snapshot, EstimatorSnapshot)
        with pytest.raises(CapabilityMissing):
            est.inject_fault("no_such_fault")
        if not type(est).builds_maps:
            with pytest.raises(CapabilityMissing):
                est.save_map(tmp_path / "map")
            with pytest.raises(CapabilityMissing):
                est.load_map(tmp_path / "map")

    def test_restart_says_whether_there_was_anything_to_restart(self):
        pilot = SimPilot(self.make)
        try:
            assert isinstance(pilot.estimator.restart_bootstrap(), bool)
        finally:
            pilot.close()

    def test_close_is_idempotent(self):
        pilot = SimPilot(self.make)
        pilot.close()
        pilot.close()


class MapBuildingContract(EstimatorContract):
    """For estimators with `builds_maps`: the map they build survives a save and a load."""

    def test_a_saved_map_loads_into_a_new_estimator(self, flight, tmp_path):
        est = flight.estimator
        info = est.map_info()
        assert type(est).builds_maps and info.keyframes > 0
        est.save_map(tmp_path / "map")
        fresh = self.make(SimBackend(SimParams(), seed=4))
        try:
            fresh.load_map(tmp_path / "map")
            assert fresh.map_info().keyframes == info.keyframes
        finally:
            fresh.close()
