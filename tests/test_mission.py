"""Mission files: typed loading, one-line errors naming file, line, column and key path."""

from __future__ import annotations

import copy
import math
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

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
    assert err.key_path == "world.walls[0].openings[0].center_along_m" and err.line == 6
    assert err.reason == "must be in [0.5, 3.5], got 0.2"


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
height = st.floats(min_value=0.3, max_value=5.0, allow_nan=False)  # flying heights start at 0.3 m
waypoint = st.fixed_dictionaries({
    "xy_m": st.lists(st.floats(-3, 3, allow_nan=False), min_size=2, max_size=2),
    "height_m": height,
}, optional={"dwell_s": st.floats(0, 5), "acceptance_rms_m": finite, "timeout_s": finite})
well_formed = st.fixed_dictionaries({"name": st.text("abcdefgh_", min_size=1, max_size=10)}, optional={
    "seed": st.integers(0, 10 ** 9),
    "vehicle": st.fixed_dictionaries({}, optional={"mass_kg": st.floats(0.5, 2.0), "loop_delay_s": st.floats(0, 0.1)}),
    "mission": st.fixed_dictionaries({}, optional={"takeoff_height_m": height,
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


# -- hostile files: one-line errors, no tracebacks, nothing unflyable accepted ------------------------------------
EMAV_TEXT = (REPO / "missions" / "emav_window.yaml").read_text()


def emav_with(old: str, new: str) -> str:
    assert old in EMAV_TEXT
    return EMAV_TEXT.replace(old, new)


@pytest.mark.parametrize("text, key_path, reason", [
    ("name: x\nvehicle: {mass_kg: " + "9" * 400 + "}\n", "vehicle.mass_kg", "expected a finite number"),
    ("name: x\nvehicle: {mass_kg: .inf}\n", "vehicle.mass_kg", "expected a finite number, got inf"),
    ("name: x\nhover: {window: !!int 1.5}\n", "hover.window", "'1.5' cannot be read as !!int"),
    ("name: x\nseed: -1\n", "seed", "must be in [0, 1000000000], got -1"),
    ("name: x\nbackend: {name: sim, params: {camera: {height: 9223372036854775808}}}\n",
     "backend.params.camera.height", "must be in [64, 4096]"),
    ("name: x\nbackend: {name: sim, params: {camera: {rate_hz: 1e300}}}\n", "backend.params.camera.rate_hz",
     "must be in (0, 240]"),
    ("name: x\nvehicle: {loop_delay_s: 0.2}\n", "vehicle.loop_delay_s", "must be in [0, 0.1]"),
])
def test_hostile_values_are_one_line_errors_at_their_key(tmp_path, text, key_path, reason):
    err = error_of(tmp_path, text)
    assert err.key_path == key_path and reason in err.reason and err.line is not None


def test_deep_nesting_is_refused_before_composing(tmp_path):
    for text in ("name: x\nvehicle: " + "[" * 5000 + "]" * 5000 + "\n",
                 "name: x\nvehicle: " + "{a: " * 900 + "1" + "}" * 900 + "\n"):
        err = error_of(tmp_path, text)
        assert err.line == 2 and ("nesting deeper than 32 levels" in err.reason or "nesting depth" in err.reason)


def test_an_alias_bomb_is_refused_fast_without_being_built(tmp_path):
    import time

    levels = ["a0: &a0 [" + ", ".join(["lol"] * 10) + "]"]
    levels += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    text = "\n".join(levels) + "\nname: x\nworld: {walls: *a8}\n"  # 10^9 values once expanded
    t0 = time.perf_counter()
    err = error_of(tmp_path, text)
    assert time.perf_counter() - t0 < 1.0
    assert "expands to more than 20000 values" in err.reason
    err = error_of(tmp_path, "name: x\nworld: &w {walls: [*w]}\n")
    assert "refers to a node that contains it" in err.reason


def test_walls_times_openings_through_aliases_are_refused(tmp_path):
    """The issue's 26 KB file: aliases multiplying walls by openings into 10^6 openings (was 42 s, accepted)."""
    opening = "{center_along_m: 2.0, center_height_m: 1.0, diameter_m: 0.5}"
    text = (f"name: x\nops: &ops [{', '.join([opening] * 1000)}]\n"
            "wall: &wall {start_m: [3, -2], end_m: [3, 2], openings: *ops}\n"
            f"world: {{walls: [{', '.join(['*wall'] * 1000)}]}}\n")
    err = error_of(tmp_path, text)
    assert "expands to more than" in err.reason


@pytest.mark.parametrize("old, new, key_path, line, reason", [
    ("{xy_m: [4.6, 0.0], height_m: 1.0}", "{xy_m: [60.0, 0.0], height_m: 1.0}", "mission.waypoints[3]", 54,
     "outside the geofence"),
    ("{xy_m: [4.6, 0.0], height_m: 1.0}", "{xy_m: [4.6, 0.0], height_m: 9.9}", "mission.waypoints[3]", 54,
     "outside the geofence"),
    ("{xy_m: [4.6, 0.0], height_m: 1.0}", "{xy_m: [3.0, 1.0], height_m: 1.0}", "mission.waypoints[3]", 54,
     "inside wall 0"),
    ("{xy_m: [3.8, 0.0], height_m: 1.0}", "{xy_m: [3.8, 1.2], height_m: 1.0}", "mission.waypoints[2]", 53,
     "hits wall 0 (outside its openings"),
    ("{xy_m: [3.8, 0.0], height_m: 1.0}", "{xy_m: [3.8, 0.35], height_m: 1.0}", "mission.waypoints[2]", 53,
     "passes through opening 0 of wall 0 with less than the vehicle radius 0.3 m"),
    ("[1.7, 0.0], height_m: 1.0}  # the realign stop before the window: 1 m of room to the wall\n"
     "    - {xy_m: [3.8, 0.0], height_m: 1.0}",
     "[1.7, 0.0], height_m: 2.7}\n    - {xy_m: [3.8, 0.0], height_m: 2.7}", "mission.waypoints[2]", 53,
     "the leg from waypoint 1 to waypoint 2 hits wall 0"),  # 0.2 m over the wall's top
])
def test_unflyable_geometry_is_refused_at_the_waypoint(tmp_path, old, new, key_path, line, reason):
    err = error_of(tmp_path, emav_with(old, new))
    assert (err.key_path, err.line) == (key_path, line) and reason in err.reason, err


def test_a_takeoff_inside_a_wall_and_a_wall_above_the_descent_are_refused(tmp_path):
    err = error_of(tmp_path, emav_with("  name: sim\n  params:\n", "  name: sim\n  params:\n    start_xy_m: [3.0, 0.5]\n"))
    assert err.key_path == "mission.takeoff_height_m" and "the takeoff point" in err.reason
    landing_on_a_wall = emav_with("    - {xy_m: [4.6, 0.0], height_m: 1.0}\n",
                                  "    - {xy_m: [4.6, 0.0], height_m: 1.0}\n    - {xy_m: [4.6, 0.0], height_m: 3.0}\n"
                                  "    - {xy_m: [7.0, 0.0], height_m: 3.0}\n")
    err = error_of(tmp_path, landing_on_a_wall)
    assert err.key_path == "mission.land" and "the descent from waypoint 5 hits wall 3" in err.reason


def test_no_waypoints_is_a_takeoff_hover_land_mission_only_when_it_lands(tmp_path):
    mission = load_mission(write(tmp_path, "name: x\nmission: {waypoints: []}\n"))
    assert mission.mission.land and mission.mission.waypoints == ()
    err = error_of(tmp_path, "name: x\nmission:\n  waypoints: []\n  land: false\n")
    assert (err.key_path, err.line) == ("mission.waypoints", 3) and "needs at least one waypoint" in err.reason


def test_a_landing_point_is_pushed_out_until_a_vertical_descent_clears_every_wall():
    """World.landing_xy against the simulator's collision test: from points beside, behind and in the corner of
    walls (one with a window), the descent line from 1.5 m to the ground touches no wall with the vehicle's sphere."""
    from hal.world import Opening, Wall, World

    world = World(walls=(Wall((3.0, -2.0), (3.0, 2.0), openings=(Opening(2.0, 1.0, 1.0),)),
                         Wall((3.0, 2.0), (7.0, 2.0))))
    radius = 0.3
    for x, y in [(2.8, 0.0), (3.2, 0.1), (3.0, 1.95), (3.1, 1.9), (2.0, 0.0), (6.9, 2.2)]:
        lx, ly = world.landing_xy(x, y, radius + 0.01)
        for h in np.linspace(0.0, 1.5, 31):
            assert world.collision(np.array([lx, ly, -h]), radius) is None, (x, y, lx, ly, h)
        moved = math.hypot(lx - x, ly - y)
        assert moved <= 0.5  # the nearest such point, not anywhere
    assert world.landing_xy(2.0, 0.0, 0.31) == (2.0, 0.0)  # clear already: unchanged
    assert world.landing_xy(2.8, 0.0, 0.31) == pytest.approx((3.0 - 0.05 - 0.31, 0.0))


def test_wall_clearance_is_the_simulators_collision_test():
    """clearance < r exactly where Wall.collides(r); and it moves no faster than the point (1-Lipschitz)."""
    import numpy as np

    from hal.world import Opening, Wall, wall_clearance

    rng = np.random.default_rng(5)
    wall = Wall((0.0, -2.0), (0.5, 2.0), height_m=2.0, thickness_m=0.2,
                openings=(Opening(1.5, 1.0, 1.0), Opening(3.0, 0.8, 0.6)))
    points = rng.uniform([-1.5, -3.0, -3.0], [2.0, 3.0, 0.5], size=(20000, 3))
    for r_I, radius in zip(points, rng.uniform(0.05, 0.8, len(points))):
        clearance = wall_clearance(wall, r_I)
        if abs(clearance - radius) > 1e-9:
            assert (clearance < radius) == wall.collides(r_I, radius)
    moved = points + rng.normal(0.0, 0.05, points.shape)
    change = [abs(wall_clearance(wall, a) - wall_clearance(wall, b)) for a, b in zip(points, moved)]
    assert np.all(np.array(change) <= np.linalg.norm(moved - points, axis=1) + 1e-12)


def test_a_leg_is_clear_exactly_when_every_point_on_it_is():
    """leg_touches against 2 mm samples of the leg: a clear leg has no point where Wall.collides; a leg said
    to touch has a point closer than the radius plus the 1 cm tolerance."""
    import numpy as np

    from hal.world import Opening, Wall, leg_touches, wall_clearance

    rng = np.random.default_rng(8)
    wall = Wall((2.0, -2.0), (2.0, 2.0), height_m=2.5, openings=(Opening(2.0, 1.0, 1.0),))
    verdicts = []
    for _ in range(250):
        r0 = np.array([rng.uniform(0.5, 1.8), rng.uniform(-1.0, 1.0), -rng.uniform(0.4, 3.2)])
        r1 = np.array([rng.uniform(2.2, 3.5), rng.uniform(-1.0, 1.0), -rng.uniform(0.4, 3.2)])
        if rng.random() < 0.5:  # aim at the window
            r0[1:], r1[1:] = rng.normal([0.0, -1.0], 0.15), rng.normal([0.0, -1.0], 0.15)
        samples = r0 + np.linspace(0.0, 1.0, int(np.linalg.norm(r1 - r0) / 0.002) + 2)[:, None] * (r1 - r0)
        touches = leg_touches(wall, r0, r1, 0.3)
        if touches:
            assert min(wall_clearance(wall, r) for r in samples) < 0.3 + 0.01 + 1e-9
        else:
            assert not any(wall.collides(r, 0.3) for r in samples)
        verdicts.append(touches)
    assert 30 < sum(verdicts) < 220


MINIMAL_ITEMS = {"Waypoint": {"xy_m": [0.0, 0.0], "height_m": 1.0},
                 "Wall": {"start_m": [10.0, 0.0], "end_m": [10.0, 4.0]},
                 "Box": {"min_m": [10.0, 0.0], "max_m": [11.0, 1.0]},
                 "Opening": {"center_along_m": 2.0, "center_height_m": 1.0},
                 "GroundRegion": {"kind": "checker", "x_min_m": 0.0, "y_min_m": 0.0, "x_max_m": 1.0, "y_max_m": 1.0},
                 "FaultSpec": {"kind": "occlusion"}, "EstimatorFault": {"kind": "pose_delay"}}


def _numeric_fields(cls: type, prefix: tuple = ()):
    """(path, type) of every number-holding field under a dataclass; a list item is (key, its minimal entry)."""
    import dataclasses as dc
    import typing

    from executive.mission.schema import PluginSection, _type_hints

    for f in dc.fields(cls):
        tp = _type_hints(cls)[f.name]
        tp = next((a for a in typing.get_args(tp) if a is not type(None)), tp) if typing.get_origin(tp) in (
            typing.Union, types.UnionType) else tp
        args = typing.get_args(tp)
        if tp is PluginSection:
            continue
        if dc.is_dataclass(tp):
            yield from _numeric_fields(tp, prefix + (f.name,))
        elif args and args[-1] is Ellipsis and dc.is_dataclass(args[0]):
            yield from _numeric_fields(args[0], prefix + ((f.name, MINIMAL_ITEMS[args[0].__name__]),))
        elif _is_numeric(tp):
            yield prefix + (f.name,), tp


def _is_numeric(tp) -> bool:
    import typing

    args = [a for a in typing.get_args(tp) if a is not Ellipsis]
    return tp in (int, float) or (typing.get_origin(tp) is tuple and bool(args) and all(map(_is_numeric, args)))


def _sample(tp, big: int):
    """A value of type tp whose every number is big (one item for a variable-length tuple)."""
    import typing

    if tp in (int, float):
        return tp(big)
    args = typing.get_args(tp)
    return [_sample(args[0], big)] if args[-1] is Ellipsis else [_sample(a, big) for a in args]


def _put(doc: dict, path: tuple, value) -> None:
    node = doc
    for key in path[:-1]:
        node = node.setdefault(key[0], [copy.deepcopy(key[1])])[0] if isinstance(key, tuple) else node.setdefault(key, {})
    node[path[-1]] = value


def test_every_number_of_a_mission_has_a_stated_range(tmp_path):
    """Each numeric key of the mission (estimator faults too) and of the sim, mocap and ptam parameters refuses
    +-1e12: "must be in"."""
    from estimators.mocap.estimator import MocapParams
    from estimators.ptam.params import PtamParams
    from executive.mission.model import Mission
    from hal.simparams import SimParams

    sections = [({}, (), Mission), ({"backend": {"name": "sim"}}, ("backend", "params"), SimParams),
                ({"estimator": {"name": "mocap"}}, ("estimator", "params"), MocapParams),
                ({"estimator": {"name": "ptam"}}, ("estimator", "params"), PtamParams)]
    checked = []
    for base, prefix, cls in sections:
        for path, tp in _numeric_fields(cls, prefix):
            for big in (10 ** 12, -(10 ** 12)):
                doc = copy.deepcopy({"name": "x", **base})
                _put(doc, path, _sample(tp, big))
                err = error_of(tmp_path, yaml.safe_dump(doc))
                assert "must be in" in err.reason, (path, big, str(err))
                checked.append(path)
    assert len(checked) > 250  # 146 numeric keys, each both ways


# -- the fuzz run: mutated shipped missions through load_mission, the CLI, and a few short flights -----------------
from hypothesis import Phase  # noqa: E402

from tests.mission_fuzz import FuzzStats, cases, load_case, mutated_text  # noqa: E402

settings.register_profile("mission-fuzz", max_examples=10_500, derandomize=True, deadline=None, database=None,
                          phases=(Phase.generate, Phase.shrink), suppress_health_check=list(HealthCheck))
settings.register_profile("mission-fuzz-long", settings.get_profile("mission-fuzz"), max_examples=100_000)
FLOWN_SAMPLE = 6


def _fuzz_load_mission(tmp_path: Path, profile: str, minimum: int) -> FuzzStats:
    stats = FuzzStats()

    @settings(settings.get_profile(profile))
    @given(case=cases)
    def one(case):
        load_case(tmp_path / "fuzz.yaml", mutated_text(case), stats)

    one()
    print(stats.line(f"load_mission ({profile})"))
    assert stats.counts["tried"] >= minimum and stats.counts["traceback"] == 0 and stats.counts["hang"] == 0
    assert 0 < stats.counts["accepted"] < stats.counts["tried"]
    return stats


def _fly_briefly(mission, seconds: float) -> None:
    """The executive wired as run_mission does, stepped for a few simulated seconds: nothing may raise."""
    from executive.assembly import executive_params, make_backend, make_controller, make_estimator, waypoint_targets
    from executive.tick import Executive

    backend = make_backend(mission)
    estimator = make_estimator(mission, backend)
    executive = Executive(backend, estimator, make_controller(mission), mission.vehicle, executive_params(mission),
                          waypoint_targets(mission))
    try:
        while executive.now_s < seconds and not executive.finished:
            executive.step(mission.max_time_s)
    finally:
        estimator.close()
        backend.close()
    assert not backend.evaluation_channel().latest().crashed


def _fly_sample(stats: FuzzStats, count: int) -> None:
    """Fly `count` of the accepted mutated missions (spread over those collected) for 5 s each."""
    chosen = stats.accepted[::max(1, len(stats.accepted) // count)][:count]
    assert len(chosen) == count
    for mission in chosen:
        _fly_briefly(mission, 5.0)
    print(f"flown: {len(chosen)} accepted mutated missions, 5 s each, no exception, none crashed")


def test_ten_thousand_mutated_missions_give_errors_or_flyable_missions(tmp_path):
    """>= 10,000 mutations of the shipped missions: each a one-line MissionError or a mission that passes the
    independent flyability check; none over 2 s; a sample of the accepted ones flies."""
    stats = _fuzz_load_mission(tmp_path, "mission-fuzz", 10_000)
    _fly_sample(stats, FLOWN_SAMPLE)


def test_mutated_missions_through_the_cli_are_one_line_and_exit_0_or_1(tmp_path):
    import contextlib
    import io

    counts = {0: 0, 1: 0}

    @settings(settings.get_profile("mission-fuzz"), max_examples=300)
    @given(case=cases)
    def one(case):
        path = tmp_path / "cli.yaml"
        path.write_text(mutated_text(case), encoding="utf-8", errors="surrogatepass")
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["validate", str(path)])
        assert code in (0, 1) and "Traceback" not in err.getvalue()
        if code == 1:
            assert err.getvalue().startswith("error: ") and err.getvalue().count("\n") == 1
        counts[code] += 1

    one()
    print(f"executive validate: files tried {sum(counts.values())}, exit 1 {counts[1]}, exit 0 {counts[0]}")
    assert sum(counts.values()) >= 300


@pytest.mark.sitl
@pytest.mark.fuzz
def test_a_hundred_thousand_mutated_missions(tmp_path):
    stats = _fuzz_load_mission(tmp_path, "mission-fuzz-long", 100_000)
    _fly_sample(stats, 30)


def test_a_box_in_the_way_is_refused_and_a_landing_point_is_pushed_off_its_top(tmp_path):
    """A box is solid from the ground to its height: a leg or a waypoint through it is refused at its line, a
    leg over it with the vehicle's radius to spare is not, and a failsafe landing point over it moves off its
    footprint to the nearest side."""
    boxed = "    - {min_m: [1.33, -0.3], max_m: [1.37, 0.3], height_m: %s}\n"
    wall_line = "    - {min_m: [0.9, 0.8], max_m: [1.4, 1.25], height_m: 0.4}\n"  # the shipped box 0
    err = error_of(tmp_path, emav_with(wall_line, boxed % "0.9"))
    assert err.key_path == "mission.waypoints[1]" and "hits box 0 (vehicle radius 0.3 m)" in err.reason, err
    assert "the leg from waypoint 0 to waypoint 1" in err.reason
    load_mission(write(tmp_path, emav_with(wall_line, boxed % "0.6")))  # 0.4 m under the 1 m legs: clear
    err = error_of(tmp_path, emav_with(wall_line, boxed % "0.0"))
    assert err.key_path == "world.boxes[0].height_m" and err.line == 45, err

    from hal.world import Box, World

    world = World(boxes=(Box((1.0, -0.5), (2.0, 0.5), 0.4),))
    assert world.landing_xy(1.2, 0.1, 0.31) == pytest.approx((1.0 - 0.31, 0.1))  # nearest side: -x
    assert world.landing_xy(1.6, 0.4, 0.31) == pytest.approx((1.6, 0.5 + 0.31))  # nearest side: +y
    lx, ly = world.landing_xy(1.6, 0.4, 0.31)
    assert all(world.collision(np.array([lx, ly, -h]), 0.3) is None for h in np.linspace(0.0, 1.0, 11))
    assert world.collision(np.array([1.5, 0.0, -0.6]), 0.3) == 0  # 0.2 m over its top: the sphere touches it
    assert world.obstacle_name(0) == "box 0"
