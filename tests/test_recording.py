"""Flight recording: MCAP log round trip, deterministic replay, killed runs, rerun recording, plots, EuRoC."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from estimators.base import Estimator, EstimatorContext
from estimators.mocap.estimator import MocapEstimator
from executive.cli import main
from executive.flight import Outputs, run_mission
from executive.flightlog import TOPICS, decode_pose, encode_pose, load_steps, read_log
from executive.mission.model import load_mission
from executive.plot import plot_log
from executive.replay import ReplayClock, ReplayEstimator, replay
from hal.sim.backend import SimBackend
from tests.estimator_contract import EstimatorContract, SimPilot
from tests.shipped import mocap_mission

REPO = Path(__file__).resolve().parents[1]
MISSIONS = REPO / "missions"


def short_hover(dwell_s: float = 8.0):
    mission = mocap_mission(MISSIONS / "hover_60s.yaml")
    wp = dataclasses.replace(mission.mission.waypoints[0], dwell_s=dwell_s)
    return dataclasses.replace(mission, mission=dataclasses.replace(mission.mission, waypoints=(wp,)))


@pytest.fixture(scope="module")
def emav_flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("emav")
    path = MISSIONS / "emav_window.yaml"
    result = run_mission(mocap_mission(path), mission_path=path,
                         outputs=Outputs(log_path=out / "flight.mcap", rerun_mode="save",
                                         rerun_target=str(out / "flight.rrd")))
    return result, out


def test_the_log_reads_back_the_same_records(emav_flight):
    result, out = emav_flight
    info, steps, truth = load_steps(out / "flight.mcap")
    records = result.recorder.records
    assert info["mission_path"].endswith("emav_window.yaml") and info["estimator"] == "mocap"
    assert len(steps) == len(records) == len(truth)
    for step, record in zip(steps, records):
        assert step["t_s"] == record.t_s and step["state"] == record.state and step["action"] == record.action
        logged = [decode_pose(p) for p in step["poses"]]
        assert len(logged) == len(record.poses)
        for a, b in zip(logged, record.poses):
            assert a.t_capture_s == b.t_capture_s and a.quality is b.quality
            assert (a.r_I is None and b.r_I is None) or np.array_equal(a.r_I, b.r_I)
        if record.command is not None:
            assert step["command"] == [record.command.roll_rad, record.command.pitch_rad,
                                       record.command.yaw_rate_rad_s, record.command.thrust_n]
        assert len(step["batch"]["imu"]) == len(record.batch.imu)


def test_replay_of_the_emav_flight_gives_an_identical_decision_trace(emav_flight):
    result, out = emav_flight
    assert result.summary["outcome"] == "landed"
    report = replay(out / "flight.mcap")
    assert report.identical, report.first_difference
    assert report.steps_replayed == report.steps_logged == len(result.recorder.records)


def test_replay_notices_a_tampered_log(emav_flight, tmp_path):
    """The comparison is real: change one logged pose and the trace must differ."""
    from mcap.writer import Writer

    from executive.flightlog import read_log

    _, out = emav_flight
    tampered = tmp_path / "tampered.mcap"
    with open(tampered, "wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("executive.Object", "jsonschema", b'{"type": "object"}')
        channels: dict[str, int] = {}
        changed = False
        import json

        for m in read_log(out / "flight.mcap"):
            if m.topic not in channels:
                channels[m.topic] = writer.register_channel(m.topic, "json", schema)
            data = m.data
            if m.topic == "/executive/step" and not changed and data["state"] == "flight_waypoint" and data["poses"]:
                pose = data["poses"][-1]
                if pose["r_I"] is not None:
                    pose["r_I"][1] += 0.5
                    changed = True
            writer.add_message(channels[m.topic], int(m.t_s * 1e9), json.dumps(data).encode(), int(m.t_s * 1e9))
        writer.finish()
    assert changed
    report = replay(tampered)
    assert not report.identical and report.first_difference


def test_the_rerun_recording_reads_back_with_rerun_s_own_reader(emav_flight):
    from rerun.chunk import RrdReader

    _, out = emav_flight
    reader = RrdReader(out / "flight.rrd")
    assert [e.application_id for e in reader.recordings()] == ["mav_executive"]
    summary = str(reader.store().summary())
    for entity in ("/world/camera/image", "/world/estimate", "/world/truth", "/world/setpoint", "/world/walls/0",
                   "/plots/thrust_n", "/plots/error/x_m", "/log/state", "/world/waypoints"):
        assert entity in summary, entity
    rows: dict[str, str] = {}
    for line in summary.splitlines():  # an entity's chunks, joined
        rows[line.split(" rows=")[0]] = rows.get(line.split(" rows=")[0], "") + line
    assert "Pinhole:image_from_camera" in rows["/world/camera/image"]  # the image placed in 3D...
    assert "Transform3D:" in rows["/world/camera"]  # ...at the camera's estimated pose
    (blueprint,) = reader.blueprints()
    layout = str(reader.store(store=blueprint).summary())
    views = [line for line in layout.splitlines() if line.startswith("/view/") and "ViewContents" not in line]
    assert len(views) == 4 and layout.count("ContainerBlueprint:container_kind") == 2  # 3D | camera, error, log


def test_a_ptam_flight_shows_its_features_and_map_in_the_rerun_recording(tmp_path):
    """The viewer path of a vision flight: the estimator's snapshot (features, map in I) reaches the recording."""
    from rerun.chunk import RrdReader

    path = tmp_path / "mission.yaml"
    path.write_text("name: hover_short\nseed: 3\nestimator: {name: ptam}\nmission:\n  takeoff_height_m: 1.0\n"
                    "  waypoints:\n    - {xy_m: [0.0, 0.0], height_m: 1.0, dwell_s: 2.0}\n")
    result = run_mission(load_mission(path), mission_path=path,
                         outputs=Outputs(rerun_mode="save", rerun_target=str(tmp_path / "flight.rrd")))
    assert result.summary["outcome"] == "landed"
    summary = str(RrdReader(tmp_path / "flight.rrd").store().summary())
    for entity in ("/world/camera/image/features", "/world/map/points", "/world/map/keyframes"):
        assert entity in summary, entity
    frusta = [line for line in summary.splitlines() if line.startswith("/world/map/keyframes/")]
    assert frusta and all("Pinhole:image_from_camera" in line and "Transform3D:mat3x3" in line for line in frusta)


