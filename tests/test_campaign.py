"""Campaigns: the truth-outcome classifier, estimator-side faults, the deterministic sampler, case mission
files, results and resume, and (sitl) a smoke campaign through Ray with a case re-flown in-process."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from estimators.base import PoseEstimate, TrackingQuality
from executive.campaign.plan import CampaignPlan
from executive.campaign.results import ResultStore
from executive.estimator_faults import EstimatorFault, FaultyEstimator, InjectedEstimatorFault
from executive.health import Geofence
from executive.mission.model import load_mission
from executive.mission.schema import MissionError
from executive.truth_outcome import TruthTrace, classify_truth, misreported
from hal.types import LinkHealth, SensorBatch
from tests.doubles import ScriptedEstimator

ROOT = Path(__file__).resolve().parents[1]
FENCE = Geofence(x_m=(-2.0, 6.0), y_m=(-3.0, 3.0), max_height_m=2.5)
GEAR_Z = -0.08  # the sim's landing gear height: z of a vehicle resting on the ground


def trace(*samples: tuple[float, float, bool, bool, float], x: float = 0.0) -> TruthTrace:
    """A truth trace from (t, height, on_ground, crashed, thrust) samples at x, y = 0."""
    out = TruthTrace()
    for t, height, on_ground, crashed, thrust in samples:
        out.append(t, (x, 0.0, -height), on_ground, crashed, thrust)
    return out


FLIGHT = [(0.0, 0.08, True, False, 0.0), (2.0, 0.5, False, False, 12.0), (10.0, 1.0, False, False, 11.8)]


# -- the truth outcome ---------------------------------------------------------------------------------------
def test_on_the_ground_with_the_motors_off_is_landed():
    t = trace(*FLIGHT, (20.0, 0.08, True, False, 3.0), (20.05, 0.08, True, False, 0.0))
    assert classify_truth(t, FENCE, time_limit_s=300.0) == "landed"


def test_a_crash_at_any_time_is_crashed_even_at_rest_afterwards():
    t = trace(*FLIGHT, (12.0, 0.08, True, True, 0.0), (15.0, 0.08, True, True, 0.0))
    assert classify_truth(t, FENCE) == "crashed"


def test_motors_stopped_in_the_air_is_airborne_at_end():
    t = trace(*FLIGHT, (20.0, 0.4, False, False, 0.0))
    assert classify_truth(t, FENCE) == "airborne_at_end"


def test_on_the_ground_with_the_motors_still_running_is_not_landed():
    t = trace(*FLIGHT, (20.0, 0.08, True, False, 11.0))
    assert classify_truth(t, FENCE) == "airborne_at_end"


def test_above_the_ceiling_is_a_flyaway_even_if_it_came_back():
    t = trace(*FLIGHT, (30.0, 3.0, False, False, 14.0), (60.0, 0.08, True, False, 0.0))
    assert classify_truth(t, FENCE) == "flyaway"


def test_outside_the_fence_box_is_a_flyaway():
    t = trace(*FLIGHT, x=6.5)
    assert classify_truth(t, FENCE) == "flyaway"


def test_landed_only_after_the_time_limit_is_a_timeout():
    t = trace(*FLIGHT, (300.0, 1.0, False, False, 11.8), (320.0, 0.08, True, False, 0.0))
    assert classify_truth(t, FENCE, time_limit_s=300.0) == "timeout"
    assert classify_truth(t, FENCE, time_limit_s=None) == "landed"


def test_no_trace_is_an_error():
    assert classify_truth(TruthTrace(), FENCE) == "error"


@pytest.mark.parametrize("executive, truth, expected", [
    ("landed", "landed", False), ("safe_landed", "timeout", False), ("aborted", "landed", False),
    ("safe_landed", "airborne_at_end", True), ("landed", "crashed", True), ("aborted", "flyaway", True),
    ("crashed", "airborne_at_end", False), ("crashed", "landed", True), (None, "error", False),
    ("left_geofence", "flyaway", False), ("left_geofence", "landed", True), ("safe_landed", "flyaway", True)])
def test_misreported_when_the_executive_claims_what_the_truth_contradicts(executive, truth, expected):
    assert misreported(executive, truth) is expected


# -- estimator-side faults ----------------------------------------------------------------------------------
def batch(t: float) -> SensorBatch:
    return SensorBatch(t_s=t, imu=(), frames=(), attitude=None, battery_v=12.0, link=LinkHealth(True, t), armed=True)


def fly_estimator(estimator, t_end: float = 3.0) -> list[tuple[float, PoseEstimate]]:
    delivered = []
    for k in range(int(t_end / 0.05) + 1):
        t = k * 0.05
        try:
            delivered += [(t, p) for p in estimator.update(batch(t))]
        except InjectedEstimatorFault:
            delivered.append((t, None))
    return delivered


def scripted() -> ScriptedEstimator:
    inner = ScriptedEstimator()
    inner.r_I, inner.quality = np.zeros(3), TrackingQuality.GOOD
    return inner


def test_a_pose_delay_holds_every_pose_back_in_order():
    faulty = FaultyEstimator(scripted(), (EstimatorFault("pose_delay", start_s=1.0, duration_s=0.5, delay_s=0.3),))
    delivered = fly_estimator(faulty)
    late = [(t, p) for t, p in delivered if 1.0 <= p.t_capture_s < 1.5]
    assert late and all(abs(p.t_available_s - (p.t_capture_s + 0.3)) < 1e-9 for _, p in late)
    assert all(t >= p.t_available_s - 1e-9 for t, p in delivered)
    captures = [p.t_capture_s for _, p in delivered]
    assert captures == sorted(captures) and len(captures) == 61  # none lost, none reordered


def test_an_estimator_exception_raises_only_in_its_window():
    faulty = FaultyEstimator(scripted(), (EstimatorFault("estimator_exception", start_s=1.0, duration_s=0.5),))
    raised = [t for t, p in fly_estimator(faulty) if p is None]
    assert raised == pytest.approx([1.0 + 0.05 * i for i in range(10)])


def test_mapper_death_needs_an_estimator_that_can_inject_it():
    with pytest.raises(ValueError, match="cannot inject mapper_death"):
        FaultyEstimator(scripted(), (EstimatorFault("mapper_death", start_s=1.0),))


def test_estimator_faults_are_checked_in_the_mission_file(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("name: m\nestimator_faults:\n  - {kind: pose_delay, start_s: 1.0, delay_s: 0}\n")
    with pytest.raises(MissionError, match=r"m.yaml:3:.*estimator_faults\[0\]\.delay_s"):
        load_mission(path)


# -- the sampler and case mission files ---------------------------------------------------------------------
FAULTS = ROOT / "missions" / "campaigns" / "faults.yaml"


def _case_json(case_id: int) -> str:
    plan = CampaignPlan(FAULTS)
    return plan.text(plan.case(case_id))


def test_the_same_case_is_the_same_flight_in_another_process():
    here = _case_json(417)
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from tests.test_campaign import _case_json; "
            "print(_case_json(417), end='')")
    there = subprocess.run([sys.executable, "-c", code, str(ROOT)], capture_output=True, text=True, check=True,
                           cwd=ROOT).stdout
    assert here == there
    assert here == _case_json(417)
    assert len({_case_json(i) for i in (0, 416, 417, 418, 1017)}) == 5


def test_a_case_is_a_complete_mission_file_with_its_fault(tmp_path):
    plan = CampaignPlan(FAULTS)
    for case_id in (0, 1003, 1012):
        case = plan.case(case_id)
        path = tmp_path / f"{case_id}.yaml"
        path.write_text(plan.text(case))
        mission = load_mission(path)
        assert mission.seed == case.seed and mission.estimator.name == case.estimator.name
        assert mission.backend.name == case.backend
        sim = mission.backend.params if case.backend == "sim" else mission.backend.params.emulator.sim
        faults = list(sim.faults) + list(mission.estimator_faults)
        assert [f.kind for f in faults] == [case.fault.entry["kind"]]


def test_cases_cover_missions_and_faults_evenly():
    plan = CampaignPlan(FAULTS)
    cases = [plan.case(i) for i in plan.selected_ids(estimator="ptam", limit=126)]
    assert all(c.estimator.name == "ptam" for c in cases)
    pairs = {(c.mission_index, c.fault.label) for c in cases}
    assert len(pairs) == 3 * 14  # every ptam fault on every mission, 3 times each
    assert all(f.magnitude_range[0] <= c.fault.magnitude <= f.magnitude_range[1]
               for c in cases for f in plan.campaign.faults if f.name == c.fault.label)


def test_a_bad_campaign_file_names_file_line_and_key(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(FAULTS.read_text().replace("../", str(ROOT / "missions") + "/")
                    .replace("magnitude: [0.5, 2.0]}", "magnitude: [2.0, 0.5]}"))
    with pytest.raises(MissionError, match=r"c.yaml:\d+:\d+: faults\[6\]\.magnitude: needs"):
        CampaignPlan(path)


@pytest.mark.parametrize("old, new, error", [
    ("magnitude: [0.2, 0.8]", "magnitude: [0.2, 1.5]", r"faults\[1\]\.magnitude\[1\]: must be in \(0, 1\), got 1.5"),
    ("magnitude: [0.02, 0.3]", "magnitude: [0.02, 3.0]", r"faults\[11\]\.magnitude\[1\]: must be in \(0, 2\], got 3"),
    ("duration_s: [0.1, 5.0]}", "duration_s: [0.1, 1e9]}", r"faults\[10\]\.duration_s\[1\]: must be in \[0.001, 86400\]"),
    ("cases: 300", "cases: -1", r"estimators\[1\]\.cases: must be in \[0, 1000000\], got -1"),
    ("seed: 2026", "seed: 99999999999999999999", r"seed: must be in \[0, 1000000000\], got an integer of ~"),
])
def test_every_number_of_a_campaign_file_has_a_stated_range(tmp_path, old, new, error):
    """A fault's magnitude is bounded by the range of the field it becomes (occlusion fraction, pose delay)."""
    path = tmp_path / "c.yaml"
    text = FAULTS.read_text().replace("../", str(ROOT / "missions") + "/")
    assert old in text
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(MissionError, match=r"c.yaml:\d+:\d+: " + error):
        CampaignPlan(path)


