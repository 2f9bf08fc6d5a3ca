"""Mutated mission files for the fuzz tests of test_mission: mutations of the shipped missions' YAML node graphs
(values replaced, keys dropped, duplicated or added, aliases, alias bombs, deep nesting, bad tags), and an
independent check that an accepted mission is flyable (finite numbers, the path clear by the simulator's test).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from hypothesis import strategies as st

from executive.mission.model import Mission, load_mission
from executive.mission.schema import MissionError
from hal.simparams import SimParams

REPO = Path(__file__).resolve().parents[1]
SHIPPED = [(p.name, p.read_text()) for p in sorted((REPO / "missions").glob("*.yaml"))]
TAG = "tag:yaml.org,2002:"
HANG_S = 2.0  # a file that takes longer than this to load, every time of three, is a hang

HOSTILE = [("int", "9" * 400), ("int", str(2 ** 63)), ("int", str(2 ** 64 + 1)), ("int", "-1"), ("int", "0"),
           ("int", "1"), ("int", "3"), ("int", "-" + "9" * 40), ("float", "-1e300"), ("float", "1e308"),
           ("float", ".inf"), ("float", "-.inf"), ("float", ".nan"), ("float", "0.5"), ("float", "-0.0"),
           ("float", "1e-300"), ("str", "text"), ("str", ""), ("str", "mosaic"), ("str", "1.0"), ("null", "~"),
           ("bool", "true"), ("int", "1.5"), ("float", "abc"), ("timestamp", "2020-13-45"), ("binary", "x"),
           ("python/object:os.system", "ls"), ("str", "\x00nul"), ("str", "a" * 5000)]
"""(tag, text) scalars that break a loader: huge, negative, non-finite, wrong type, wrong tag."""

KEYS = ["name", "seed", "mission", "waypoints", "xy_m", "height_m", "walls", "openings", "params", "camera",
        "height", "width", "faults", "kind", "geofence", "max_height_m", "land", "vehicle", "mass_kg", "world",
        "ground", "texture", "start_m", "end_m", "diameter_m", "wingspan_m", "<<", "?", ""]

payloads = st.one_of(
    st.sampled_from(HOSTILE),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2 ** 70), max_value=2 ** 70),
    st.floats(min_value=-10.0, max_value=10.0),
    st.text(max_size=12),
    st.lists(st.floats(min_value=-5.0, max_value=5.0), max_size=5),
    st.dictionaries(st.sampled_from(KEYS), st.integers(-3, 3), max_size=3),
)
mutation = st.one_of(
    st.tuples(st.just("replace"), st.integers(0, 10 ** 6), payloads),
    st.tuples(st.just("scale"), st.integers(0, 10 ** 6), st.sampled_from([-1.0, 0.0, 0.5, 2.0, 10.0, 1e6])),
    st.tuples(st.just("shift"), st.integers(0, 10 ** 6), st.floats(min_value=-4.0, max_value=4.0)),
    st.tuples(st.just("drop"), st.integers(0, 10 ** 6), st.none()),
    st.tuples(st.just("duplicate"), st.integers(0, 10 ** 6), st.none()),
    st.tuples(st.just("add_key"), st.integers(0, 10 ** 6), st.tuples(st.sampled_from(KEYS), payloads)),
    st.tuples(st.just("alias"), st.integers(0, 10 ** 6), st.integers(0, 10 ** 6)),
    st.tuples(st.just("bomb"), st.integers(0, 10 ** 6), st.tuples(st.integers(2, 40), st.integers(2, 8))),
    st.tuples(st.just("nest"), st.integers(0, 10 ** 6), st.sampled_from([3, 20, 40, 300, 2000, 20000])),
    st.tuples(st.just("truncate"), st.integers(0, 10 ** 6), st.none()),
)
cases = st.tuples(st.integers(0, len(SHIPPED) - 1), st.lists(mutation, min_size=1, max_size=4))


# -- mutations of a node graph -------------------------------------------------------------------------------
def _nodes(root: yaml.Node) -> list[yaml.Node]:
    """Every node once, depth first (the graph may share nodes or hold cycles after an alias mutation)."""
    seen: dict[int, yaml.Node] = {}
    stack = [root]
    while stack:
        node = stack.pop()
        if id(node) in seen:
            continue
        seen[id(node)] = node
        if isinstance(node, yaml.MappingNode):
            stack.extend(n for pair in reversed(node.value) for n in pair)
        elif isinstance(node, yaml.SequenceNode):
            stack.extend(reversed(node.value))
    return list(seen.values())


def _slots(root: yaml.Node) -> list[tuple[yaml.Node, int]]:
    """(collection, index) of every mapping pair and list item: the places a value can be replaced."""
    return [(n, i) for n in _nodes(root) if isinstance(n, (yaml.MappingNode, yaml.SequenceNode))
            for i in range(len(n.value))]


def _payload_node(payload) -> yaml.Node:
    if isinstance(payload, tuple):
        tag, text = payload
        return yaml.ScalarNode(TAG + tag, text)
    return yaml.representer.SafeRepresenter().represent_data(payload)


def _set(collection: yaml.Node, index: int, value: yaml.Node) -> None:
    if isinstance(collection, yaml.MappingNode):
        collection.value[index] = (collection.value[index][0], value)
    else:
        collection.value[index] = value


def _get(collection: yaml.Node, index: int) -> yaml.Node:
    item = collection.value[index]
    return item[1] if isinstance(collection, yaml.MappingNode) else item


def _number(node: yaml.Node) -> float | None:
    if isinstance(node, yaml.ScalarNode) and node.tag in (TAG + "int", TAG + "float"):
        try:
            return float(node.value)
        except (ValueError, OverflowError):  # .inf, 0x1f and other YAML spellings: not worth scaling
            return None
    return None


def _bomb(width: int, depth: int) -> yaml.Node:
    """A billion-laughs value: `depth` levels of lists holding `width` references to the level below."""
    node: yaml.Node = yaml.ScalarNode(TAG + "str", "lol")
    for _ in range(depth):
        node = yaml.SequenceNode(TAG + "seq", [node] * width)
    return node


def mutate(root: yaml.Node, op: str, where: int, arg, nests: list[int]) -> None:
    """Apply one mutation in place; `nests` collects the depths of deep-nesting markers to expand in the text."""
    slots = _slots(root)
    if not slots:
        return
    collection, index = slots[where % len(slots)]
    if op == "replace":
        _set(collection, index, _payload_node(arg))
    elif op in ("scale", "shift"):
        numbers = [(c, i) for c, i in slots if _number(_get(c, i)) is not None]
        if numbers:
            collection, index = numbers[where % len(numbers)]
            value = _number(_get(collection, index))
            changed = value * arg if op == "scale" else value + arg
            _set(collection, index, _payload_node(changed))
    elif op == "drop":
        del collection.value[index]
    elif op == "duplicate":
        collection.value.insert(index, collection.value[index])
    elif op == "add_key":
        maps = [n for n in _nodes(root) if isinstance(n, yaml.MappingNode)]
        key, payload = arg
        maps[where % len(maps)].value.append((yaml.ScalarNode(TAG + "str", key), _payload_node(payload)))
    elif op == "alias":
        nodes = _nodes(root)
        _set(collection, index, nodes[arg % len(nodes)])
    elif op == "bomb":
        _set(collection, index, _bomb(*arg))
    elif op == "nest":
        nests.append(arg)
        _set(collection, index, yaml.ScalarNode(TAG + "str", f"NEST{len(nests) - 1}X"))


def mutated_text(case) -> str:
    """The YAML text of one fuzz case: a shipped mission, composed, mutated, serialized by PyYAML."""
    base, mutations = case
    root = yaml.compose(SHIPPED[base][1], Loader=yaml.CSafeLoader)
    nests: list[int] = []
    cut: int | None = None
    for op, where, arg in mutations:
        if op == "truncate":
            cut = where
        else:
            mutate(root, op, where, arg, nests)
    text = yaml.serialize(root, Dumper=yaml.CSafeDumper, width=10 ** 6)
    for i, depth in enumerate(nests):
        text = text.replace(f"NEST{i}X", "[" * depth + "1" + "]" * depth)
    return text[:cut % (len(text) + 1)] if cut is not None else text


# -- running a case ------------------------------------------------------------------------------------------
@dataclass
class FuzzStats:
    """Outcome counts over a fuzz run, and the accepted missions that differ from the shipped ones."""

    counts: Counter = field(default_factory=Counter)
    slowest_s: float = 0.0
    accepted: list[Mission] = field(default_factory=list)

    def line(self, label: str) -> str:
        c = self.counts
        return (f"{label}: files tried {c['tried']}, clean error {c['error']}, accepted {c['accepted']}, "
                f"traceback {c['traceback']}, hang (> {HANG_S:g} s three times) {c['hang']}, over {HANG_S:g} s once "
                f"(then fast) {c['slow_once']}, slowest {self.slowest_s:.3f} s")


SHIPPED_MISSIONS = {name: load_mission(REPO / "missions" / name) for name, _ in SHIPPED}


def load_case(path: Path, text: str, stats: FuzzStats) -> Mission | None:
    """Write and load one file: a MissionError or a flyable mission; anything else is a traceback."""
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    stats.counts["tried"] += 1
    t0 = time.perf_counter()
    try:
        mission = load_mission(path)
    except MissionError as exc:
        mission = None
        assert "\n" not in str(exc), str(exc)
        stats.counts["error"] += 1
    except Exception as exc:  # noqa: BLE001 - the point of the test: nothing else may escape
        stats.counts["traceback"] += 1
        raise AssertionError(f"traceback {type(exc).__name__}: {exc} for\n{text[:2000]}") from exc
    elapsed = time.perf_counter() - t0
    if elapsed > HANG_S:  # the machine is shared: a hang is a file that is slow every time
        stats.counts["slow_once"] += 1
        elapsed = min([elapsed] + [_load_time(path) for _ in range(2)])
    stats.slowest_s = max(stats.slowest_s, elapsed)
    if elapsed > HANG_S:
        stats.counts["hang"] += 1
        raise AssertionError(f"{elapsed:.1f} s to load, three times\n{text[:2000]}")
    if mission is not None:
        stats.counts["accepted"] += 1
        assert_flyable(mission)
        if mission not in SHIPPED_MISSIONS.values() and len(stats.accepted) < 64:
            stats.accepted.append(mission)
    return mission


def _load_time(path: Path) -> float:
    t0 = time.perf_counter()
    try:
        load_mission(path)
    except MissionError:
        pass
    return time.perf_counter() - t0


# -- the independent flyability check ------------------------------------------------------------------------
def _numbers(obj) -> list:
    """Every number in a mission, but a default of +inf not from the file (a fault's whole-flight duration)."""
    if dataclasses.is_dataclass(obj):
        return [v for f in dataclasses.fields(obj) if not (f.default == math.inf == getattr(obj, f.name))
                for v in _numbers(getattr(obj, f.name))]
    if isinstance(obj, tuple):
        return [v for item in obj for v in _numbers(item)]
    return [obj] if isinstance(obj, (int, float)) and not isinstance(obj, bool) else []


def flight_path(mission: Mission) -> tuple[list[np.ndarray], float]:
    """The points the executive flies through, in order (climb, takeoff point, waypoints, descent), and the
    vehicle's collision radius: written from the README's description, not from the checker."""
    params = mission.backend.params
    sim = params if isinstance(params, SimParams) else SimParams()
    x0, y0 = sim.start_xy_m
    path = [np.array([x0, y0, 0.0]), np.array([x0, y0, -mission.mission.takeoff_height_m])]
    path += [np.array([w.xy_m[0], w.xy_m[1], -w.height_m]) for w in mission.mission.waypoints]
    if mission.mission.land:
        path.append(np.array([path[-1][0], path[-1][1], 0.0]))
    return path, sim.physics.collision_radius_m


def assert_flyable(mission: Mission, step_m: float = 0.02) -> None:
    """Every number finite and of a sane size; every flown point inside the geofence (Geofence.contains, by the
    vehicle radius); the path, sampled every 2 cm, never touching a wall (Wall.collides, the simulator's test)."""
    for value in _numbers(mission):
        assert math.isfinite(value) and abs(value) <= (1e9 if isinstance(value, int) else 1e5), value
    path, radius = flight_path(mission)
    fence = mission.geofence
    for r in path[1:len(path) - (1 if mission.mission.land else 0)]:
        for offset in ((radius, 0, 0), (-radius, 0, 0), (0, radius, 0), (0, -radius, 0), (0, 0, -radius)):
            assert fence.contains(r + np.array(offset)), f"{r} outside the geofence"
    for r0, r1 in zip(path, path[1:]):
        n = max(2, int(np.linalg.norm(r1 - r0) / step_m) + 2)
        samples = r0 + np.linspace(0.0, 1.0, n)[:, None] * (r1 - r0)
        for index, wall in enumerate(mission.world.walls):
            (ax, ay), (bx, by) = wall.start_m, wall.end_m
            normal = ((samples[:, 0] - ax) * (by - ay) - (samples[:, 1] - ay) * (bx - ax)) / wall.length_m
            for r in samples[np.abs(normal) < wall.thickness_m / 2 + radius]:
                assert not wall.collides(r, radius), f"leg {r0} -> {r1} hits wall {index} at {r}"