def test_plots_are_written_and_not_empty(emav_flight, tmp_path):
    _, out = emav_flight
    written = plot_log(out / "flight.mcap", tmp_path)
    assert {p.name for p in written} == {"position.png", "trajectory.png", "error.png", "states.png", "thrust.png"}
    assert all(p.stat().st_size > 15_000 for p in written)


def test_the_figures_rms_and_shaded_states_are_the_logs(emav_flight):
    """position.png's legend RMS (tracked flight, to the setpoint) recomputed from the log's own numbers."""
    from executive.plot import state_runs, tracked_errors

    result, out = emav_flight
    _, steps, truth = load_steps(out / "flight.mcap")
    est, gt = tracked_errors(steps, truth)
    flying = [(s, t) for s, t in zip(steps, truth) if s["state"].startswith("flight") and s["poses"]
              and s["poses"][-1]["r_I"] is not None and s["setpoint_r_I"] is not None]
    expect_est = [np.subtract(s["poses"][-1]["r_I"], s["setpoint_r_I"]) for s, _ in flying]
    expect_gt = [np.subtract(t["r_I"], s["setpoint_r_I"]) for s, t in flying]
    assert est == pytest.approx(np.array(expect_est)) and gt == pytest.approx(np.array(expect_gt))
    runs = state_runs(steps)
    assert [state for state, _, _ in runs] == [state for _, state in result.summary["states"]]
    assert all(a[2] == b[1] for a, b in zip(runs, runs[1:]))  # each stay ends where the next begins