# -- results ----------------------------------------------------------------------------------------------
def _row(case_id: int, truth: str = "landed") -> dict:
    from executive.campaign.results import SCHEMA

    row = {name: None for name in SCHEMA.names}
    row.update(case_id=case_id, truth_outcome=truth, misreported=False, confident_wrong_pose=False)
    return row


def test_results_survive_an_interruption_and_resume(tmp_path):
    identity = {"name": "c", "fingerprint": "abc"}
    store = ResultStore(tmp_path, identity, batch_rows=2)
    for i in range(3):
        store.add(_row(i))
    assert len(list((tmp_path / "results").glob("part-*.parquet"))) == 1  # the third row is still buffered
    store.flush()
    reopened = ResultStore(tmp_path, identity)
    assert reopened.done_ids() == {0, 1, 2}
    reopened.add(_row(1, "crashed"))
    reopened.flush()
    assert [r["truth_outcome"] for r in ResultStore(tmp_path, identity).rows()] == ["landed", "crashed", "landed"]
    with pytest.raises(ValueError, match="choose another --out"):
        ResultStore(tmp_path, {"name": "c", "fingerprint": "changed"})


# -- flights ------------------------------------------------------------------------------------------------
SMOKE = """name: smoke
seed: 42
missions: [{path: hover_short.yaml}]
estimators: [{name: mocap, cases: 12}]
backends: [{name: sim, weight: 4}, {name: mavlink}]
faults:
  - {kind: link_drop, start_s: [4, 6], duration_s: [0.1, 3.0]}
  - {kind: gusts, start_s: [4, 6], duration_s: [2, 4], magnitude: [0.5, 2.0]}
  - {kind: imu_accel_bias, start_s: [4, 6], magnitude: [0.05, 0.5], axis: z}
  - {kind: pose_delay, start_s: [4, 6], duration_s: [0.5, 2], magnitude: [0.05, 0.3]}
  - {kind: estimator_exception, start_s: [4, 6], duration_s: [0.05, 1.0]}
  - {kind: imu_gyro_bias, start_s: [4, 6], magnitude: [0.01, 0.05]}
"""
HOVER_SHORT = """name: hover_short
seed: 1
mission:
  takeoff_height_m: 1.0
  waypoints: [{xy_m: [0.0, 0.0], height_m: 1.0, dwell_s: 3.0}]
max_time_s: 40
"""


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("campaign")
    (folder / "hover_short.yaml").write_text(HOVER_SHORT)
    (folder / "smoke.yaml").write_text(SMOKE)
    return folder


