"""The `executive` command line: plugins, validate, graph, and one-line errors for bad input.

Bad arguments, paths and links fail before anything flies: the `no_flight` fixture makes any flight
or survey raise, so a check that comes too late fails the test at once.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from executive.cli import main

REPO = Path(__file__).resolve().parents[1]
HOVER = str(REPO / "missions" / "hover_60s.yaml")
HEX_KEY = "5a" * 32


def test_plugins_lists_the_sim_backend_and_the_mocap_estimator(capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert any(line.startswith("backend") and " sim " in line for line in out.splitlines())
    assert any(line.startswith("estimator") and " mocap " in line for line in out.splitlines())
    assert any(line.startswith("controller") and " lqg " in line for line in out.splitlines())
    assert "FAILED" not in out


def test_validate_accepts_the_shipped_missions(capsys):
    for mission in sorted((REPO / "missions").glob("*.yaml")):
        assert main(["validate", str(mission)]) == 0
    assert capsys.readouterr().out.count(": ok") >= 3


def test_validate_rejects_bad_input_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nbackend:\n  name: warp\n")
    assert main(["validate", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.yaml:3:" in err and "unknown backend 'warp'" in err


def test_run_with_an_unknown_backend_is_a_one_line_error_and_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "runs" / "first"
    assert main(["run", HOVER, "--backend", "warp", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: unknown backend 'warp'") and "\n" not in err
    assert not (tmp_path / "runs").exists()  # the run created runs/first and removed both again


def test_graph_prints_mermaid_from_the_live_machine(tmp_path, capsys):
    import shutil

    if shutil.which("dot") is None:
        if __import__("os").environ.get("CI"):
            pytest.fail("graphviz's dot is missing: .ci/run installs the Debian package graphviz")
        pytest.skip("graphviz's dot is not installed (apt-get install graphviz)")
    png = tmp_path / "machine.png"
    assert main(["graph", "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("stateDiagram-v2") and "safethrust --> flight_hover: recovered" in out
    assert png.read_bytes().startswith(b"\x89PNG\r\n\x1a\n") and png.stat().st_size > 10_000
    assert out.splitlines()[-1] == f"%% wrote {png} ({png.stat().st_size} bytes)"
    assert main(["graph", "--png", str(tmp_path)]) == 0  # a directory: its state_machine.png
    assert capsys.readouterr().out.splitlines()[-1].startswith(f"%% wrote {tmp_path / 'state_machine.png'} (")
    assert (tmp_path / "state_machine.png").read_bytes() == png.read_bytes()


def test_the_diagram_is_transitions_own_with_the_superstate_guards_and_initial_state():
    from executive.graph import diagram

    source = diagram().source
    assert "subgraph cluster_flight" in source  # the superstate as a cluster, its initial child inside
    assert "tracking [pose_good]" in source and "start [!preflight_ok]" in source  # guards on the edges
    assert "start -> preflight" in source.replace('"', "")  # the initial state, entered from a start point
    for final in ("landed", "abort", "emergency"):
        assert f"{final} [" in source and "peripheries=2" in source.split(f"\t{final} [")[-1].split("\n")[0]


def test_graph_without_dot_writes_the_source_and_says_no_png_was_written(tmp_path, capsys, monkeypatch):
    import shutil

    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None)
    png = tmp_path / "machine.png"
    assert main(["graph", "--png", str(png)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "graphviz's dot is not installed" in err and "no PNG was written" in err
    assert not png.exists() and (tmp_path / "machine.gv").read_text().startswith("digraph")


def test_the_console_script_never_prints_a_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nvehicle: {mass_kg: -3}\n")
    proc = subprocess.run([sys.executable, "-m", "executive.cli", "validate", str(bad)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert "vehicle.mass_kg" in proc.stderr


@pytest.fixture
def no_flight(monkeypatch):
    """Any flight or survey fails the test: the error must come before them."""
    def flew(*args, **kwargs):
        raise AssertionError("flew before the bad argument was refused")

    monkeypatch.setattr("executive.flight.run_mission", flew)
    monkeypatch.setattr("executive.survey.fly_survey", flew)


def one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, captured.err
    return err


def run_error(capsys, *args: str) -> str:
    assert main(["run", HOVER, *args]) == 1
    return one_error_line(capsys)


def test_every_output_path_of_a_run_is_checked_before_flying(tmp_path, capsys, no_flight):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    out = str(tmp_path / "out")
    assert run_error(capsys, "--out", str(a_file)) == f"error: --out {a_file}: is a file, not a directory"
    err = run_error(capsys, "--out", out, "--rrd", str(a_file / "flight.rrd"))
    assert err.startswith(f"error: --rrd {a_file}/flight.rrd: {a_file} is not a directory")
    assert "is a directory" in run_error(capsys, "--out", out, "--rrd", str(tmp_path))
    assert run_error(capsys, "--out", out, "--dataset", str(a_file)).startswith(f"error: --dataset {a_file}: is a file")
    assert "--out" in run_error(capsys, "--out", str(a_file / "sub"))
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(sys.platform == "win32" or __import__("os").geteuid() == 0, reason="root writes anywhere")
def test_an_unwritable_output_folder_is_refused_before_flying(tmp_path, capsys, no_flight):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    err = run_error(capsys, "--out", str(locked / "out"))
    assert f"cannot write in {locked}" in err


def test_map_checks_its_output_before_the_survey_and_names_no_staging_path(tmp_path, capsys, no_flight):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    assert main(["map", str(REPO / "missions" / "emav_window.yaml"), "--out", str(a_file / "map")]) == 1
    err = one_error_line(capsys)
    assert err.startswith(f"error: --out {a_file}/map:") and "stag" not in err and ".tmp" not in err


def test_the_ground_station_url_takes_only_its_documented_schemes(tmp_path, capsys, no_flight, monkeypatch):
    key = tmp_path / "key"
    key.write_text(HEX_KEY)
    opened = []
    monkeypatch.setattr("hal.wire.transport.SerialTransport.__init__", lambda self, *a, **k: opened.append(a))
    out = str(tmp_path / "out")
    for url, says in (("foo:bar", "unknown scheme 'foo'"), ("sim", "nor a device path"),
                      ("udpout:127.0.0.1:nope", "port 'nope' is not a number"),
                      ("udpout:192.0.2.7:14550", "beyond loopback; add ?bind=ADDR")):
        err = run_error(capsys, "--out", out, "--gcs", url, "--gcs-key-file", str(key))
        assert says in err and url in err, err
    assert opened == []  # nothing was ever opened as a serial port
    assert "needs a signing key" in run_error(capsys, "--out", out, "--gcs", "udpout:127.0.0.1:14550")


@pytest.mark.parametrize("text, says", [("", "the key file is empty"), ("  \n", "the key file is empty"),
                                        ("short phrase", "a passphrase of 12 characters is too short"),
                                        ("ab" * 20, "40 hex characters: a key is 64")])
def test_an_empty_or_short_key_file_is_refused(tmp_path, capsys, no_flight, text, says):
    key = tmp_path / "key"
    key.write_text(text)
    err = run_error(capsys, "--out", str(tmp_path / "out"), "--gcs", "udpout:127.0.0.1:14550", "--gcs-key-file",
                    str(key))
    assert err.startswith(f"error: {key}: {says}"), err


def test_a_negative_frame_interval_and_other_usage_errors_are_one_line(capsys, no_flight, tmp_path):
    err = run_error(capsys, "--out", str(tmp_path / "out"), "--log-frames", "-3")
    assert err == "error: argument --log-frames: must be >= 0, got -3"
    assert main(["run"]) == 1 and "required: mission" in one_error_line(capsys)
    assert main(["run", HOVER, "--no-rerun", "--rerun", "spawn"]) == 1 and "not allowed with" in one_error_line(capsys)
    assert "--rerun-bind" in run_error(capsys, "--out", str(tmp_path / "out"), "--rerun-bind", "0.0.0.0:9876")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = f"127.0.0.1:{busy.getsockname()[1]}"
        err = run_error(capsys, "--out", str(tmp_path / "out"), "--rerun", "serve", "--rerun-bind", taken)
        assert err.startswith(f"error: --rerun serve {taken}: cannot listen there")
    assert "expected HOST:PORT" in run_error(capsys, "--out", str(tmp_path / "out"), "--rerun", "serve",
                                             "--rerun-bind", "9876")


@pytest.mark.parametrize("command", ["replay", "plot"])
def test_replay_and_plot_say_what_is_not_a_flight_log(tmp_path, capsys, command):
    text = tmp_path / "notes.mcap"
    text.write_text("no steps in here\n")
    for log in (tmp_path, text, tmp_path / "missing.mcap"):
        assert main([command, str(log), *(["--out", str(tmp_path / "plots")] if command == "plot" else [])]) == 1
        err = one_error_line(capsys)
        assert err.startswith(f"error: {log}: ") and ("not an MCAP flight log" in err or "cannot read" in err), err
    assert not (tmp_path / "plots").exists()


# -- console and logs -------------------------------------------------------------------------------------------------
def test_every_package_logger_reaches_the_run_log_with_its_level_and_name(tmp_path):
    import logging

    from executive.logs import CONSOLE, run_log

    before = {name: logging.getLogger(name).level for name in ("executive", "hal", "estimators")}
    with run_log(tmp_path / "executive.log"):
        logging.getLogger("hal.asctec").warning("link up")
        logging.getLogger("hal.mavlink").info("armed, mode OFFBOARD")
        logging.getLogger("estimators.ptam.mapping").error("bundle adjustment failed")
        logging.getLogger("executive.gcs").info("ground station heard")
        logging.getLogger("executive").debug("not at INFO")
        logging.getLogger(CONSOLE).info("t=1.00 s a -> b (the console's copy)")
        logging.getLogger("ray").warning("not ours")
    logging.getLogger("hal.asctec").warning("after the run")
    assert (tmp_path / "executive.log").read_text().splitlines() == [
        "WARNING hal.asctec link up", "INFO hal.mavlink armed, mode OFFBOARD",
        "ERROR estimators.ptam.mapping bundle adjustment failed", "INFO executive.gcs ground station heard"]
    assert {name: logging.getLogger(name).level for name in before} == before


def test_the_console_shows_state_changes_by_default_errors_under_q_and_info_under_v():
    import io
    import logging

    from executive.logs import configure_console
    from executive.progress import StateChangeLog
    from executive.records import Transition
    from tests.doubles import Harness

    h = Harness()
    record = h.tick()
    record = type(record)(**{**record.__dict__, "transitions": (
        Transition(2.5, "takeoff", "acquire", "tracking", "the estimator tracks the takeoff patch"),)})
    shown = {}
    for verbosity in (-1, 0, 1):
        stream = io.StringIO()
        configure_console(verbosity, stream)
        StateChangeLog()(record)
        logging.getLogger("hal.mavlink").info("MAVLink link up")
        logging.getLogger("estimators.ptam").warning("relocalised")
        logging.getLogger("executive").error("command not sent")
        shown[verbosity] = stream.getvalue().splitlines()
    configure_console(0)
    change = "t=   2.50 s  takeoff -> acquire  (tracking: the estimator tracks the takeoff patch)"
    assert shown[-1] == ["ERROR executive: command not sent"]
    assert shown[0] == [change, "WARNING estimators.ptam: relocalised", "ERROR executive: command not sent"]
    assert shown[1] == [change, "INFO hal.mavlink: MAVLink link up", "WARNING estimators.ptam: relocalised",
                        "ERROR executive: command not sent"]


def test_a_run_prints_each_state_change_as_it_happens_and_logs_them(tmp_path):
    mission = tmp_path / "hover.yaml"
    mission.write_text("name: hover_short\nseed: 3\nmission:\n  takeoff_height_m: 1.0\n"
                       "  waypoints:\n    - {xy_m: [0.0, 0.0], height_m: 1.0, dwell_s: 1.0}\n")
    proc = subprocess.run([sys.executable, "-m", "executive", "run", str(mission), "--out", str(tmp_path / "out"),
                           "--no-rerun"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    import re

    changes = [re.fullmatch(r"t=\s*([\d.]+) s  (\S+) -> (\S+)  \((\w+): (.*)\)", line)
               for line in proc.stderr.splitlines() if " -> " in line]
    assert changes and all(changes), proc.stderr
    assert changes[0].groups()[:4] == ("0.50", "preflight", "takeoff", "start")
    assert changes[-1].groups()[1:4] == ("land", "landed", "touchdown")
    assert re.fullmatch(r"on the ground: no motion and no acceleration at 0\.\d\d of hover thrust",
                        changes[-1].group(5))
    states = proc.stdout.split("states: ")[1].splitlines()[0].split(" -> ")
    assert [c.group(3) for c in changes] == states[1:]
    times = [float(c.group(1)) for c in changes]
    assert times == sorted(times)
    log = (tmp_path / "out" / "executive.log").read_text().splitlines()
    assert sum(" -> " in line and line.startswith("INFO executive t=") for line in log) == len(changes)
    quiet = subprocess.run([sys.executable, "-m", "executive", "-q", "run", str(mission), "--out",
                            str(tmp_path / "quiet"), "--no-rerun"], capture_output=True, text=True, timeout=300,
                           cwd=REPO)
    assert quiet.returncode == 0 and quiet.stderr == ""


def test_version_help_and_python_m_executive():
    version = subprocess.run([sys.executable, "-m", "executive", "--version"], capture_output=True, text=True,
                             timeout=120)
    assert version.returncode == 0 and version.stdout.startswith("executive ")
    top = subprocess.run([sys.executable, "-m", "executive", "--help"], capture_output=True, text=True, timeout=120)
    assert top.returncode == 0 and "examples:" in top.stdout and "exit codes:" in top.stdout
    for command in ("run", "replay", "plot", "graph", "map", "estimate", "campaign", "design", "log"):
        assert f"    {command} " in top.stdout, command
    run = subprocess.run([sys.executable, "-m", "executive", "run", "--help"], capture_output=True, text=True,
                         timeout=120)
    text = " ".join(run.stdout.split())
    assert "(default: out)" in text and "(default: 0)" in text and "-q, --quiet" in text
    assert "(default: None)" not in text and "(default: False)" not in text