@pytest.fixture(scope="module")
def killed_log(tmp_path_factory) -> Path:
    """The flight log of a run killed (SIGKILL) in the middle of the hover."""
    out = tmp_path_factory.mktemp("killed")
    proc = subprocess.Popen([sys.executable, "-m", "executive.cli", "run", str(MISSIONS / "hover_60s.yaml"),
                             "--estimator", "mocap", "--out", str(out), "--no-rerun"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = out / "flight.mcap"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 400_000):
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    return log


def test_a_killed_run_leaves_a_readable_log(killed_log):
    info, steps, _ = load_steps(killed_log)
    assert info["mission_path"].endswith("hover_60s.yaml")
    assert len(steps) > 50
    times = [s["t_s"] for s in steps]
    assert times == sorted(times)


def test_replay_of_a_killed_run_says_the_log_is_truncated(killed_log, emav_flight, capsys):
    _, steps, _ = load_steps(killed_log)
    assert main(["replay", str(killed_log)]) == 0
    n = len(steps)
    assert capsys.readouterr().out.splitlines()[-1] == (
        f"{killed_log}: decision trace identical over {n} of {n} steps (log truncated at step {n}: the run was killed)")
    _, out = emav_flight
    assert not replay(out / "flight.mcap").truncated


def test_log_recover_writes_a_copy_the_standard_mcap_reader_opens(killed_log, tmp_path, capsys):
    from mcap.reader import make_reader

    with open(killed_log, "rb") as f, pytest.raises(Exception):
        list(make_reader(f).iter_messages())  # what standard tools do with the cut log
    messages = list(read_log(killed_log))
    steps = sum(m.topic == "/executive/step" for m in messages)
    recovered = tmp_path / "recovered.mcap"
    assert main(["log", "recover", str(killed_log), "--out", str(recovered)]) == 0
    assert capsys.readouterr().out.strip() == (f"wrote {recovered}: {len(messages)} messages, {steps} steps, indexed "
                                               f"({killed_log} was cut by a kill after step {steps})")
    with open(recovered, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        read = [(channel.topic, message.log_time, message.data) for _, channel, message in reader.iter_messages()]
        assert [m.name for m in reader.iter_metadata()] == ["executive.recovered"]
    assert summary.statistics.message_count == len(messages) == len(read)
    assert summary.chunk_indexes and sorted(c.topic for c in summary.channels.values()) == sorted(TOPICS)
    assert [(t, json.loads(d)) for t, _, d in read] == [(m.topic, m.data) for m in messages]
    assert [round(lt / 1e9, 9) for _, lt, _ in read] == [round(m.t_s, 9) for m in messages]
    assert replay(recovered).identical and not replay(recovered).truncated


def test_log_recover_refuses_what_it_cannot_recover(killed_log, tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("not a log\n")
    for argv in (["log", "recover", str(tmp_path / "notes.txt"), "--out", str(tmp_path / "x.mcap")],
                 ["log", "recover", str(tmp_path / "absent.mcap")],
                 ["log", "recover", str(tmp_path)],
                 ["log", "recover", str(killed_log), "--out", str(killed_log)]):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
    assert killed_log.stat().st_size > 400_000
    default = main(["log", "recover", str(killed_log)])
    assert default == 0 and (killed_log.parent / "flight.recovered.mcap").is_file()


def test_a_flight_records_a_euroc_dataset(tmp_path):
    root = tmp_path / "euroc"
    result = run_mission(short_hover(2.0), outputs=Outputs(dataset_dir=root))
    assert result.summary["outcome"] == "landed"
    mav0 = root / "mav0"
    with open(mav0 / "cam0" / "data.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0][0].startswith("#timestamp")
    assert len(rows) - 1 == sum(r.frame_count for r in result.recorder.records)
    assert all((mav0 / "cam0" / "data" / r[1]).is_file() for r in rows[1:10])
    with open(mav0 / "imu0" / "data.csv") as f:
        imu = list(csv.reader(f))[1:]
    assert len(imu) == sum(r.imu_count for r in result.recorder.records)
    gt = np.loadtxt(mav0 / "state_groundtruth_estimate0" / "data.csv", delimiter=",", comments="#")
    assert gt.shape == (len(imu), 11) and np.allclose(np.linalg.norm(gt[:, 4:8], axis=1), 1.0)
    import yaml

    sensor = yaml.safe_load((mav0 / "cam0" / "sensor.yaml").read_text())
    assert sensor["resolution"] == [752, 480] and sensor["distortion_model"] == "equidistant"  # the realistic fisheye


def test_run_dataset_estimate_and_evo_close_the_round_trip(tmp_path, capsys):
    """`run --dataset` -> `estimate --dataset` -> evo's APE against the dataset's own ground truth."""
    from evo.core import metrics, sync
    from evo.tools import file_interface

    root = tmp_path / "euroc"
    result = run_mission(short_hover(3.0), outputs=Outputs(dataset_dir=root))
    assert result.summary["outcome"] == "landed"
    out = tmp_path / "est.tum"
    assert main(["estimate", "--dataset", str(root), "--out", str(out), "-q"]) == 0
    assert "metric (IMU)" in capsys.readouterr().out
    truth = file_interface.read_euroc_csv_trajectory(str(root / "mav0" / "state_groundtruth_estimate0" / "data.csv"))
    estimate = file_interface.read_tum_trajectory_file(str(out))
    assert estimate.num_poses > 50
    truth, estimate = sync.associate_trajectories(truth, estimate, max_diff=0.003)
    estimate.align(truth, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((truth, estimate))
    assert ape.get_statistic(metrics.StatisticsType.rmse) < 0.03


@pytest.mark.sitl
def test_replay_re_runs_the_estimator_on_logged_frames(tmp_path):
    """The ptam estimator, re-run on the logged camera frames and IMU, reproduces the decision trace."""
    path = tmp_path / "mission.yaml"
    path.write_text("name: hover_short\nseed: 3\nestimator: {name: ptam}\nmission:\n  takeoff_height_m: 1.0\n"
                    "  waypoints:\n    - {xy_m: [0.0, 0.0], height_m: 1.0, dwell_s: 3.0}\n")
    mission = load_mission(path)
    log = tmp_path / "flight.mcap"
    result = run_mission(mission, mission_path=path, outputs=Outputs(log_path=log, log_frames_every=1))
    assert result.summary["outcome"] == "landed"
    report = replay(log, estimator_name="ptam")
    assert report.identical, report.first_difference
    with pytest.raises(ValueError, match="ground truth"):
        replay(log, estimator_name="mocap")


class TestReplayEstimatorContract(EstimatorContract):
    """The replay estimator hands back a recorded mocap flight of the same seed and plan, step by step."""

    def make(self, sim: SimBackend) -> Estimator:
        def mocap(s: SimBackend) -> MocapEstimator:
            return MocapEstimator(None, EstimatorContext(s.vehicle, 3, s.camera_calibration(), s.evaluation_channel()))

        recorded = SimPilot(mocap).takeoff().legs([((0.0, 0.0, -1.0), 2.0), ((0.3, 0.0, -1.0), 2.0)])
        steps = [{"t_s": t, "poses": [encode_pose(p) for p in poses], "estimator_error": None, "realign": None}
                 for t, poses in recorded.steps]
        return _FollowingReplay(steps, ReplayClock([s["t_s"] for s in steps]))


class _FollowingReplay(ReplayEstimator):
    """A replay whose clock follows the batches it is given (the contract's pilot drives the sim, not the log)."""

    def update(self, batch):
        self._clock.sleep_until(batch.t_s)
        return super().update(batch)


def test_rerun_serve_keeps_serving_after_the_flight_until_ctrl_c(tmp_path):
    """`--rerun serve` prints its URL, flies, and then keeps the stream up on loopback until SIGINT."""
    import socket

    path = tmp_path / "mission.yaml"
    path.write_text("name: hover_short\nseed: 3\nmission:\n  takeoff_height_m: 1.0\n"
                    "  waypoints:\n    - {xy_m: [0.0, 0.0], height_m: 1.0, dwell_s: 1.0}\n")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    # Ctrl-C as in a terminal: a test run started in the background (`pytest &`) ignores SIGINT, and its children
    # would inherit that and never see the interrupt.
    proc = subprocess.Popen([sys.executable, "-m", "executive", "run", str(path), "--out", str(tmp_path / "out"),
                             "--rerun", "serve", "--rerun-bind", f"127.0.0.1:{port}", "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("rerun: still serving"):
                break
        assert lines and lines[-1].startswith(f"rerun: still serving the flight on rerun+http://127.0.0.1:{port}"), lines
        assert lines[0].startswith(f"rerun: serving on rerun+http://127.0.0.1:{port}")
        assert any(line.startswith("mission hover_short: landed") for line in lines)
        time.sleep(1.0)
        with socket.create_connection(("127.0.0.1", port), timeout=5.0):
            pass  # still listening after the flight
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        rest = proc.communicate(timeout=30)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 0 and "rerun: stopped serving" in rest


# -- the log as a data set: schemas, Foxglove topics, clock, compression, the earlier format ---------------------------
def _messages_with_schemas(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(schema, channel, message) for schema, channel, message in reader.iter_messages()]
    return summary, messages


def test_every_message_validates_against_the_json_schema_of_its_channel(emav_flight):
    import jsonschema

    from executive.flightlog import SCHEMAS

    _, out = emav_flight
    summary, messages = _messages_with_schemas(out / "flight.mcap")
    named = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding, c.message_encoding)
             for c in summary.channels.values()}
    assert named == {topic: (name, "jsonschema", "json") for topic, name in TOPICS.items()}
    validators = {}
    counts: dict[str, int] = {}
    for schema, channel, message in messages:
        if schema.id not in validators:
            document = json.loads(schema.data)
            assert document == json.loads(json.dumps(SCHEMAS[schema.name]))
            jsonschema.Draft202012Validator.check_schema(document)
            validators[schema.id] = jsonschema.Draft202012Validator(document)
        errors = list(validators[schema.id].iter_errors(json.loads(message.data)))
        assert not errors, (channel.topic, errors[0].message)
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
    steps = counts["/executive/step"]
    assert counts["/sim/truth"] == counts["/pose/truth"] == steps and counts["/mission"] == counts["/scene/world"] == 1
    assert counts["/executive/log"] == len(emav_flight[0].summary["transitions"])
    assert counts["/tf"] == 1 + counts["/pose/estimate"] + steps  # map -> world, then body and body_truth
    step_validator = jsonschema.Draft202012Validator(SCHEMAS["executive.Step"])
    logged = [json.loads(m.data) for _, c, m in messages if c.topic == "/executive/step"]
    bad = next(s for s in logged if s["batch"]["imu"] and s["command"])
    assert not list(step_validator.iter_errors(bad))
    bad["batch"]["imu"][0] = bad["batch"]["imu"][0][:6]  # a schema that judges: one IMU value short
    assert list(step_validator.iter_errors(bad))
    bad = next(s for s in logged if s["command"])
    bad["command"] = ["0.1", 0, 0, 11.0]  # a number written as any string but nan / inf
    assert list(step_validator.iter_errors(bad))


def test_log_time_is_wall_clock_from_the_start_with_sim_time_inside_and_chunks_are_zstd(emav_flight):
    _, out = emav_flight
    summary, messages = _messages_with_schemas(out / "flight.mcap")
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    mission = json.loads(next(m.data for _, c, m in messages if c.topic == "/mission"))
    start = mission["wall_start_ns"]
    assert abs(start / 1e9 - time.time()) < 3600  # the date of the flight, not 1970
    for _, channel, message in messages:
        if channel.topic in ("/executive/step", "/sim/truth"):
            t_s = json.loads(message.data)["t_s"]
            assert message.log_time == start + round((t_s - mission["sim_start_s"]) * 1e9)
        elif channel.topic.startswith("/pose/"):
            stamp = json.loads(message.data)["timestamp"]
            assert stamp["sec"] * 1_000_000_000 + stamp["nsec"] == message.log_time


def test_the_foxglove_topics_carry_the_pose_the_world_and_the_state_changes(emav_flight):
    from scipy.spatial.transform import Rotation

    result, out = emav_flight
    _, messages = _messages_with_schemas(out / "flight.mcap")
    by_topic: dict[str, list[dict]] = {}
    for _, channel, message in messages:
        by_topic.setdefault(channel.topic, []).append(json.loads(message.data))
    first_tf = by_topic["/tf"][0]
    assert (first_tf["parent_frame_id"], first_tf["child_frame_id"]) == ("map", "world")
    assert first_tf["rotation"] == {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}  # z up over z down
    step = next(s for s in by_topic["/executive/step"] if s["state"] == "flight_waypoint" and s["poses"])
    pose = step["poses"][-1]
    shown = next(p for p in by_topic["/pose/estimate"] if p["pose"]["position"]["x"] == pose["r_I"][0]
                 and p["pose"]["position"]["y"] == pose["r_I"][1])
    q = shown["pose"]["orientation"]
    R = Rotation.from_quat([q["x"], q["y"], q["z"], q["w"]]).as_matrix()
    assert R == pytest.approx(np.array(pose["R_IH"]).reshape(3, 3), abs=1e-9)
    (scene,) = by_topic["/scene/world"]
    ids = [e["id"] for e in scene["entities"]]
    assert ids == ["wall_0", "wall_1", "wall_2", "wall_3", "box_0", "box_1", "geofence", "waypoints"]
    (rim,) = scene["entities"][0]["lines"]
    centre = np.mean([[p["x"], p["y"], p["z"]] for p in rim["points"]], axis=0)
    assert rim["type"] == 1 and centre == pytest.approx([3.0, 0.0, -1.0], abs=1e-9)  # the window, 1 m up
    texts = [m["message"] for m in by_topic["/executive/log"]]
    assert [t.split(" ", 2)[2] for t in texts] == [f"{s} -> {d} ({tr}: {why})"
                                                   for _, s, d, tr, why in result.summary["transitions"]]


def test_a_log_of_the_earlier_format_still_replays_identically(emav_flight, tmp_path):
    """Uncompressed, `{"type": "object"}` schemas, sim-time log times, no Foxglove topics, no safe_thrust_n."""
    from mcap.writer import CompressionType, Writer

    _, out = emav_flight
    old = tmp_path / "old.mcap"
    with open(old, "wb") as f:
        writer = Writer(f, chunk_size=16 * 1024, compression=CompressionType.NONE)
        writer.start(profile="", library="mav-executive")
        schema = writer.register_schema("executive.Object", "jsonschema", b'{"type": "object"}')
        channels = {t: writer.register_channel(t, "json", schema) for t in ("/mission", "/executive/step", "/sim/truth")}
        for m in read_log(out / "flight.mcap", frozenset(channels)):
            data = {k: v for k, v in m.data.items() if k not in ("safe_thrust_n", "wall_start_ns", "sim_start_s")}
            ns = round(data.get("t_s", 0.0) * 1e9)
            writer.add_message(channels[m.topic], log_time=ns, data=json.dumps(data).encode(), publish_time=ns)
        writer.finish()
    report = replay(old)
    assert report.identical and report.steps_replayed == report.steps_logged > 500 and not report.truncated
