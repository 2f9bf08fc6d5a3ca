"""Mission files: typed loading, one-line errors naming file, line, column and key path."""

from __future__ import annotations

from pathlib import Path

import pytest

from executive.mission.model import load_mission
from executive.mission.schema import MissionError

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "m.yaml"
    path.write_text(text)
    return path


def error_of(tmp_path: Path, text: str) -> MissionError:
    with pytest.raises(MissionError) as info:
        load_mission(write(tmp_path, text))
    message = str(info.value)
    assert "\n" not in message
    return info.value


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "missions").glob("*.yaml")))
def test_shipped_missions_validate(name):
    mission = load_mission(REPO / "missions" / name)
    assert mission.backend.name == "sim"


def test_emav_mission_has_the_window():
    mission = load_mission(REPO / "missions" / "emav_window.yaml")
    window = mission.world.walls[0].openings[0]
    assert window.diameter_m == 1.0
    assert mission.backend.params.camera.rate_hz == 30
    assert mission.vehicle.attitude_omega_rad_s == 15.92


def test_unknown_key_is_an_error_with_its_line(tmp_path):
    err = error_of(tmp_path, "name: x\nvehicle:\n  mass_kg: 1.0\n  wingspan_m: 2\n")
    assert (err.line, err.column, err.key_path) == (4, 3, "vehicle.wingspan_m")
    assert "unknown key" in err.reason and "mass_kg" in err.reason


def test_wrong_type_names_the_key(tmp_path):
    err = error_of(tmp_path, "name: x\nvehicle:\n  mass_kg: heavy\n")
    assert (err.line, err.key_path) == (3, "vehicle.mass_kg")
    assert "expected a number" in err.reason


def test_unknown_backend_lists_the_available_ones(tmp_path):
    err = error_of(tmp_path, "name: x\nbackend:\n  name: warp\n")
    assert err.key_path == "backend.name" and err.line == 3
    assert "unknown backend 'warp'" in err.reason and "sim" in err.reason


def test_negative_rate_is_refused_at_its_line(tmp_path):
    err = error_of(tmp_path, "name: x\nbackend:\n  name: sim\n  params:\n    imu: {rate_hz: -5}\n")
    assert err.key_path.startswith("backend.params.imu") and err.line == 5
    assert "rate_hz" in str(err)


def test_missing_texture_file_names_the_file(tmp_path):
    err = error_of(tmp_path, "name: x\nworld:\n  ground: {texture: nowhere.png}\n")
    assert err.key_path == "world.ground.texture" and "file not found: nowhere.png" in err.reason


def test_texture_paths_are_relative_to_the_mission_file(tmp_path):
    import cv2
    import numpy as np

    cv2.imwrite(str(tmp_path / "floor.png"), np.full((64, 64), 100, np.uint8))
    mission = load_mission(write(tmp_path, "name: x\nworld:\n  ground: {texture: floor.png}\n"))
    assert Path(mission.world.ground.texture) == tmp_path / "floor.png"


def test_invalid_yaml_is_one_line_with_position(tmp_path):
    err = error_of(tmp_path, "name: x\nvehicle: [1, 2\n")
    assert err.line is not None and "invalid YAML" in err.reason


def test_missing_required_key(tmp_path):
    err = error_of(tmp_path, "seed: 3\n")
    assert "missing required key(s): name" in err.reason


def test_fault_kind_is_checked(tmp_path):
    err = error_of(tmp_path, "name: x\nbackend:\n  name: sim\n  params:\n    faults:\n      - {kind: meteor}\n")
    assert err.line == 6 and "unknown fault 'meteor'" in err.reason


def test_window_must_fit_in_its_wall(tmp_path):
    err = error_of(tmp_path, "name: x\nworld:\n  walls:\n    - start_m: [0, 0]\n      end_m: [0, 4]\n"
                             "      openings: [{center_along_m: 0.2, center_height_m: 1.0}]\n")
    assert err.key_path == "world.walls[0].openings[0]" and err.line == 6


def test_missing_file_is_one_line(tmp_path):
    with pytest.raises(MissionError, match="file not found"):
        load_mission(tmp_path / "absent.yaml")


# -- fuzzing: malformed files give exit 1 and one line; well-formed ones validate -------------------
import copy  # noqa: E402

import yaml  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from executive.cli import main  # noqa: E402

finite = st.floats(min_value=0.1, max_value=5.0, allow_nan=False)
waypoint = st.fixed_dictionaries({
    "xy_m": st.lists(st.floats(-3, 3, allow_nan=False), min_size=2, max_size=2),
    "height_m": finite,
}, optional={"dwell_s": st.floats(0, 5), "acceptance_rms_m": finite, "timeout_s": finite})
well_formed = st.fixed_dictionaries({"name": st.text("abcdefgh_", min_size=1, max_size=10)}, optional={
    "seed": st.integers(0, 2 ** 31),
    "vehicle": st.fixed_dictionaries({}, optional={"mass_kg": st.floats(0.5, 2.0), "loop_delay_s": st.floats(0, 0.2)}),
    "mission": st.fixed_dictionaries({}, optional={"takeoff_height_m": finite,
                                                   "waypoints": st.lists(waypoint, max_size=4)}),
    "hover": st.fixed_dictionaries({}, optional={"window": st.integers(1, 60), "converged_rms_m": finite}),
    "backend": st.just({"name": "sim", "params": {"camera": {"rate_hz": 20}}}),
})
BAD_VALUES = st.sampled_from(["text", [1, 2], {"a": 1}, None, -1.0, True, "1e9999x"])
SIMPLE_PATHS = [("vehicle", "mass_kg"), ("mission", "takeoff_height_m"), ("hover", "window"),
                ("backend", "params", "physics_rate_hz"), ("realign", "distance_m"), ("seed",)]


def _validate(tmp_path: Path, text: str, capsys) -> tuple[int, str]:
    path = tmp_path / "fuzz.yaml"
    path.write_text(text)
    code = main(["validate", str(path)])
    captured = capsys.readouterr()
    return code, captured.err


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=well_formed)
def test_every_well_formed_mission_validates(tmp_path, capsys, doc):
    code, err = _validate(tmp_path, yaml.safe_dump(doc), capsys)
    assert code == 0, err


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=well_formed, path=st.sampled_from(SIMPLE_PATHS), value=BAD_VALUES,
       unknown=st.text("xyzqw", min_size=3, max_size=8))
def test_every_malformed_mission_is_one_line_and_exit_1(tmp_path, capsys, doc, path, value, unknown):
    bad = copy.deepcopy(doc)
    node = bad
    for key in path[:-1]:
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            return
    node[path[-1]] = value
    bad[unknown] = 1  # and an unknown top-level key
    code, err = _validate(tmp_path, yaml.safe_dump(bad), capsys)
    assert code == 1
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(st.characters(blacklist_categories=("Cs",)), max_size=200))
def test_arbitrary_text_never_gives_a_traceback(tmp_path, capsys, text):
    code, err = _validate(tmp_path, text, capsys)
    assert code in (0, 1)
    if code == 1:
        assert err.startswith("error: ") and err.count("\n") == 1