def test_a_case_flown_twice_in_process_gives_the_same_row(smoke):
    from executive.campaign.case import fly_case

    plan = CampaignPlan(smoke / "smoke.yaml")
    rows = [fly_case("smoke", "hover_short", plan.case(4), plan.text(plan.case(4)), smoke / f"twice{k}")
            for k in range(2)]
    for row in rows:
        row.pop("wall_time_s"), row.pop("run_dir")
    assert rows[0] == rows[1] and rows[0]["truth_outcome"] in ("landed", "timeout")
    summary = json.loads((smoke / "twice0" / "summary.json").read_text())
    assert summary["truth_outcome"] == rows[0]["truth_outcome"]
    assert not list((smoke / "twice0").glob("*.rrd")) and not (smoke / "twice0" / "flight.mcap").exists()


@pytest.mark.sitl
def test_a_smoke_campaign_through_ray_judges_every_case_and_refies_one_identically(smoke, capsys):
    from executive.cli import main

    out = smoke / "out"
    assert main(["campaign", str(smoke / "smoke.yaml"), "--out", str(out), "--workers", "2"]) == 0
    rows = ResultStore(out, CampaignPlan(smoke / "smoke.yaml").identity).rows()
    assert [r["case_id"] for r in rows] == list(range(12))
    assert all(r["truth_outcome"] in ("landed", "crashed", "airborne_at_end", "flyaway", "timeout") for r in rows)
    assert all(not math.isnan(r["fault_magnitude"]) and r["sim_time_s"] > 0 for r in rows)
    report = (out / "report.md").read_text()
    assert "| mocap | 12 |" in report and (out / "crash_map.png").stat().st_size > 0
    assert (out / "outcome_vs_magnitude_mocap.png").exists()
    assert all((Path(r["run_dir"]) / "mission.yaml").exists() for r in rows)
    capsys.readouterr()
    assert main(["campaign", str(smoke / "smoke.yaml"), "--out", str(out), "--case", "7"]) == 0
    assert "identical to the campaign's row" in capsys.readouterr().out
    assert (out / "debug" / "00007" / "flight.mcap").exists()
    assert main(["campaign", str(smoke / "smoke.yaml"), "--out", str(out)]) == 0  # all done: nothing to fly
    assert "0 to fly" in capsys.readouterr().out
