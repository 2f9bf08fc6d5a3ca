"""Saves of a stored map killed at every step (for test_ptam): a small synthetic map, a counter on the file-system
calls a save makes, and the same save run in a subprocess that really dies (os._exit) at a chosen step.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
from pathlib import Path
from unittest import mock

import numpy as np

from estimators.ptam.camera import CameraModel
from estimators.ptam.frames import MapAlignment, Pose
from estimators.ptam.mapdata import Keyframe, Map
from estimators.ptam.store import load_map, save_map

REPO = Path(__file__).resolve().parents[1]
STEPS = ("mkdir", "replace", "symlink", "unlink", "rmdir", "fsync")
"""The os functions through which a save changes the disk or makes it durable: a kill can fall before any."""
CAMERA = CameraModel(64, 48, 40.0, 40.0, 31.5, 23.5)


def synthetic_map(keyframes: int, points: int, seed: int = 0) -> Map:
    """Keyframes side by side over a plane of points at 3 m, each seeing every point."""
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(-1.0, 1.0, points), rng.uniform(-0.7, 0.7, points), np.full(points, 3.0)])
    the_map = Map()
    for k in range(keyframes):
        pose = Pose(np.eye(3), np.array([-0.2 * k, 0.0, 0.0]))
        cam = xyz + pose.t
        uv = np.column_stack([CAMERA.fx * cam[:, 0] / cam[:, 2] + CAMERA.cx, CAMERA.fy * cam[:, 1] / cam[:, 2] + CAMERA.cy])
        image = rng.integers(0, 255, (CAMERA.height, CAMERA.width), dtype=np.uint8)
        descriptors = rng.integers(0, 255, (points, 32), dtype=np.uint8)
        the_map.add_keyframe(Keyframe(k, 0.5 * k, image, pose, uv, np.full(points, -1, np.int64), descriptors))
    for i in range(points):
        the_map.add_point(xyz[i], {k: i for k in range(keyframes)}, point_id=i)
    return the_map


def save(directory: Path, the_map: Map) -> Path:
    return save_map(directory, the_map, CAMERA, MapAlignment.identity(), True)


class Killed(BaseException):
    """Raised in place of the step a save was killed at (BaseException: no `except Exception` catches it)."""


@contextlib.contextmanager
def steps_of_a_save(kill_at: int | None = None, die: bool = False):
    """Count the save's file-system steps (yields the list of their names, in order); before step number
    kill_at (0-based) raise Killed, or, with die, end the process at once with os._exit(9)."""
    calls: list[str] = []
    originals = {name: getattr(os, name) for name in STEPS}

    def wrapped(name):
        def step(*args, **kwargs):
            if kill_at is not None and len(calls) == kill_at:
                if die:
                    os._exit(9)
                raise Killed(name)
            calls.append(name)
            return originals[name](*args, **kwargs)
        return step

    with contextlib.ExitStack() as stack:
        for name in STEPS:
            stack.enter_context(mock.patch.object(os, name, wrapped(name)))
        yield calls


def die_in_a_subprocess(directory: Path, kill_at: int) -> int:
    """Save the second synthetic map to directory in a new Python process killed by os._exit before step
    kill_at; returns its exit status."""
    code = ("import sys; from pathlib import Path; from tests import store_kills as k\n"
            "with k.steps_of_a_save(int(sys.argv[2]), die=True):\n"
            "    k.save(Path(sys.argv[1]), k.synthetic_map(3, 15, seed=1))\n")
    return subprocess.run([sys.executable, "-c", code, str(directory), str(kill_at)], cwd=REPO,
                          capture_output=True, timeout=120).returncode


def steps_of_replacing(tmp_path: Path, old, new) -> tuple[list[str], int]:
    """The file-system steps of a save over an existing map, and the index of the one that swaps `current`."""
    save(tmp_path / "probe", old)
    with steps_of_a_save() as steps:
        save(tmp_path / "probe", new)
    return steps, [i for i, name in enumerate(steps) if name == "replace"][1]


def assert_holds(directory: Path, expected) -> None:
    for path in (directory, directory / "map.json"):
        stored = load_map(path)
        assert sorted(stored.the_map.keyframes) == sorted(expected.keyframes)
        assert sorted(stored.the_map.points) == sorted(expected.points)


def tree(parent: Path) -> list[str]:
    """Every path under parent, version numbers left out: what a save leaves, whatever its layout."""
    return sorted(re.sub(r"v\d{6}", "vN", str(p.relative_to(parent))) for p in parent.rglob("*"))
