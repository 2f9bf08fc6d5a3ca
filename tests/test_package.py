"""The package as a pip user gets it: the wheel ships the missions (found by name), py.typed and every package."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from setuptools import find_namespace_packages

from executive.cli import main
from executive.mission.shipped import mission_file, shipped_names

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("executive", "estimators", "hal", "missions", "pyproject.toml", "README.md")


def test_the_listed_packages_are_every_package_of_the_source_tree():
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = set(find_namespace_packages(where=str(REPO), include=["executive*", "estimators*", "hal*"],
                                        exclude=["*.__pycache__"]))
    assert listed == found | {"executive.missions", "executive.missions.campaigns"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The project's wheel, built in-process by setuptools from a copy of the sources."""
    from setuptools import build_meta

    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(REPO / name, src / name)
    dist = tmp_path_factory.mktemp("dist")
    cwd = Path.cwd()
    try:
        import os

        os.chdir(src)
        name = build_meta.build_wheel(str(dist))
    finally:
        os.chdir(cwd)
    return dist / name


def test_the_wheel_ships_the_missions_and_py_typed(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for mission in (REPO / "missions").glob("*.yaml"):
        assert f"executive/missions/{mission.name}" in names
    for campaign in (REPO / "missions" / "campaigns").glob("*.yaml"):
        assert f"executive/missions/campaigns/{campaign.name}" in names
    assert {"executive/py.typed", "estimators/py.typed", "hal/py.typed", "executive/__main__.py"} <= names
    assert not any(n.startswith("missions/") or n.startswith("tests/") for n in names)


def test_an_installed_wheel_finds_a_shipped_mission_by_name(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", "--target",
                    str(target), str(wheel)], check=True, timeout=300)
    code = "from executive.mission.shipped import mission_file; print(mission_file('emav_window'))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120,
                          env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    found = Path(proc.stdout.strip())
    assert found == target / "executive" / "missions" / "emav_window.yaml"
    assert found.read_text() == (REPO / "missions" / "emav_window.yaml").read_text()


def test_commands_take_a_shipped_mission_by_name(capsys, tmp_path, monkeypatch):
    assert shipped_names() == ["emav_window", "hover_60s", "rect_loop"]
    monkeypatch.chdir(tmp_path)  # no missions/ here: the name must resolve to the shipped file
    assert mission_file("emav_window") == REPO / "missions" / "emav_window.yaml"
    assert mission_file("hover_60s.yaml") == REPO / "missions" / "hover_60s.yaml"
    assert main(["validate", "rect_loop"]) == 0
    assert "rect_loop: backend sim" in capsys.readouterr().out.replace("ok (", "")
    assert main(["validate", "no_such_mission"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no shipped mission of that name (shipped: emav_window, hover_60s, rect_loop)" in err
    (tmp_path / "emav_window").write_text("name: local\n")  # an existing file wins over a shipped name
    assert mission_file("emav_window") == Path("emav_window")
