"""The `executive` command line: plugins, validate, graph, and one-line errors for bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from executive.cli import main

REPO = Path(__file__).resolve().parents[1]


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


def test_run_with_an_unknown_backend_is_a_one_line_error(capsys):
    assert main(["run", str(REPO / "missions" / "hover_60s.yaml"), "--backend", "warp", "--out", "/tmp/x"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: unknown backend 'warp'") and "\n" not in err


def test_graph_prints_mermaid_from_the_live_machine(tmp_path, capsys):
    png = tmp_path / "machine.png"
    assert main(["graph", "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("stateDiagram-v2") and "safethrust --> flight_hover: recovered" in out
    assert png.stat().st_size > 10_000


def test_the_console_script_never_prints_a_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nvehicle: {mass_kg: -3}\n")
    proc = subprocess.run([sys.executable, "-m", "executive.cli", "validate", str(bad)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert "vehicle.mass_kg" in proc.stderr
